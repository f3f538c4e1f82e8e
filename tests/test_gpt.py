import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from purposer_lite.conditioning import TARGET_DIM, Conditions, conditions_from_split
from purposer_lite.gpt import GPTConfig, PurposerGPT
from purposer_lite.masks import attention_masks, dependency_map, figure3_mask, figure3_masks
from purposer_lite.sampling import sample

T = 8          # latent steps in these tests
SMALL = dict(groups=3, codes=11, steps=T, n_layer=2, n_head=2, n_embd=32, point_width=16)

CONFIGS = {
    "unconditional": GPTConfig(**SMALL),
    "prompt": GPTConfig(**SMALL, scene="prompt", action="prompt", target="pose", target_via="prompt"),
    "feature": GPTConfig(**SMALL, scene="feature", action="feature", path="feature", target="pose", target_via="feature"),
    "stream-path": GPTConfig(**SMALL, scene="prompt", action="prompt", path="stream", target="xy", target_via="stream"),
    "stream-target": GPTConfig(**SMALL, scene="prompt", action="prompt", target="pose", target_via="stream"),
    "locomotion": GPTConfig.locomotion(**SMALL),
    "interaction": GPTConfig.interaction(**SMALL),
}


def make_cond(B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.zeros(B, T, dtype=torch.bool)
    mask[:, -1] = True
    return Conditions(points=torch.randn(B, 64, 3, generator=g), point_labels=torch.randint(0, 8, (B, 64), generator=g),
                      action=torch.randint(0, 5, (B,), generator=g), path=torch.randn(B, T, 2, generator=g),
                      target=torch.randn(B, T, TARGET_DIM, generator=g) * mask[..., None], target_mask=mask,
                      goal=torch.randn(B, 2, generator=g),
                      target_codes=torch.randint(0, 11, (B, T, 3), generator=g) * mask[..., None])


def model(name, seed=0):
    torch.manual_seed(seed)
    return PurposerGPT(CONFIGS[name]).eval()


@pytest.mark.parametrize("name", CONFIGS)
def test_logits_shape_and_causality(name):
    m, c = model(name), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    logits = m(idx, c)
    assert logits.shape == (2, T, 3, 11)
    for t in range(T):
        idx2 = idx.clone()
        idx2[:, t:] = torch.randint(0, 11, (2, T - t, 3))
        assert torch.equal(m(idx2, c)[:, : t + 1], logits[:, : t + 1]), f"step <= {t} saw a token >= {t}"


@pytest.mark.parametrize("name", ["stream-path", "locomotion"])
def test_future_stream_sees_the_end_of_the_path(name):
    m, c = model(name), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    c2 = replace(c, path=c.path.clone())
    c2.path[:, -1] += 1.0
    assert not torch.allclose(m(idx, c)[:, 0], m(idx, c2)[:, 0])


def test_feature_level_cannot_see_the_future_path():
    m, c = model("feature"), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    c2 = replace(c, path=c.path.clone())
    c2.path[:, -1] += 1.0
    a, b = m(idx, c), m(idx, c2)
    assert torch.equal(a[:, : T - 1], b[:, : T - 1])       # only the last step sees its own path point
    assert not torch.allclose(a[:, -1], b[:, -1])


def test_target_in_the_stream_reaches_the_first_step():
    m, c = model("interaction"), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    c2 = replace(c, target=c.target.clone())
    c2.target[:, -1] += 0.5
    assert not torch.allclose(m(idx, c)[:, 0], m(idx, c2)[:, 0])
    c3 = replace(c, target_codes=c.target_codes.clone())                # the target pose as indices, too
    c3.target_codes[:, -1] = (c3.target_codes[:, -1] + 1) % 11
    assert not torch.allclose(m(idx, c)[:, 0], m(idx, c3)[:, 0])
    c4 = replace(c, target_codes=c.target_codes.clone())
    c4.target_codes[:, 0] = 5                      # a step without a target: its codes are masked out
    assert torch.equal(m(idx, c), m(idx, c4))
    plain = PurposerGPT(CONFIGS["stream-target"]).eval()                # the paper's row 8 ignores them
    assert torch.equal(plain(idx, c), plain(idx, replace(c, target_codes=None)))


@pytest.mark.parametrize("name", CONFIGS)
def test_kv_cache_matches_full_recomputation(name):
    m, c = model(name), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    full = m(idx, c)
    state, logits = m.prefill(c, 2, T, "cpu")
    assert torch.allclose(logits, full[:, 0], atol=1e-5)
    for t in range(T - 1):
        logits = m.step(state, idx[:, t])
        assert torch.allclose(logits, full[:, t + 1], atol=1e-5)
    # ... and with observed steps (past-motion conditioning)
    state, logits = m.prefill(c, 2, T, "cpu", observed=idx[:, :3])
    assert torch.allclose(logits, full[:, 3], atol=1e-5)


@pytest.mark.parametrize("name", ["unconditional", "locomotion"])
def test_sampling(name):
    m = model(name)
    c = None if name == "unconditional" else make_cond()
    a = sample(m, c, k=5, seed=3, batch=2)
    assert a.shape == (10, T, 3) and int(a.max()) < 11
    assert torch.equal(a, sample(m, c, k=5, seed=3, batch=2))                        # deterministic by seed
    assert torch.equal(a, sample(m, c, k=5, seed=3, batch=2, use_cache=False))      # cache changes nothing
    obs = torch.randint(0, 11, (2, 2, 3))
    s = sample(m, c, k=4, observed=obs, seed=0, batch=2)
    assert torch.equal(s[:, :2], obs.repeat_interleave(4, 0))                        # Eq. 5: the past is kept
    greedy = sample(m, c, k=3, temperature=0, batch=2)
    assert torch.equal(greedy[0], greedy[1])
    top1 = sample(m, c, k=3, top_k=1, seed=1, batch=2)
    assert torch.equal(top1, greedy)


def test_bad_inputs():
    m, c = model("locomotion"), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    with pytest.raises(ValueError, match=r"path must have shape \(2, 8, 2\)"):
        m(idx, replace(c, path=c.path[:, :5]))
    with pytest.raises(ValueError, match="outside any room"):
        m(idx, replace(c, path=c.path + 100))
    with pytest.raises(ValueError, match="unknown action"):
        m(idx, replace(c, action=torch.tensor([0, 9])))
    with pytest.raises(ValueError, match="points contains NaN"):
        m(idx, replace(c, points=c.points.masked_fill(torch.rand_like(c.points) < 0.1, math.nan)))
    with pytest.raises(ValueError, match="Conditions.path is missing"):
        m(idx, replace(c, path=None))
    mi = model("interaction")
    with pytest.raises(ValueError, match="target must have shape"):
        mi(idx, replace(c, target=torch.zeros(2, T, 21 * 3)))
    with pytest.raises(ValueError, match="k must be a positive integer"):
        sample(m, c, k=0)
    with pytest.raises(ValueError, match="indices must be in"):
        m(torch.full((2, T, 3), 11), c)
    with pytest.raises(ValueError, match="must be one of"):
        GPTConfig(path="prompt")
    with pytest.raises(ValueError, match="target_codes is missing.*with_target_codes"):
        mi(idx, replace(c, target_codes=None))
    with pytest.raises(ValueError, match=r"target_codes must be \(B, T', 3\) indices in \[0, 11\)"):
        mi(idx, replace(c, target_codes=c.target_codes + 11))
    with pytest.raises(ValueError, match=r"target_codes must have shape \(2, 8, G\)"):
        mi(idx, replace(c, target_codes=c.target_codes[:, :4]))
    with pytest.raises(ValueError, match="target_code needs target='pose'"):
        GPTConfig(target="xy", target_code=True)


def test_conditions_from_dataset(debug_dataset):
    c = conditions_from_split(debug_dataset.test, 32)
    d = debug_dataset.test
    assert c.path.shape == (len(d["root"]), 32, 2)
    assert torch.equal(c.path[:, -1], d["root"][:, -1, :2]) and torch.equal(c.goal, d["root"][:, -1, :2])
    assert c.target_mask[:, -1].all() and not c.target_mask[:, :-1].any()
    assert torch.equal(c.target[:, -1].view(-1, 22, 3), d["joints"][:, -1])
    assert c.target_codes is None


def test_target_codes_are_the_held_pose_encoded(debug_dataset):
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.conditioning import pose_codes

    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=32, groups=3, codes=11, code_dim=4)).eval()
    d = debug_dataset.test
    c = conditions_from_split(d, 32, vq=vq)
    n = len(d["root"])
    held_r, held_q = d["root"][:, -1:].repeat(1, 16, 1), d["rot6d"][:, -1:].repeat(1, 16, 1, 1)
    assert torch.equal(c.target_codes[:, -1], vq.encode(held_r, held_q)[:, -1])      # the pose held for 16 frames
    assert c.target_codes.shape == (n, 32, 3) and (c.target_codes[:, :-1] == -1).all()   # only where the mask is
    assert torch.equal(pose_codes(vq, d["root"][:2, -1], d["rot6d"][:2, -1]), c.target_codes[:2, -1])
    with pytest.raises(ValueError, match="root \\(B, 3\\) and rot6d"):
        pose_codes(vq, d["root"][:2], d["rot6d"][:2, -1])


