"""FD_static's pose prior, the post-processing optimisation (Table 2) and the experiments CLI."""
import json
import math
import subprocess
import sys

import pytest
import torch

from data_synth.frames import clip_to_world
from data_synth.stats import body_surface_from_motion
from purposer_lite import metrics, post_optim
from purposer_lite.pose_prior import PosePriorConfig, PoseVAE, fd_static, load_pose_prior, pretrained_pose_prior


@pytest.fixture(scope="module")
def prior(debug_dataset, tmp_path_factory):
    # a private cache, and the caller's PURPOSER_LITE_CACHE restored afterwards (the notebooks run later
    # in the same pytest process and must find the cache that .ci/run chose)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PURPOSER_LITE_CACHE", str(tmp_path_factory.mktemp("cache")))
        model, info = pretrained_pose_prior(debug_dataset, PosePriorConfig(steps=150), progress=False)
    return model, info


def test_fd_static_known_answers(prior, debug_dataset):
    model, _ = prior
    rot = debug_dataset.train["rot6d"]
    assert fd_static(model, rot, rot) == pytest.approx(0.0, abs=1e-6)
    noisy = rot + 0.2 * torch.randn(rot.shape, generator=torch.Generator().manual_seed(0))
    frames = rot.reshape(-1, 22, 6)[torch.randperm(rot.shape[0] * rot.shape[1], generator=torch.Generator().manual_seed(1))]
    half = len(frames) // 2                                # two random halves of the same frames: close
    assert fd_static(model, noisy, rot) > 10 * fd_static(model, frames[:half], frames[half:])
    with pytest.raises(ValueError, match="rot6d must end in"):
        fd_static(model, rot[..., :21, :], rot)
    with pytest.raises(ValueError, match="NaN"):
        fd_static(model, rot * math.nan, rot)


def test_pose_prior_checkpoint_round_trip(prior, debug_dataset):
    model, info = prior
    again = load_pose_prior(info["path"])
    x = debug_dataset.test["rot6d"][:2]
    assert torch.equal(again.embed(x), model.embed(x))
    assert isinstance(again, PoseVAE) and again.cfg == model.cfg


def _sit_clip(ds):
    d = ds.test if (ds.test["action"] == 1).any() else ds.train
    split = "test" if d is ds.test else "train"
    return split, int((d["action"] == 1).nonzero()[0])


def test_batched_sdf_matches_the_scene_in_the_clip_frame(debug_dataset):
    split, i = _sit_clip(debug_dataset)
    d = debug_dataset.splits[split]
    scene = debug_dataset.scene(int(d["scene_id"][i]))
    pts = body_surface_from_motion(d["root"][i], d["rot6d"][i])[::8].reshape(1, -1, 3)
    C, H, Y = post_optim._pad_boxes([post_optim.boxes_in_clip_frame(scene, d["frame"][i].tolist())])
    ours = post_optim.batched_sdf(pts, C, H, Y)[0]
    ref = scene.sdf(clip_to_world(pts[0], d["frame"][i].tolist()))
    assert torch.allclose(ours, ref, atol=1e-4)


def test_post_optimisation_removes_penetration_and_makes_contact(debug_dataset):
    split, i = _sit_clip(debug_dataset)
    d = debug_dataset.splits[split]
    root, rot = d["root"][i:i + 1].clone(), d["rot6d"][i:i + 1].clone()
    scene = debug_dataset.scene(int(d["scene_id"][i]))
    frame, obj = d["frame"][i].tolist(), [int(d["object_id"][i])]

    def physics(r, q):
        pts = clip_to_world(body_surface_from_motion(r[0], q[0]), frame)
        return float(metrics.noncollision(scene, pts).mean()), float(metrics.min_distance(scene, pts[-1:], obj)[0])

    sunk = root.clone()
    sunk[:, -20:, 2] -= 0.05                             # the last 20 frames sink 5 cm into the seat
    n0, _ = physics(sunk, rot)
    r, q, info = post_optim.optimise(debug_dataset, split, [i], sunk, rot, progress=False)
    n1, dist1 = physics(r, q)
    assert n1 > n0 and n1 > 0.99, (n0, n1)
    assert abs(dist1) < 0.02
    assert info["loss_after"]["coll"] < info["loss_before"]["coll"]
    lifted = root.clone()
    lifted[:, -10:, 2] += 0.04                           # floating 4 cm above: no contact
    assert physics(lifted, rot)[1] > 0.02
    r, q, _ = post_optim.optimise(debug_dataset, split, [i], lifted, rot, progress=False)
    assert physics(r, q)[1] < 0.02
    with pytest.raises(ValueError, match="clip ids"):
        post_optim.optimise(debug_dataset, split, [i, i], root, rot, progress=False)
    with pytest.raises(ValueError, match="NaN"):
        post_optim.optimise(debug_dataset, split, [i], root * math.nan, rot, progress=False)


def run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "purposer_lite.experiments", *args], capture_output=True, text=True,
                          timeout=600, env=env)


