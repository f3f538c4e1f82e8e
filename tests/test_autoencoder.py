import math
from dataclasses import replace

import pytest
import torch

from purposer_lite.autoencoder import MotionVQ, VQConfig
from purposer_lite.checkpoint import CheckpointError, save_checkpoint
from purposer_lite.features import FEATURE_DIM, Normalizer, features_to_motion, motion_to_features
from purposer_lite.quantizer import ProductQuantizer
from purposer_lite.train_vq import VQTrainConfig, evaluate_vq, load_vq, train_vq

SMALL = VQConfig(width=48, blocks=1, groups=4, codes=16, code_dim=4)


def motion(debug_dataset, n=4, frames=64):
    d = debug_dataset.train
    return d["root"][:n, :frames], d["rot6d"][:n, :frames]


@pytest.mark.parametrize("root_rep", ["heading", "world"])
def test_features_round_trip(debug_dataset, root_rep):
    from purposer_lite.features import FEATURE_DIMS

    root, rot = motion(debug_dataset)
    f = motion_to_features(root, rot, root_rep)
    assert f.shape == (4, 64, FEATURE_DIMS[root_rep])
    r2, q2 = features_to_motion(f, root_rep=root_rep)
    assert torch.allclose(r2, root, atol=1e-5) and torch.allclose(q2, rot, atol=1e-5)
    if root_rep == "world":
        assert torch.equal(q2, rot)
    with pytest.raises(ValueError, match="channels"):
        features_to_motion(f[..., :-1], root_rep=root_rep)
    n = Normalizer(f.shape[-1]).fit(f)
    assert torch.allclose(n.inverse(n(f)), f, atol=1e-5)
    assert (n.std > 0).all()   # constant dimensions get std 1, not 0


def test_encode_decode_shapes(debug_dataset):
    m = MotionVQ(SMALL).eval()
    root, rot = motion(debug_dataset)
    idx = m.encode(root, rot)
    assert idx.shape == (4, 32, SMALL.groups) and idx.dtype == torch.long
    assert 0 <= int(idx.min()) and int(idx.max()) < SMALL.codes
    r, q = m.decode(idx)
    assert r.shape == (4, 64, 3) and q.shape == (4, 64, 22, 6)
    assert m.factor(64, 32) == 2
    for T in (2, 6, 30):
        assert m.encode(root[:, :T], rot[:, :T]).shape[1] == T // 2


def test_encoder_is_causal(debug_dataset):
    """Perturb frames from 2k on: latent steps before k must not change, bit for bit."""
    torch.manual_seed(0)
    m = MotionVQ(VQConfig()).eval()
    root, rot = motion(debug_dataset)
    x = m.features(root, rot)
    z = m.encoder(x)
    idx = m.quantizer.nearest(z)
    for k in (1, 7, 20, 31):
        x2 = x.clone()
        x2[:, 2 * k:] += torch.randn_like(x2[:, 2 * k:]) * 3.0
        z2 = m.encoder(x2)
        assert torch.equal(z2[:, :k], z[:, :k])
        assert torch.equal(m.quantizer.nearest(z2)[:, :k], idx[:, :k])
        assert not torch.equal(z2[:, k:], z[:, k:])   # ...while later steps do see the change


@pytest.mark.parametrize("edge", ["zeros", "replicate"])
@pytest.mark.parametrize("kernel,dilation,pad,stride", [(3, 1, "causal", 1), (3, 2, "causal", 1), (3, 1, "same", 1),
                                                     (3, 4, "same", 1), (1, 1, "none", 1), (2, 1, "none", 2),
                                                     (4, 1, "none", 4)])
def test_time_convolutions_equal_torch_convolutions(kernel, dilation, pad, stride, edge):
    """The auto-encoder's matrix-product convolutions on (B, T, C) compute torch's convolutions on (B, C, T)
    with the same weights: causal (left) padding, 'same' padding, with zeros or the edge frames, strided
    windows, the upsampling."""
    import torch.nn.functional as F

    from purposer_lite.autoencoder import TimeConv, TimeUpsample

    torch.manual_seed(0)
    conv = TimeConv(5, 7, kernel, stride=stride, dilation=dilation, pad=pad, edge=edge)
    x = torch.randn(2, 12, 5)
    left, right = {"causal": ((kernel - 1) * dilation, 0), "same": (dilation, dilation), "none": (0, 0)}[pad]
    mode = {"zeros": "constant", "replicate": "replicate"}[edge]
    want = F.conv1d(F.pad(x.transpose(1, 2), (left, right), mode=mode), conv.weight, conv.bias, stride=stride,
                    dilation=dilation)
    with torch.no_grad():
        assert torch.allclose(conv(x), want.transpose(1, 2), atol=1e-5)
        up = TimeUpsample(5, 7, stride)
        want = F.conv_transpose1d(x.transpose(1, 2), up.weight, up.bias, stride=stride)
        assert torch.allclose(up(x), want.transpose(1, 2), atol=1e-5)
    with pytest.raises(ValueError, match="stride == kernel"):
        TimeConv(5, 7, 3, stride=2)
    with pytest.raises(ValueError, match="edge must be one of replicate, zeros"):
        TimeConv(5, 7, 3, pad="same", edge="reflect")