def test_figure3_masks():
    ms = figure3_masks(4)
    for k, m in ms.items():
        assert m.shape == (4, 9)
        assert torch.equal(m[:, 1:5], torch.tril(torch.ones(4, 4), -1))   # tokens: strictly the past
    assert ms["causal"][:, 0].sum() == 0 and ms["prompt"][:, 0].sum() == 4
    assert torch.equal(ms["feature"][:, 5:], torch.tril(torch.ones(4, 4)))
    assert ms["stream"][:, 5:].sum() == 16 and ms["prompt"][:, 5:].sum() == 0
    with pytest.raises(ValueError):
        figure3_mask("diagonal", 4)


def test_measured_dependencies_follow_the_masks():
    c = make_cond(B=1)
    idx = torch.randint(0, 11, (1, T, 3))
    dep_tok, dep_c = dependency_map(model("interaction"), idx, c)
    assert torch.all(dep_tok.triu() == 0) and torch.all(dep_tok.tril(-1)[1:].sum(-1) > 0)
    assert dep_c is not None and torch.all(dep_c > 0)                   # the stream: every step sees every c_s
    dep_tok, dep_f = dependency_map(model("feature"), idx, c)
    assert torch.all(dep_f.triu(1) == 0) and torch.all(dep_f.diagonal() > 0)
    assert attention_masks(model("interaction"), T)["future stream"].all()