def test_experiments_cli_tiny_budget(debug_dataset_dir, tmp_path):
    import os

    env = dict(os.environ, PURPOSER_LITE_CACHE=str(tmp_path / "cache"))
    r = run("table1", "--out", str(tmp_path / "out"), "--data", str(debug_dataset_dir), "--budget", "tiny", "--json", env=env)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    rows = res["rows"]
    assert [row["row"] for row in rows] == list(range(1, 11))       # the paper's 8 rows and our rows 9, 10
    for row in rows:
        for key in ("nll", "apd_markers", "noncollision", "contact_002", "fd_static", "path_err_cm", "target_err_cm"):
            assert math.isfinite(row[key]), (row["row"], key)
        assert 0 <= row["noncollision"] <= 1 and row["apd_markers"] >= 0
    assert rows[1]["train_seconds"] == 0.0                 # row 2 reuses row 1's model (first pose is a test-time choice)
    assert rows[8]["paper_nll"] is None and rows[8]["target"] == "P+idx"   # not in the paper
    for row in rows:                                       # does it go where it is told (rows with a target or goal)
        assert (row["follow_slope"] is None) == (row["target"] == "-"), row
    assert (tmp_path / "out" / "table1.csv").read_text().count("\n") == 11
    md = (tmp_path / "out" / "table1.md").read_text()
    assert "| 8 |" in md and "| 9 |" in md
    r = run("table2", "--out", str(tmp_path / "out"), "--data", str(debug_dataset_dir), "--budget", "tiny", "--json", env=env)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["rows"]
    assert [row["optim"] for row in rows] == [False, True]
    assert rows[0]["nll"] == rows[1]["nll"]                # the optimisation does not touch the model
    assert rows[1]["optim_seconds"] > 0


def test_experiments_cli_bad_input(tmp_path):
    for args, msg in [(("table1", "--out", str(tmp_path), "--data", str(tmp_path / "nope")), "no dataset directory"),
                      (("table3", "--out", str(tmp_path)), "invalid choice"),
                      (("table1", "--out", str(tmp_path), "--budget", "huge"), "invalid choice")]:
        r = run(*args)
        assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("follow", [1.0, 0.5, 0.0])
def test_condition_following_known_answers(debug_dataset, monkeypatch, follow):
    """A stand-in model whose motion ends at ``follow`` times its target's pelvis (plus a fixed sideways
    offset that does not depend on the target): the slope is ``follow`` and nothing moves across."""
    from purposer_lite import evaluate
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.gpt import GPTConfig, PurposerGPT

    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=2)).eval()
    ends = []                                              # the fake indices carry a row number into this

    def fake_sample(gpt, cond, k=1, seed=0, observed=None, **kw):
        B = cond.batch_size()
        goal = cond.target.view(B, cond.target.shape[1], -1, 3)[:, -1, 0, :2] if gpt.cfg.target == "pose" else cond.goal
        rows = follow * goal.repeat_interleave(k, 0) + torch.tensor([0.3, -0.1])
        out = torch.zeros(B * k, 32, 2, dtype=torch.long)
        out[:, 0, 0] = torch.arange(len(ends), len(ends) + len(rows))
        ends.extend(rows)
        return out

    def fake_decode(vq_, idx):
        root = torch.zeros(len(idx), 64, 3)
        root[:, -1, :2] = torch.stack([ends[int(i)] for i in idx[:, 0, 0]])
        return root, torch.zeros(len(idx), 64, 22, 6)

    monkeypatch.setattr(evaluate, "sample", fake_sample)
    monkeypatch.setattr(evaluate, "decode", fake_decode)
    for cfg, key in ((GPTConfig.interaction(groups=2, codes=8, steps=32, n_layer=1, n_embd=16, n_head=2), "target_follow_"),
                     (GPTConfig.locomotion(groups=2, codes=8, steps=32, n_layer=1, n_embd=16, n_head=2), "goal_follow_")):
        out = evaluate.condition_following(PurposerGPT(cfg), vq, debug_dataset, split="train", k=2)
        assert out[key + "slope"] == pytest.approx(follow, abs=1e-5)
        assert out[key + "lateral_cm"] == pytest.approx(0.0, abs=1e-4)
        assert out[key + "clips"] > 0
        by = out[key + "slope_by_start"]                  # every bin that has clips has the same slope here
        assert sum(b["clips"] for b in by.values()) == out[key + "clips"]
        assert all(b["slope"] == pytest.approx(follow, abs=1e-4) for b in by.values() if b["clips"])
    with pytest.raises(ValueError, match="needs a model conditioned"):
        evaluate.condition_following(PurposerGPT(GPTConfig(groups=2, codes=8, steps=32, n_layer=1, n_embd=16, n_head=2)),
                                     vq, debug_dataset)