def test_replicated_edges_keep_a_still_clip_still():
    """A clip that holds one pose to its last frame (a sit or lie clip's end) reads, beyond its ends, that same
    pose: every frame of a still input comes out alike, where zero padding makes the end frames differ."""
    from purposer_lite.autoencoder import ResBlock

    torch.manual_seed(0)
    x = torch.randn(1, 1, 16).expand(2, 24, 16)
    with torch.no_grad():
        for causal in (False, True):
            out = ResBlock(16, 2, causal=causal, edge="replicate")(x)
            assert torch.allclose(out, out[:, :1].expand_as(out), atol=1e-6)
            zeros = ResBlock(16, 2, causal=causal, edge="zeros")
            zeros.load_state_dict(ResBlock(16, 2, causal=causal, edge="replicate").state_dict())
            out0 = zeros(x)
            assert (out0 - out0[:, 10:11]).abs().amax() > 1e-3
    with pytest.raises(ValueError, match="VQConfig.edge must be one of"):
        VQConfig(edge="wrap")
    with pytest.raises(ValueError, match="VQConfig.root must be one of heading, world"):
        VQConfig(root="quaternion")
    with pytest.raises(ValueError, match="VQConfig.upsample must be one of transposed, repeat_conv"):
        VQConfig(upsample="linear")


def test_quantizer_nearest_straight_through_and_stats():
    torch.manual_seed(0)
    q = ProductQuantizer(groups=3, codes=10, dim=4)
    z = torch.randn(2, 5, 12, requires_grad=True)
    zq, idx, loss = q(z)
    brute = torch.stack([((z.detach().unflatten(-1, (3, 4))[..., g, None, :] - q.codebooks[g]) ** 2).sum(-1).argmin(-1)
                         for g in range(3)], -1)
    assert torch.equal(idx, brute)
    assert torch.allclose(zq, q.lookup(idx), atol=1e-6)
    zq.sum().backward()
    assert torch.allclose(z.grad, torch.ones_like(z))      # straight-through: identity gradient
    assert loss.item() > 0
    uniform = torch.arange(10).repeat(3, 1).T               # every code once in every book
    assert torch.allclose(ProductQuantizer.perplexity(uniform, 10), torch.full((3,), 10.0))
    assert torch.allclose(ProductQuantizer.perplexity(torch.zeros(7, 3, dtype=torch.long), 10), torch.ones(3))
    assert torch.allclose(ProductQuantizer.usage_fraction(torch.zeros(7, 3, dtype=torch.long), 10), torch.full((3,), 0.1))


def test_dead_codes_are_reset():
    torch.manual_seed(0)
    q = ProductQuantizer(groups=1, codes=8, dim=2).train()
    z = torch.randn(1, 64, 2) * 0.01 + 5.0                 # far from every code: one code wins everything
    for _ in range(5):
        q(z)
    before = q.codebooks.detach().clone()
    n = q.reset_dead_codes()
    assert n == 7
    moved = (q.codebooks.detach() - before).norm(dim=-1)[0] > 0
    assert int(moved.sum()) == 7
    assert float(q.codebooks.detach()[0, moved].mean()) > 4         # moved next to the encoder outputs


def test_one_batch_overfit(debug_dataset):
    torch.manual_seed(0)
    d = {k: debug_dataset.train[k][:4, :32] for k in ("root", "rot6d", "joints")}
    m = MotionVQ(SMALL)
    losses = []
    train_vq(m, d, VQTrainConfig(steps=400, batch_size=4, lr=3e-3, reset_every=25), progress=False,
             on_step=lambda s, l: losses.append(l["pos"]))
    assert losses[-1] < 0.2 * losses[0]
    ev = evaluate_vq(m, d)
    assert ev["mpjpe_cm"] < 4.0
    # the per-joint errors are the same distances joint by joint: they average to the MPJPE
    pj = ev["per_joint_cm"]
    assert len(pj) == 22 and sum(pj.values()) / 22 == pytest.approx(ev["mpjpe_cm"], rel=1e-5)
    assert evaluate_vq(m, d, batch_size=3)["per_joint_cm"] == pytest.approx(pj, rel=1e-5)