def test_pointnet_training_shortcut_is_exact():
    from purposer_lite.conditioning import PointNet

    torch.manual_seed(0)
    net = PointNet(16, 8)
    pts, labels = torch.randn(3, 50, 3), torch.randint(0, 8, (3, 50))
    with torch.no_grad():
        ref = net(pts, labels)                                       # the plain max over all points
    out = net(pts, labels)                                           # the winners-only path (autograd on)
    assert torch.allclose(out, ref, atol=1e-6)
    out.square().sum().backward()
    fast = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    onehot = torch.nn.functional.one_hot(labels, 8).float()
    net.proj(net.mlp(torch.cat([pts, onehot], -1)).max(dim=1).values).square().sum().backward()
    for a, p in zip(fast, net.parameters()):
        assert torch.allclose(a, p.grad, atol=1e-5)


def test_cached_gpt_survives_a_moved_cache_and_trains_reproducibly(tmp_path, monkeypatch, debug_dataset):
    """The cache key names the auto-encoder by its file, not its path: a cache copied elsewhere is
    still read, not retrained; and a retrain gives the same weights whatever ran before."""
    import shutil

    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.checkpoint import save_checkpoint
    from purposer_lite.train_gpt import GPTTrainConfig, pretrained_gpt

    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=32, groups=3, codes=11, code_dim=4)).eval()
    cfg, train = GPTConfig.locomotion(n_layer=1, n_head=2, n_embd=32, point_width=16), GPTTrainConfig(steps=3, batch_size=4)
    first = tmp_path / "a"
    monkeypatch.setenv("PURPOSER_LITE_CACHE", str(first))
    vq_path = save_checkpoint(first / "models" / "vq-test.pt", "vq", vq.cfg.to_dict(), vq)
    torch.rand(7)
    gpt, info = pretrained_gpt(debug_dataset, vq, vq_path, cfg, train, progress=False)
    assert not info["cached"]
    moved = tmp_path / "b"
    shutil.copytree(first, moved)
    monkeypatch.setenv("PURPOSER_LITE_CACHE", str(moved))
    again, info = pretrained_gpt(debug_dataset, vq, moved / "models" / "vq-test.pt", cfg, train, progress=False)
    assert info["cached"] and info["path"].startswith(str(moved))
    retrained, _ = pretrained_gpt(debug_dataset, vq, vq_path, cfg, train, progress=False, retrain=True)
    assert all(torch.equal(v, retrained.state_dict()[k]) for k, v in gpt.state_dict().items())