def test_evaluate_gpt_on_the_clips_of_given_actions(debug_dataset):
    """``evaluate_gpt(actions=...)`` scores the clips of those actions only (bench gpt scores the locomotion model on
    the walks and idles it was trained on); an unknown action or one with no clip in the split is refused."""
    from data_synth.actions import ACTIONS
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.evaluate import evaluate_gpt
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.train_gpt import gpt_config_for

    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=2)).eval()
    gpt = PurposerGPT(gpt_config_for(vq, debug_dataset.frames, GPTConfig.locomotion(n_layer=1, n_embd=16, n_head=2,
                                                                                     point_width=8))).eval()
    acts = debug_dataset.train["action"]
    walkish = torch.isin(acts, torch.tensor([ACTIONS.index("walk"), ACTIONS.index("idle")]))
    out = evaluate_gpt(gpt, vq, debug_dataset, split="train", actions=("walk", "idle"), apd_cases=2, apd_k=2,
                       return_samples=True)
    assert out["samples"] == int(walkish.sum()) < len(acts)
    assert torch.equal(out["_samples"]["clips"], walkish.nonzero().flatten())
    assert evaluate_gpt(gpt, vq, debug_dataset, split="train", apd_cases=2, apd_k=2)["samples"] == len(acts)
    with pytest.raises(ValueError, match="unknown actions \\['dance'\\]"):
        evaluate_gpt(gpt, vq, debug_dataset, split="train", actions=("dance",))
    missing = [a for a in ACTIONS if not (acts == ACTIONS.index(a)).any()]
    if missing:
        with pytest.raises(ValueError, match="has no clip of"):
            evaluate_gpt(gpt, vq, debug_dataset, split="train", actions=(missing[0],))


def test_reconstruction_at_interactions_known_answers(debug_dataset, monkeypatch):
    import types

    import purposer_lite.evaluate as E
    from purposer_lite.train_gpt import clips_of

    d = debug_dataset.test
    inter = clips_of(d, ("sit", "lie"))
    assert inter.any()
    lift = {"z": 0.0}
    # a perfect auto-encoder: the clips come back as they are (then raised by lift["z"])
    monkeypatch.setattr(E, "encode_split", lambda vq, split: torch.arange(len(split["root"])))

    def decode(vq, idx):
        ids = inter.nonzero().flatten()[idx]
        root = d["root"][ids].clone()
        root[..., 2] += lift["z"]
        return root, d["rot6d"][ids]

    monkeypatch.setattr(E, "decode", decode)
    out = E.reconstruction_at_interactions(None, debug_dataset)
    assert out["clips"] == int(inter.sum()) and out["final_frame_err_cm"] < 1e-3 and out["contact_002"] == 1.0
    assert set(out) >= {"contact_002_sit", "contact_002_lie"} or set(out) >= {"contact_002_sit"}
    lift["z"] = 1.5                                  # 1.5 m up: above every object, every joint 150 cm off
    out = E.reconstruction_at_interactions(None, debug_dataset)
    assert abs(out["final_frame_err_cm"] - 150.0) < 1e-3 and out["contact_002"] == 0.0
    walks = types.SimpleNamespace(splits={"test": {k: v[~inter] for k, v in d.items()}})
    assert E.reconstruction_at_interactions(None, walks) == {}


def test_reconstruction_quality_known_answers(debug_dataset, monkeypatch):
    """A perfect auto-encoder moves as the data does (ratios 1, the data's foot speeds); one that adds a
    frame-to-frame ripple has a jerk ratio far above 1, and one that slides the whole body has sliding planted feet."""
    import purposer_lite.evaluate as E

    d = debug_dataset.test
    ripple = {"amp": 0.0, "slide": 0.0}
    monkeypatch.setattr(E, "encode_split", lambda vq, split: torch.arange(len(split["root"])))

    def decode(vq, idx):
        root = d["root"][idx].clone()
        root[:, 1::2, 0] += ripple["amp"]                                    # every other frame pushed along x
        root[..., 1] += ripple["slide"] * torch.arange(root.shape[1])        # the body drifting along y
        return root, d["rot6d"][idx]

    monkeypatch.setattr(E, "decode", decode)
    q = E.reconstruction_quality(None, debug_dataset)
    assert q["jerk_ratio"] == pytest.approx(1.0) and q["heading_ratio"] == pytest.approx(1.0)
    assert q["foot_skate_at_contacts"] == pytest.approx(q["data_foot_skate_at_contacts"], abs=1e-6)
    assert q["glitch_frames"] == q["data_glitch_frames"] and q["clips"] == len(d["root"])
    assert set(q["by_kind"]) <= {"walk", "sit_lie"} and q["by_kind"]
    ripple["amp"] = 0.01
    assert E.reconstruction_quality(None, debug_dataset)["jerk_ratio"] > 3
    ripple.update(amp=0.0, slide=0.01)                                       # 1 cm a frame: 0.3 m/s
    assert E.reconstruction_quality(None, debug_dataset)["foot_skate_at_contacts"] == pytest.approx(0.3, rel=0.02)