@pytest.mark.parametrize("make,msg", [
    (lambda r, q: (r[..., :2], q), r"expected root \(B, T, 3\).*got \(4, 64, 2\)"),
    (lambda r, q: (r, q[..., :5]), r"rot6d \(B, T, 22, 6\).*got \(4, 64, 3\) and \(4, 64, 22, 5\)"),
    (lambda r, q: (r.masked_fill(torch.rand_like(r) < 0.1, math.nan), q), "NaN or inf"),
    (lambda r, q: (r, q.masked_fill(torch.rand_like(q) < 0.1, math.inf)), "NaN or inf"),
    (lambda r, q: (r[:, :1], q[:, :1]), "multiple of 2 frames"),
    (lambda r, q: (r[:, :7], q[:, :7]), "multiple of 2 frames"),
])
def test_bad_motion_input(debug_dataset, make, msg):
    m = MotionVQ(SMALL)
    root, rot = motion(debug_dataset)
    with pytest.raises(ValueError, match=msg):
        m.encode(*make(root, rot))


def test_bad_feature_input():
    m = MotionVQ(SMALL)
    with pytest.raises(ValueError, match=f"features must be \\(B, T, {FEATURE_DIM}\\)"):
        m(torch.zeros(2, 8, 100))
    with pytest.raises(ValueError, match="shorter than one latent step"):
        m(torch.zeros(2, 1, FEATURE_DIM))
    with pytest.raises(ValueError, match="NaN"):
        m(torch.full((2, 8, FEATURE_DIM), math.nan))
    with pytest.raises(ValueError, match="indices must be in"):
        m.decode(torch.full((1, 4, SMALL.groups), SMALL.codes))


def test_averaged_turns_keep_the_pelvis_upright():
    """Why the "heading" layout: a left and a right quarter turn, averaged as features (what a regressing decoder
    or independently sampled codebooks do when unsure), leave the pelvis upright; averaged as clip-frame 6D, the
    pelvis' forward axis is left to its vertical noise: it flips."""
    import math

    from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix, rot_x, rot_z

    def turning(sign):
        yaw = sign * torch.linspace(0, math.pi / 2 * 1.02, 8)                  # just past a quarter turn either way
        R = torch.eye(3).expand(1, 8, 22, 3, 3).clone()
        R[0, :, 0] = rot_z(yaw) @ rot_x(torch.tensor(0.05))                  # a slight roll, as bodies have
        root = torch.zeros(1, 8, 3)
        root[..., 2] = 0.98
        return root, matrix_to_rot6d(R)

    for rep, upright in (("heading", True), ("world", False)):
        mean = (motion_to_features(*turning(1), rep) + motion_to_features(*turning(-1), rep)) / 2
        _, q = features_to_motion(mean, root_rep=rep)
        up = rot6d_to_matrix(q[0, -1, 0])[2, 2]                               # the pelvis' up axis, z part
        assert (float(up) > 0.9) == upright, (rep, float(up))