def test_target_steps_at_training_are_a_random_subset(debug_dataset):
    """Eq. 7's set T in training: random steps, each with the pose of its own step; the last step's
    indices only where the last step is in T; redrawn every batch; fixed by the generator's seed."""
    from purposer_lite.conditioning import TargetSteps

    d = debug_dataset.train
    steps = d["root"].shape[1] // 2
    codes = torch.randint(0, 11, (len(d["root"]), 3))
    ts = TargetSteps(d, steps, codes=codes, p_step=0.3, p_last=0.9, p_only_last=0.0)
    base = conditions_from_split(d, steps)
    rows = torch.arange(len(d["root"])).repeat(20)
    c = ts.apply(base.index(rows), rows, torch.Generator().manual_seed(0))
    m = c.target_mask
    assert not m[:, 0].any()                                        # the observed first step carries none
    assert 0.2 < float(m[:, 1:-1].float().mean()) < 0.4 and 0.8 < float(m[:, -1].float().mean()) < 1.0
    assert (m[:, 1:-1].sum(1) > 0).float().mean() > 0.5             # not only the last
    joints = d["joints"][rows].view(len(rows), steps, 2, -1, 3)[:, :, 1]     # each step's last frame (B, T', J, 3)
    t = c.target.view(len(rows), steps, -1, 3)
    assert torch.equal(t[m], joints[m]) and not t[~m].any()
    assert torch.equal(c.target[m[:, -1], -1], d["joints"][rows[m[:, -1]], -1].flatten(-2))   # the final pose at the last step
    tc = c.target_codes
    assert torch.equal(tc[m[:, -1], -1], codes[rows[m[:, -1]]]) and (tc[~m[:, -1], -1] == -1).all()
    assert (tc[:, :-1] == -1).all()                                 # waypoints carry no indices
    again = ts.apply(base.index(rows), rows, torch.Generator().manual_seed(0))
    other = ts.apply(base.index(rows), rows, torch.Generator().manual_seed(1))
    assert torch.equal(again.target_mask, m) and not torch.equal(other.target_mask, m)


def test_training_feeds_the_stream_random_target_steps(debug_dataset, monkeypatch):
    """train_gpt gives a stream target-pose model waypoints (not only the last step); a prompt one
    the last step only (a prompt token has no step to put a waypoint at)."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.train_gpt import GPTTrainConfig, encode_split, gpt_config_for, train_gpt

    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=2)).eval()
    idx = encode_split(vq, debug_dataset.train)
    seen = {}
    for name, cfg in (("stream", GPTConfig.interaction(n_layer=1, n_embd=16, n_head=2, point_width=8)),
                      ("prompt", GPTConfig(scene="prompt", action="prompt", target="pose", target_via="prompt",
                                           n_layer=1, n_embd=16, n_head=2, point_width=8))):
        m = PurposerGPT(gpt_config_for(vq, debug_dataset.frames, cfg))
        masks = []
        orig = m.nll
        monkeypatch.setattr(m, "nll", lambda idx, cond, **kw: (masks.append(cond.target_mask.clone()), orig(idx, cond, **kw))[1])
        train_gpt(m, idx, debug_dataset.train, GPTTrainConfig(steps=6, batch_size=16), device="cpu", progress=False, vq=vq)
        seen[name] = torch.cat(masks)
    assert seen["stream"][:, 1:-1].any() and not seen["prompt"][:, :-1].any() and seen["prompt"][:, -1].all()


def test_target_codes_minus_one_means_none():
    m, c = model("interaction"), make_cond()
    idx = torch.randint(0, 11, (2, T, 3))
    none = replace(c, target_codes=torch.full_like(c.target_codes, -1))
    zero_emb = replace(c, target_codes=c.target_codes.clone())
    assert not torch.allclose(m(idx, none), m(idx, zero_emb))       # indices matter where given
    assert m.embed_target_codes(none.target_codes).abs().sum() == 0
    with pytest.raises(ValueError, match="-1 where absent"):
        m(idx, replace(c, target_codes=torch.full_like(c.target_codes, -2)))


def test_move_target_and_seat_axis(debug_dataset):
    from purposer_lite.generate import move_target, seat_axis

    d = debug_dataset.test
    i = int(((d["action"] == 1) | (d["action"] == 3)).nonzero()[0])
    c = conditions_from_split(d, 32, idx=slice(i, i + 1))
    m = move_target(c, torch.tensor([0.1, -0.2]))
    t0, t1 = c.target.view(1, 32, -1, 3), m.target.view(1, 32, -1, 3)
    assert torch.allclose(t1[0, -1, :, :2] - t0[0, -1, :, :2], torch.tensor([0.1, -0.2]).expand(22, 2))
    assert torch.equal(t1[0, :-1], t0[0, :-1]) and torch.equal(t1[..., 2], t0[..., 2])     # only where T is, only in xy
    assert torch.allclose(m.goal - c.goal, torch.tensor([[0.1, -0.2]]))
    a = seat_axis(debug_dataset, "test", i)
    assert abs(float(a.norm()) - 1) < 1e-5
    from data_synth.frames import clip_to_world
    obj = debug_dataset.scene(int(d["scene_id"][i])).object(int(d["object_id"][i]))
    w = clip_to_world(torch.stack([torch.zeros(2), a]), d["frame"][i].tolist())
    assert np.allclose(w[1] - w[0], obj.surface_world("seat")[2], atol=1e-5)              # back in the room: the seat's axis
    with pytest.raises(ValueError, match="has no object"):
        seat_axis(debug_dataset, "test", int((d["object_id"] < 0).nonzero()[0]))


def test_fit_odometry_recovers_known_displacements():
    from purposer_lite.gpt import fit_odometry
    g = torch.Generator().manual_seed(0)
    table = torch.randn(3, 11, 2, generator=g) * 0.05                 # metres per step, per book and code
    idx = torch.randint(0, 11, (400, T, 3), generator=g)
    step = table[torch.arange(3), idx].sum(-2)                        # (N, T', 2)
    pos = torch.cumsum(step, 1)                                       # where each step ends
    root = torch.zeros(400, 2 * T, 3)
    root[:, 1::2, :2] = pos                                           # the last frame of each 2-frame step
    root[:, 0::2, :2] = pos - step / 2
    fit = fit_odometry(idx, root, 11, ridge=1e-6)
    pred = fit[torch.arange(3), idx].sum(-2)                          # books' shares may trade a constant
    assert torch.allclose(pred, step, atol=1e-4)
    with pytest.raises(ValueError, match="does not match"):
        fit_odometry(idx, root[:, :-2], 11)


def test_odometry_inputs_point_at_the_next_target():
    from purposer_lite.gpt import ODO_DIM, ODO_GAINS
    m, c = model("interaction"), make_cond(B=1)
    mask = torch.zeros(1, T, dtype=torch.bool)
    mask[0, [3, T - 1]] = True                                        # T = {3, last}
    tgt = torch.zeros(1, T, TARGET_DIM)
    tgt.view(1, T, -1, 3)[0, 3, :, :2] = torch.tensor([0.5, 0.0])     # every joint at (0.5, 0) at step 3
    tgt.view(1, T, -1, 3)[0, -1, :, :2] = torch.tensor([1.0, 0.2])
    c = replace(c, target=tgt, target_mask=mask)
    pos = torch.full((1, T, 2), 0.47)                                 # the body 3 cm short in x at every step
    f = m.odometry_inputs(pos, m.steer(c, T, 1, pos.device))
    assert f.shape == (1, T, ODO_DIM) and ODO_DIM == 22              # 22: the width every trained checkpoint has
    from purposer_lite.gpt import ODO_PARTS
    starts = torch.tensor([0] + [w for _, w in ODO_PARTS]).cumsum(0).tolist()
    assert starts == [0, 2, 4, 8, 12, 13, 14, 18, 20, 22]              # the blocks read below, where ODO_PARTS says
    to_q = f[0, :, 4:8]                                               # pelvis and feet minus the position
    assert torch.allclose(to_q[:4], torch.tensor([0.03, -0.47]).repeat(2).expand(4, 4), atol=1e-6)  # steps 0..3: step 3's
    assert torch.allclose(to_q[4:], torch.tensor([0.53, -0.27]).repeat(2).expand(T - 4, 4), atol=1e-6)
    assert torch.allclose(f[0, :, 8:12], to_q / torch.tensor([4, 3, 2, 1, 4, 3, 2, 1.0])[:, None], atol=1e-6)
    assert torch.allclose(f[0, :, 12], torch.tensor([4, 3, 2, 1, 4, 3, 2, 1.0]) / T)        # steps to it, of T'
    assert torch.equal(f[0, :, 13], torch.ones(T))                                          # every step has one
    assert torch.equal(f[0, :, :2], pos[0]) and torch.equal(f[0, :, 2:4], torch.zeros(T, 2))  # no path: zeros
    assert torch.allclose(f[0, :, 14:18], torch.tanh(ODO_GAINS[0] * to_q))
    assert abs(float(f[0, 0, 14]) - math.tanh(0.3)) < 1e-6             # a 3 cm miss: 0.29 of the saturating range


def test_step_displacements_known_answer():
    from purposer_lite.gpt import step_displacements
    root = torch.zeros(2, 2 * T, 3)
    root[0, :, 0] = 0.01 * torch.arange(2 * T)                        # 1 cm a frame along x
    root[1, :, 1] = -0.03 * torch.arange(2 * T) ** 2                  # accelerating along -y
    d = step_displacements(root, T)
    assert d.shape == (2, T, 2)
    assert torch.allclose(d[0, 0], torch.tensor([0.01, 0.0])) and torch.allclose(d[0, 1:], torch.tensor([0.02, 0.0]).expand(T - 1, 2))
    assert torch.allclose(d.sum(1), root[:, -1, :2], atol=1e-6)       # the steps add up to where the clip ends
    with pytest.raises(ValueError, match="latent steps"):
        step_displacements(root[:, :-1], T)


def test_odometry_reads_given_displacements_causally():
    """``displacement=`` replaces the table's estimate in the odometry, step t reading steps < t only;
    a wrong shape is refused by name."""
    m, c = model("interaction"), make_cond()
    idx = torch.randint(0, 11, (2, T, 3), generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        m.odo_table.normal_(0, 0.05)
        table = m.step_displacement(idx)
        assert torch.allclose(m(idx, c), m(idx, c, displacement=table), atol=1e-6)
        moved = table.clone()
        moved[:, 4] += 0.1                                             # step 4 went 10 cm further
        a, b = m(idx, c, displacement=table), m(idx, c, displacement=moved)
    assert torch.allclose(a[:, :5], b[:, :5], atol=1e-6)               # steps 0..4 cannot know yet
    assert not torch.allclose(a[:, 5:], b[:, 5:], atol=1e-4)           # the steps after it do
    with pytest.raises(ValueError, match="displacement must be"):
        m(idx, c, displacement=table[:, :-1])


def test_training_odometry_reads_the_data(debug_dataset, monkeypatch):
    """With ``odometry_train="data"`` (the interaction model) train_gpt hands the loss the clips' own per-step
    root displacement for the odometry; with ``"tokens"`` (the locomotion model) none (the table's estimate)."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.gpt import step_displacements
    from purposer_lite.train_gpt import GPTTrainConfig, encode_split, gpt_config_for, train_gpt

    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=2)).eval()
    idx = encode_split(vq, debug_dataset.train)
    m = PurposerGPT(gpt_config_for(vq, debug_dataset.frames, GPTConfig.interaction(n_layer=1, n_embd=16, n_head=2, point_width=8)))
    seen, orig = [], m.nll
    monkeypatch.setattr(m, "nll", lambda idx, cond, **kw: (seen.append(kw["displacement"]), orig(idx, cond, **kw))[1])
    train_gpt(m, idx, debug_dataset.train, GPTTrainConfig(steps=3, batch_size=4), device="cpu", progress=False, vq=vq)
    true = step_displacements(debug_dataset.train["root"], idx.shape[1])
    assert len(seen) == 3
    for d in seen:                                                    # each batch's rows are rows of the data's
        assert d.shape == (4, idx.shape[1], 2)
        assert all(any(torch.equal(row, t) for t in true) for row in d)
    loco = PurposerGPT(gpt_config_for(vq, debug_dataset.frames, GPTConfig.locomotion(n_layer=1, n_embd=16, n_head=2, point_width=8)))
    seen.clear()
    orig = loco.nll
    monkeypatch.setattr(loco, "nll", lambda idx, cond, **kw: (seen.append(kw["displacement"]), orig(idx, cond, **kw))[1])
    train_gpt(loco, idx, debug_dataset.train, GPTTrainConfig(steps=2, batch_size=4), device="cpu", progress=False)
    assert seen == [None, None]
    with pytest.raises(ValueError, match="odometry_train"):
        GPTConfig(odometry=True, odometry_train="truth")
    with pytest.raises(ValueError, match="needs odometry=True"):
        GPTConfig(odometry_train="data")