def test_checkpoint_round_trip_and_mismatch(tmp_path, debug_dataset):
    torch.manual_seed(0)
    m = MotionVQ(SMALL).eval()
    m.normalizer.fit(m.raw_features(*motion(debug_dataset)))
    path = save_checkpoint(tmp_path / "vq.pt", "vq", SMALL.to_dict(), m)
    assert not list(tmp_path.glob("*.tmp*"))
    again = load_vq(path)
    root, rot = motion(debug_dataset)
    assert torch.equal(again.encode(root, rot), m.encode(root, rot))
    # a checkpoint written before VQConfig.edge existed was trained with zero padding, and decodes so
    old_cfg = {k: v for k, v in SMALL.to_dict().items() if k != "edge"}
    old = MotionVQ(replace(SMALL, edge="zeros")).eval()
    old.load_state_dict(m.state_dict())
    path_old = save_checkpoint(tmp_path / "vq_old.pt", "vq", old_cfg, old)
    idx = m.encode(root, rot)
    assert load_vq(path_old).cfg.edge == "zeros"
    assert torch.equal(load_vq(path_old).decode_features(idx), old.decode_features(idx))
    assert load_vq(path_old, replace(SMALL, edge="zeros")).cfg.edge == "zeros"      # checked against its config
    # one from before VQConfig.upsample and VQConfig.root: a transposed convolution and the pelvis in 6D
    older = MotionVQ(replace(SMALL, edge="zeros", upsample="transposed", root="world")).eval()
    older.normalizer.fit(older.raw_features(*motion(debug_dataset)))
    older_cfg = {k: v for k, v in SMALL.to_dict().items() if k not in ("edge", "upsample", "root")}
    path_older = save_checkpoint(tmp_path / "vq_older.pt", "vq", older_cfg, older)
    back = load_vq(path_older)
    assert (back.cfg.edge, back.cfg.upsample, back.cfg.root) == ("zeros", "transposed", "world")
    assert torch.equal(back.decode(older.encode(root, rot))[1], older.decode(older.encode(root, rot))[1])
    with pytest.raises(CheckpointError, match="another config.*edge"):
        load_vq(path_old, SMALL)
    with pytest.raises(CheckpointError, match="another config.*groups"):
        load_vq(path, VQConfig())
    save_checkpoint(tmp_path / "gpt.pt", "gpt", {}, m)
    with pytest.raises(CheckpointError, match="holds a 'gpt' model"):
        load_vq(tmp_path / "gpt.pt")
    (tmp_path / "bad.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_vq(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_vq(tmp_path / "missing.pt")


def test_short_runs_train_whatever_the_step_count():
    """torch's OneCycleLR divides by zero when the warm-up is exactly one step (20 steps at 5 %)."""
    from purposer_lite.training import one_cycle

    for steps in (1, 2, 10, 20, 33):
        opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
        sched = one_cycle(opt, 1.0, steps, warmup=0.05)
        lrs = []
        for _ in range(steps):
            lrs.append(opt.param_groups[0]["lr"])
            opt.step()
            sched.step() if len(lrs) < steps else None
        assert all(0 < lr <= 1.0 for lr in lrs), (steps, lrs)
        if steps >= 10:
            assert max(lrs) > 0.5 and lrs[-1] < 0.1, (steps, lrs)                   # up to the peak and back down
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    assert one_cycle(opt, 1.0, 1800, warmup=0.05).total_steps == 1800             # long runs: the schedule as before


def test_cached_training_depends_on_the_seed_alone(tmp_path, monkeypatch, debug_dataset):
    """One cache key, one set of weights: whatever consumed the global RNG before, training from
    the cache's entry point gives equal weights, and leaves the caller's RNG where it was."""
    from purposer_lite.train_vq import pretrained_vq

    monkeypatch.setenv("PURPOSER_LITE_CACHE", str(tmp_path))
    train = VQTrainConfig(steps=12, batch_size=8, reset_every=5)
    weights = []
    for before in (1, 2):
        torch.manual_seed(before)
        torch.rand(before * 10)                      # some earlier work that used the global RNG
        state = torch.get_rng_state()
        model, info = pretrained_vq(debug_dataset, SMALL, train, progress=False, retrain=True)
        assert not info["cached"]
        assert torch.equal(torch.get_rng_state(), state)                              # the caller's RNG untouched
        weights.append(model.state_dict())
    assert not torch.are_deterministic_algorithms_enabled()                           # the global switch restored
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    other, _ = pretrained_vq(debug_dataset, SMALL, VQTrainConfig(steps=12, batch_size=8, reset_every=5, seed=1),
                             progress=False)
    assert not torch.equal(other.state_dict()["quantizer.codebooks"], weights[0]["quantizer.codebooks"])


def test_interaction_clips_drawn_more_often(debug_dataset):
    from purposer_lite.train_vq import clip_weights
    from data_synth.actions import ACTIONS

    split = debug_dataset.train
    w = clip_weights(split, 2.0)
    inter = torch.isin(split["action"], torch.tensor([ACTIONS.index("sit"), ACTIONS.index("lie")]))
    assert 0 < inter.sum() < len(inter)
    assert torch.equal(w, torch.where(inter, 2.0, 1.0))
    assert clip_weights(split, 1.0) is None                                   # all alike: uniform draws
    assert clip_weights({k: v for k, v in split.items() if k != "action"}, 2.0) is None
    walks = {k: v[~inter] for k, v in split.items()}
    assert clip_weights(walks, 3.0) is None                                   # no sit / lie clip: uniform
    # drawn with these weights, sit / lie clips fill twice their share of a batch
    g = torch.Generator().manual_seed(0)
    share = inter[torch.multinomial(w, 20000, replacement=True, generator=g)].float().mean()
    p = float(inter.float().mean())
    assert abs(float(share) - 2 * p / (1 + p)) < 0.02
    for bad in (0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="interaction_weight must be a positive number"):
            VQTrainConfig(interaction_weight=bad)


def test_planted_foot_speed_known_answer():
    from data_synth.stats import FOOT_JOINTS
    from purposer_lite.train_vq import planted_foot_speed

    j = torch.zeros(2, 6, 22, 3)
    ankle, toe = FOOT_JOINTS[0]
    j[0, :, [ankle, toe], 0] = torch.arange(6.0)[:, None] * 0.01          # the left foot slides 1 cm a frame
    j[0, :, [ankle, toe], 2] = torch.arange(6.0)[:, None]                 # vertical motion does not count
    contact = torch.zeros(2, 6, 2, dtype=torch.bool)
    assert float(planted_foot_speed(j, contact)) == 0.0                   # nothing planted: nothing to hold
    contact[0, :, 0] = True
    assert float(planted_foot_speed(j, contact)) == pytest.approx(0.01, rel=1e-5)
    contact[1, :, 1] = True                                               # a still right foot in clip 1 halves it
    assert float(planted_foot_speed(j, contact)) == pytest.approx(0.005, rel=1e-5)


def test_motion_terms_of_the_loss(debug_dataset):
    """The velocity, acceleration and planted-foot terms are 0 for a perfect reconstruction and grow with
    jitter; w_foot needs labels."""
    from purposer_lite.train_vq import vq_losses

    torch.manual_seed(0)
    d = {k: debug_dataset.train[k][:4, :32] for k in ("root", "rot6d", "joints", "foot_contact")}
    m = MotionVQ(SMALL).eval()
    m.normalizer.fit(m.raw_features(d["root"], d["rot6d"]))
    x = m.features(d["root"], d["rot6d"])
    w = dict(w_pos=1.0, w_vel=1.0, w_acc=1.0, w_foot=1.0)
    losses, _ = vq_losses(m, x, d["root"], d["joints"], contact=d["foot_contact"], **w)
    assert {"vel", "acc", "foot"} <= set(losses) and all(torch.isfinite(v) for v in losses.values())
    # against itself: the decoded motion's own joints as the target leave no velocity or acceleration error
    from purposer_lite.features import motion_joints
    with torch.no_grad():
        r, q = m.to_motion(m(x)[0])
        jj = motion_joints(r, q)
        self_l, _ = vq_losses(m, x, r, jj, contact=d["foot_contact"], **w)
    assert float(self_l["vel"]) < 1e-5 and float(self_l["acc"]) < 1e-5
    jitter = jj.clone()
    jitter[:, ::2, :, 0] += 0.01                                             # every other frame 1 cm off along x
    with torch.no_grad():
        j_l, _ = vq_losses(m, x, r, jitter, contact=d["foot_contact"], **w)
    assert float(j_l["vel"]) == pytest.approx(0.01 / 3, rel=1e-3)           # L1 over x, y, z: one coordinate off
    assert float(j_l["acc"]) == pytest.approx(0.02 / 3, rel=1e-3)           # the second difference doubles it
    with pytest.raises(ValueError, match="foot_contact|contact labels"):
        vq_losses(m, x, d["root"], d["joints"], **w)


def test_bad_loss_weights():
    with pytest.raises(ValueError, match="w_vel"):
        VQTrainConfig(w_vel=-1.0)
    with pytest.raises(ValueError, match="w_foot"):
        VQTrainConfig(w_foot=float("nan"))


def test_labels_derived_for_a_split_without_them(debug_dataset):
    """A split that comes without foot_contact (a user's own) trains with labels read off its joints, the same
    rule in torch as in numpy, and close to the synthetic data's own labels."""
    from purposer_lite.mocap.dataset import foot_contact

    j = debug_dataset.train["joints"][:6]
    derived = foot_contact(j)
    assert derived.dtype == torch.bool and derived.shape == (6, j.shape[1], 2)
    assert torch.equal(derived, torch.as_tensor(foot_contact(j.double().numpy())))
    agree = (derived == debug_dataset.train["foot_contact"][:6].bool()).float().mean()
    assert agree > 0.8