def test_each_model_trains_on_the_clips_of_its_actions(debug_dataset, monkeypatch):
    """``GPTConfig.train_actions``: the locomotion model's batches hold walk and idle clips only (trained on every
    clip, it sat down at the end of half the planner's walks); the interaction model's sit, lie and stand-up clips
    only; a config naming an unknown action, or a subset with no clip, is refused."""
    from data_synth.actions import ACTIONS
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.train_gpt import GPTTrainConfig, encode_split, gpt_config_for, train_gpt, train_subset

    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=2)).eval()
    idx = encode_split(vq, debug_dataset.train)
    small = dict(n_layer=1, n_embd=16, n_head=2, point_width=8)
    walkish = {ACTIONS.index("walk"), ACTIONS.index("idle")}
    objectish = {ACTIONS.index(a) for a in ("sit", "lie", "stand_up")}
    present = set(debug_dataset.train["action"].tolist())
    assert walkish < present and objectish < present          # the data has other actions to leave out
    seen = {}
    for name in ("locomotion", "interaction"):
        m = PurposerGPT(gpt_config_for(vq, debug_dataset.frames, getattr(GPTConfig, name)(**small)))
        orig, seen[name] = m.nll, set()
        monkeypatch.setattr(m, "nll", lambda i, cond, _o=orig, _s=seen[name], **kw: (_s.update(cond.action.tolist()), _o(i, cond, **kw))[1])
        train_gpt(m, idx, debug_dataset.train, GPTTrainConfig(steps=6, batch_size=8), device="cpu", progress=False, vq=vq)
    assert seen["locomotion"] <= walkish and seen["locomotion"]
    assert seen["interaction"] <= objectish and seen["interaction"]
    sub_idx, sub = train_subset(GPTConfig.locomotion(), idx, debug_dataset.train)
    keep = torch.isin(debug_dataset.train["action"], torch.tensor(sorted(walkish)))
    assert torch.equal(sub_idx, idx[keep]) and torch.equal(sub["root"], debug_dataset.train["root"][keep])
    assert train_subset(GPTConfig.interaction(train_actions=()), idx, debug_dataset.train)[0] is idx
    assert GPTConfig(train_actions=["walk"]).train_actions == ("walk",)
    with pytest.raises(ValueError, match="train_actions.*'dance'"):
        GPTConfig(train_actions=("walk", "dance"))
    none = {k: v[~keep] for k, v in debug_dataset.train.items()}
    with pytest.raises(ValueError, match="no training clip has an action in"):
        train_subset(GPTConfig.locomotion(), idx[~keep], none)


def test_late_steps_weigh_more_in_the_training_loss(monkeypatch):
    """``GPTConfig.late_weight``: the training loss is the per-step NLL weighted by ``step_weights`` (1 at the first
    step, ``late_weight`` at the last, quadratic between); the evaluation NLL stays unweighted; bad weights are refused."""
    from purposer_lite.gpt import step_weights
    from purposer_lite.train_gpt import _Loss

    w = step_weights(5, 9.0)
    assert torch.allclose(w, torch.tensor([1.0, 1.5, 3.0, 5.5, 9.0]))
    assert torch.equal(step_weights(4, 1.0), torch.ones(4))
    cfg = GPTConfig(groups=2, codes=8, steps=4, n_layer=1, n_embd=16, n_head=2, late_weight=9.0)
    m = PurposerGPT(cfg).eval()
    idx = torch.randint(8, (3, 4, 2), generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        ce = torch.nn.functional.cross_entropy(m(idx).flatten(0, 2), idx.flatten(), reduction="none").view(3, 4, 2)
    ww = step_weights(4, 9.0)
    want = float((ce.mean(-1) * ww).sum() / (ww.sum() * 3))
    assert abs(float(_Loss(m)(idx, None, idx).detach()) - want) < 1e-5
    assert abs(float(m.nll(idx).detach()) - float(ce.mean())) < 1e-5            # evaluation: every step alike
    assert abs(want - float(ce.mean())) > 1e-4                          # ... which is another number
    assert GPTConfig.interaction().late_weight > 1 and GPTConfig.locomotion().late_weight == 1
    for bad in (0.5, float("nan"), float("inf"), True, "3"):
        with pytest.raises(ValueError, match="late_weight"):
            GPTConfig(late_weight=bad)


def test_table1_rows_9_and_10_are_our_models_conditioning_trained_like_every_row():
    """Table 1 is an ablation of conditioning: rows 9 and 10 condition exactly as the interaction and locomotion
    models do, and train like the other rows (every clip, every step's loss alike), not with the models' own recipe."""
    from dataclasses import replace

    from purposer_lite.experiments import TABLE1

    rows = {r.row: r.gpt_config() for r in TABLE1}
    for row, ours in ((rows[9], GPTConfig.interaction()), (rows[10], GPTConfig.locomotion())):
        assert row.train_actions == () and row.late_weight == 1.0
        assert row == replace(ours, train_actions=(), late_weight=1.0)
    assert GPTConfig.interaction().train_actions and GPTConfig.locomotion().train_actions


def small_vq(seed=0):
    from purposer_lite.autoencoder import MotionVQ, VQConfig

    torch.manual_seed(seed)
    return MotionVQ(VQConfig(width=16, blocks=1, groups=3, codes=11, code_dim=2)).eval()


def test_decoded_position_reads_the_decoding_one_step_back(monkeypatch):
    """``odometry_sample="decoder"``: the position after step t is the decoded root at the end of step t-1
    plus the table's displacement of step t (known answer with a stand-in decoding)."""
    from purposer_lite.sampling import decoded_displacements, decoded_position

    m, vq = model("interaction"), small_vq()
    f = vq.cfg.downsample
    with torch.no_grad():
        m.odo_table.zero_()
        m.odo_table[:, 4, 0] = 0.5                       # every book's code 4 moves the body 0.5 m along x
    frames = lambda idx: torch.arange(idx.shape[1] * f, dtype=torch.float32)                 # noqa: E731
    monkeypatch.setattr(vq, "decode", lambda idx: (torch.stack([frames(idx) * 0.01, -frames(idx) * 0.02,
                                                                torch.zeros_like(frames(idx))], -1)
                                                   .expand(len(idx), -1, -1), None))
    idx = torch.zeros(2, 5, 3, dtype=torch.long)
    idx[1, -1, 0] = 4
    pos = decoded_position(m, vq, idx)                 # t = 4: frame 4 f - 1 of the decoding, + step 4's table
    end = 4 * f - 1
    assert torch.allclose(pos, torch.tensor([[0.01 * end, -0.02 * end], [0.01 * end + 0.5, -0.02 * end]]))
    assert torch.allclose(decoded_position(m, vq, idx[:, :1]), torch.zeros(2, 2))   # step 0: the table alone
    disp = decoded_displacements(m, vq, idx)
    assert disp.shape == (2, 5, 2)
    assert torch.allclose(disp.cumsum(1)[:, -1], pos, atol=1e-6)


def test_decoder_odometry_sampling():
    """A decoder-odometry model (the interaction configuration) needs its auto-encoder to sample; the KV cache
    changes nothing; its likelihood, read with ``decoded_displacements``, is that of the sampling loop; the
    decoding steers the steps from the third on (step t reads the decoding up to step t-2)."""
    from purposer_lite.sampling import decoded_displacements, decoded_position

    m, c, vq = model("interaction"), make_cond(), small_vq()
    with pytest.raises(ValueError, match="pass the auto-encoder"):
        sample(m, c, k=2, seed=0)
    with pytest.raises(ValueError, match="not trained together"):
        sample(m, c, k=2, seed=0, vq=small_vq().__class__(replace(vq.cfg, codes=12)))
    a = sample(m, c, k=3, seed=5, vq=vq)
    assert a.shape == (6, T, 3)
    assert torch.equal(a, sample(m, c, k=3, seed=5, vq=vq))
    assert torch.equal(a, sample(m, c, k=3, seed=5, vq=vq, use_cache=False))
    obs = a[::3, :2]
    s = sample(m, c, k=3, observed=obs, seed=1, vq=vq)
    assert torch.equal(s[:, :2], obs.repeat_interleave(3, 0))
    assert torch.equal(s, sample(m, c, k=3, observed=obs, seed=1, vq=vq, use_cache=False))
    # teacher forcing with the decoded displacements = step by step with the decoded positions
    idx = a[:2]
    c2 = c
    with torch.no_grad():
        full = m(idx, c2, displacement=decoded_displacements(m, vq, idx))
        state, logits = m.prefill(c2, 2, T, "cpu")
        for t in range(T - 1):
            logits = m.step(state, idx[:, t], pos=decoded_position(m, vq, idx[:, : t + 1]))
            assert torch.allclose(logits, full[:, t + 1], atol=1e-5)
    # another decoding (the root's velocities 1 m a frame further along x): the same first two steps, drawn
    # before any decoding is read, then other steps
    other = small_vq()
    with torch.no_grad():
        other.normalizer.mean[0] += 1.0
    b = sample(m, c, k=3, seed=5, vq=other)
    assert torch.equal(a[:, :2], b[:, :2])
    assert not torch.equal(a, b)
    # the other configurations read the table and ignore vq
    loco = model("locomotion")
    assert torch.equal(sample(loco, c, k=2, seed=0), sample(loco, c, k=2, seed=0, vq=vq))
    with pytest.raises(ValueError, match="odometry_sample"):
        GPTConfig(odometry=True, odometry_sample="table")
    with pytest.raises(ValueError, match="needs odometry=True"):
        GPTConfig(odometry_sample="decoder")
