import subprocess
import sys

import numpy as np
import pytest
import torch

from data_synth.rotations import rot6d_to_matrix
from purposer_lite.features import motion_joints
from purposer_lite.long_term import CommandError, check_names, parse_commands, resolve
from purposer_lite.targets import (TargetConfig, TargetPoseVAE, condition_vector, from_object_frame, sample_targets,
                                   target_training_set, to_object_frame, train_targets)


def test_parse_and_check_commands(scene):
    assert parse_commands("sit:chair, lie:Bed") == [("sit", "chair"), ("lie", "bed")]
    for text, msg in [("sit", "not ACTION:OBJECT"), ("", "no commands"), ("dance:chair", "unknown action 'dance'"),
                      ("sit:sofa", "unknown object 'sofa'.*chair, couch, bed"), ("lie:chair", "cannot lie on a chair")]:
        with pytest.raises(CommandError, match=msg):
            check_names(parse_commands(text))
    missing = next(label for label in ("desk", "cabinet", "table", "couch", "bed") if not scene.objects_with(label))
    with pytest.raises(CommandError, match=f"has no {missing}; it has .*#"):
        resolve(scene, [("walk", missing)])


def test_object_frame_round_trip(debug_dataset):
    c = debug_dataset.clip("train", 0)
    origin, yaw = np.array([1.0, 2.0, 0.45]), 0.8
    v = to_object_frame(c["root"][-1], c["rot6d"][-1], origin, yaw)
    r, q = from_object_frame(v[None], origin, yaw)
    assert torch.allclose(r[0], c["root"][-1], atol=1e-5)
    assert torch.allclose(rot6d_to_matrix(q[0]), rot6d_to_matrix(c["rot6d"][-1]), atol=1e-5)


def test_target_poses_rest_on_their_object(debug_dataset):
    torch.manual_seed(0)
    x, c = target_training_set(debug_dataset)
    assert x.shape[1] == 135 and len(x) == len(c)
    model = TargetPoseVAE(TargetConfig(steps=150, width=64))
    train_targets(model, x, c, progress=False)
    from data_synth.stats import body_surface_from_motion
    for sid in debug_dataset.scene_ids("test"):
        scene = debug_dataset.scene(sid)
        for o in scene.objects:
            if "sit" not in o.affordances:
                continue
            r, q = sample_targets(model, scene, "sit", o.id, n=2, seed=0)
            assert r.shape == (2, 3) and q.shape == (2, 22, 6)
            pts = body_surface_from_motion(r[:, None], q[:, None])[:, 0]
            d = torch.stack([scene.sdf(p, [o.id]).min() for p in pts])
            assert torch.all(d.abs() < 0.02), d            # placed on the seat
    with pytest.raises(ValueError, match="cannot lie on a chair"):
        condition_vector("lie", next(o for o in scene.objects if o.label == "chair"))
    with pytest.raises(ValueError, match="no target poses for action 'walk'"):
        condition_vector("walk", scene.objects[0])
    with pytest.raises(ValueError, match="has no object #99"):
        sample_targets(model, scene, "sit", 99)


def test_demo_cli_rejects_bad_commands_quickly(tmp_path):
    for cmds, msg in [("dance:chair", "unknown action"), ("sit:sofa", "unknown object"), ("lie:table", "cannot lie")]:
        r = subprocess.run([sys.executable, "-m", "purposer_lite", "demo", "--out", str(tmp_path), "--commands", cmds],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr


def test_heading_is_defined_standing_and_lying():
    from data_synth.rotations import matrix_to_rot6d, rot_z
    from data_synth.frames import heading

    for yaw in (-2.5, 0.0, 1.0, 3.0):
        Rz = rot_z(torch.tensor(yaw))
        standing = matrix_to_rot6d(Rz)
        pitch = torch.tensor([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])      # about the left axis: lying on the back
        lying = matrix_to_rot6d(Rz @ pitch)
        assert abs(float(heading(standing)) - yaw) < 1e-5 and abs(float(heading(lying)) - yaw) < 1e-5


def test_clip_frame_round_trip(debug_dataset):
    from data_synth.frames import frame_of, motion_to_clip as to_clip

    d = debug_dataset.train
    world = to_clip(d["root"][0], d["rot6d"][0], d["frame"][0].tolist(), inverse=True)   # the clip back in its room
    frame = frame_of(*world)
    assert np.allclose(frame, d["frame"][0].tolist(), atol=1e-4)
    r, q = to_clip(*world, frame)
    assert torch.allclose(r, d["root"][0], atol=1e-4) and torch.allclose(q, d["rot6d"][0], atol=1e-4)


def _untrained(debug_dataset):
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.train_gpt import gpt_config_for

    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=32, groups=3, codes=11, code_dim=4)).eval()
    small = dict(n_layer=1, n_head=2, n_embd=32, point_width=16)
    loco = PurposerGPT(gpt_config_for(vq, 64, GPTConfig.locomotion(**small))).eval()
    inter = PurposerGPT(gpt_config_for(vq, 64, GPTConfig.interaction(**small))).eval()
    return vq, loco, inter, TargetPoseVAE(TargetConfig(width=32)).eval()


def _start(scene, seed=0):
    from data_synth.actions import generate_clip
    from data_synth.navigation import OccupancyGrid

    idle = generate_clip(scene, OccupancyGrid(scene), "idle", np.random.default_rng(seed), frames=8)
    return idle.root[:2], idle.rot6d[:2]


def test_long_term_plumbing_with_untrained_models(debug_dataset, monkeypatch):
    """Sec. 3.5 end to end with random weights: every command yields its segments, back to back, in
    order; each clip starts from the last 2 frames of the motion so far; every interaction segment
    carries the target pose exactly as the target model sampled it, and its error is against it."""
    import purposer_lite.long_term as lt

    vq, loco, inter, targets = _untrained(debug_dataset)
    scene = next(s for s in map(debug_dataset.scene, debug_dataset.scene_ids("test") + debug_dataset.scene_ids("train"))
                 if s.objects_with("chair") and (s.objects_with("couch") or s.objects_with("bed")))
    lie_on = "couch" if scene.objects_with("couch") else "bed"
    walk_to = next(o.label for o in scene.objects if o.label in ("table", "desk", "cabinet", "chair"))
    commands = [("sit", "chair"), ("lie", lie_on), ("walk", walk_to)]
    sampled, observed = [], []
    orig_sample, orig_targets = lt.sample, lt.sample_targets
    monkeypatch.setattr(lt, "sample_targets", lambda *a, **k: sampled.append(orig_targets(*a, **k)) or sampled[-1])
    monkeypatch.setattr(lt, "sample", lambda m, c, **k: observed.append(k["observed"]) or orig_sample(m, c, **k))
    cfg = lt.LongTermConfig(candidates=2, max_clips=6)
    m = lt.generate_long_term(scene, commands, vq, loco, inter, targets, start=_start(scene), config=cfg, seed=0)
    assert torch.isfinite(m.root).all() and torch.isfinite(m.rot6d).all() and len(m.root) == len(m.rot6d)
    assert m.segments[0].start == 2 and m.segments[-1].end == len(m.root)
    for a, b in zip(m.segments, m.segments[1:]):
        assert a.end == b.start                                   # back to back
    assert m.seams == [s.start for s in m.segments]
    assert all(o.shape[1] == 1 for o in observed)                 # one latent step: the last 2 frames
    acts = [s.action for s in m.segments]
    assert "sit" in acts and "lie" in acts and acts.index("sit") < acts.index("lie")
    # every interaction is left by standing up: from the chair, and from lying (a lie clip played backwards)
    assert acts[acts.index("sit") + 1] == "stand_up" and acts[acts.index("lie") + 1] == "stand_up"
    up, lie = m.segments[acts.index("lie") + 1], m.segments[acts.index("lie")]
    # it starts where we lie: one frame of the reversed clip away (untrained models move far in a frame)
    assert torch.allclose(m.root[up.start], m.root[lie.end - 1], atol=0.5)
    assert m.segments[-1].command == f"walk:{walk_to}"           # walk:TABLE walks up to it
    chosen = [s for s in m.segments if s.action in ("sit", "lie")]
    for seg in chosen:                                           # the target as sampled, never moved
        assert any(torch.equal(seg.target[0], r[0]) and torch.equal(seg.target[1], q[0]) for r, q in sampled)
        tj = motion_joints(seg.target[0][None, None], seg.target[1][None, None])
        end = motion_joints(m.root[None, seg.end - 1:seg.end], m.rot6d[None, seg.end - 1:seg.end])
        assert abs(seg.target_err_cm - 100 * float((tj - end).norm(dim=-1).mean())) < 0.5
    for s in m.segments:
        assert (s.path_err_cm is not None) == (s.kind == "locomotion")
        assert (s.target_err_cm is not None) == (s.kind == "interaction")
        assert s.samples == 2
    again = lt.generate_long_term(scene, commands, vq, loco, inter, targets, start=_start(scene), config=cfg, seed=0)
    assert torch.equal(again.root, m.root)                        # the same seed, the same motion


def test_a_walk_follows_its_route_and_stops_where_asked(debug_dataset):
    """The locomotion legs' paths go from where the body is along the A* route and end within
    ``stop`` m of the goal; the path a segment reports is the one its clip was given."""
    import purposer_lite.long_term as lt

    vq, loco, inter, targets = _untrained(debug_dataset)
    scene = debug_dataset.scene(debug_dataset.scene_ids("test")[0])
    plan = lt.Planner(scene, vq, loco, inter, targets, lt.LongTermConfig(candidates=1, max_clips=8))
    motion = lt.LongMotion(*(torch.as_tensor(x) for x in _start(scene)))
    goal = plan.grid.random_free_point(np.random.default_rng(4))
    plan.walk_to(motion, goal, "walk:test", stop=0.5)
    segs = motion.segments
    assert segs and all(s.kind == "locomotion" for s in segs)
    assert np.allclose(segs[0].path[0], motion.root[1, :2].numpy(), atol=1e-5)     # from the last observed frame
    assert np.linalg.norm(segs[-1].path[-1] - goal) <= 0.5 + 0.06
    for a, b in zip(segs, segs[1:]):
        assert np.allclose(b.path[0], motion.root[a.end - 1, :2].numpy(), atol=1e-4)   # each leg from where the last ended
    steps = np.linalg.norm(np.diff(np.concatenate([s.path for s in segs]), axis=0), axis=1)
    assert steps.max() <= plan.cfg.speed * 2 / 30 + 1e-6                                 # never faster than the pace


def test_long_term_bad_input(debug_dataset):
    import purposer_lite.long_term as lt

    vq, loco, inter, targets = _untrained(debug_dataset)
    scene = debug_dataset.scene(debug_dataset.scene_ids("test")[0])
    r, q = _start(scene)
    chair = [("sit", "chair")] if scene.objects_with("chair") else [("walk", scene.objects[0].label)]
    with pytest.raises(ValueError, match="at least 2 frames"):
        lt.generate_long_term(scene, chair, vq, loco, inter, targets, start=(r[:1], q[:1]))
    with pytest.raises(ValueError, match="NaN"):
        lt.generate_long_term(scene, chair, vq, loco, inter, targets, start=(r * float("nan"), q))
    far = r.copy()
    far[:, 0] += 50
    with pytest.raises(ValueError, match="outside room"):
        lt.generate_long_term(scene, chair, vq, loco, inter, targets, start=(far, q))
    with pytest.raises(ValueError, match="candidates must be"):
        lt.generate_long_term(scene, chair, vq, loco, inter, targets, start=(r, q), config=lt.LongTermConfig(candidates=0))


def test_lying_poses_are_learned_with_the_head_end_at_plus_y(debug_dataset):
    """The interaction frame of a lying pose is turned so that the head end is +y whichever end
    of the bed it is at (a decoder would otherwise have to flip the body on one input bit)."""
    from data_synth.actions import ACTIONS
    from purposer_lite.targets import surface_frame

    x, c = target_training_set(debug_dataset)
    lie = c[:, 0 + 1] == 1                                           # TARGET_ACTIONS = sit, lie, stand_up
    assert lie.any()
    up = rot6d_to_matrix(x[lie, 3:9])[:, :, 2]                        # pelvis up axis: towards the head when lying
    assert torch.all(up[:, 1] > 0.9), up
    d = debug_dataset.train
    i = next(i for i in range(len(d["action"])) if ACTIONS[int(d["action"][i])] == "lie")
    obj = debug_dataset.scene(int(d["scene_id"][i])).object(int(d["object_id"][i]))
    turn = surface_frame(obj, "lie")[1] - surface_frame(obj, "sit")[1]
    assert abs(turn - (np.pi if obj.item.bed.head_dir < 0 else 0.0)) < 1e-6




def test_a_clip_meets_the_last_observed_frame_and_keeps_its_own_end():
    """``meet``: the decoded clip's frame ``at`` lands on the last observed frame exactly, the move fades out
    linearly over ``fade`` frames, and the frames after keep the decoder's own (absolute) height and place."""
    from purposer_lite.long_term import meet

    torch.manual_seed(0)
    r = torch.randn(3, 20, 3)
    last = torch.tensor([0.1, -0.2, 0.9])
    out = meet(r, last, at=1, fade=4)
    assert torch.allclose(out[:, 1], last.expand(3, 3))
    assert torch.allclose(out[:, :2] - r[:, :2], (last - r[:, 1])[:, None].expand(3, 2, 3))     # the observed frames
    w = ((out - r) / (last - r[:, 1])[:, None])[..., 2]                                             # (3, 20) share moved
    assert torch.allclose(w[:, 1:7], torch.tensor([1.0, 0.8, 0.6, 0.4, 0.2, 0.0]).expand(3, 6), atol=1e-5)
    assert torch.equal(out[:, 6:], r[:, 6:])
    assert torch.equal(meet(r, last, at=1, fade=0)[:, 2:], r[:, 2:])


def test_motion_report_sees_a_jump_inside_a_clip(debug_dataset):
    """``frame_jump_ratio_max`` and ``jump_frames_over_3x`` look at every frame: a ground-truth walk has no frame
    over 3x the dataset's 99th-percentile jump; the same walk with its body moved by 5 times that jump from frame 40 on has
    exactly one, of the size of the move, while the seam ratio, which looks at seams only, does not change."""
    from data_synth.actions import ACTIONS
    from data_synth.frames import motion_to_clip
    import purposer_lite.long_term as lt
    from purposer_lite.demo import frame_jump_p99, motion_report

    te = debug_dataset.test
    i = int((te["action"] == ACTIONS.index("walk")).nonzero()[0])
    scene = debug_dataset.scene(int(te["scene_id"][i]))
    root, rot6d = motion_to_clip(te["root"][i], te["rot6d"][i], te["frame"][i].tolist(), inverse=True)
    T = len(root)

    def report(r):
        m = lt.LongMotion(r, rot6d, [lt.Segment("walk:x", "locomotion", "walk", 0, T)], [0])
        return motion_report(debug_dataset, scene, m)

    base = report(root)
    assert base["jump_frames_over_3x"] == 0 and base["frame_jump_ratio_max"] < 3
    p99 = frame_jump_p99(debug_dataset)
    moved = root.clone()
    moved[40:, 0] += 5 * p99
    rep = report(moved)
    assert rep["jump_frames_over_3x"] == 1
    assert abs(rep["frame_jump_ratio_max"] - 5) < base["frame_jump_ratio_max"] + 0.01
    assert rep["seam_jump_ratio"] == base["seam_jump_ratio"]
    # how the motion moves: a ground-truth walk moves as the data does (its planted feet stay put); the moved
    # one jerks at the move
    assert base["foot_skate"] < 0.01 and 0.3 < base["jerk_ratio"] < 3
    assert rep["quality"]["glitch_frames"] == 1 and rep["jerk_ratio"] > base["jerk_ratio"]


def test_bench_long_reports_every_segment_it_ran(debug_dataset, debug_dataset_dir, monkeypatch):
    """``bench long`` with untrained models on the debug rooms: the pooled contact is over every sit / lie segment
    of every list, the lists' contact is the mean of their shares, and the samples are counted per segment."""
    import argparse

    import purposer_lite.demo as demo
    from purposer_lite.bench import bench_long

    vq, loco, inter, targets = _untrained(debug_dataset)
    monkeypatch.setattr(demo, "demo_models", lambda ds, progress=True: (vq, {"locomotion": loco, "interaction": inter},
                                                                         targets))
    reports = []
    orig = demo.motion_report
    monkeypatch.setattr(demo, "motion_report", lambda *a: reports.append(orig(*a)) or reports[-1])
    out = bench_long(argparse.Namespace(data=str(debug_dataset_dir), lists=2, candidates=2, seed=0, json=True))
    assert out["lists"] == len(reports) >= 1 and out["candidates"] == 2 and out["samples_per_segment_mean"] == 2
    touched = [s["contact_002"] for r in reports for s in r["segments"] if "contact_002" in s]
    assert out["interactions"] == len(touched) >= 1
    assert out["contact_segments"] == round(sum(touched) / len(touched), 3)
    assert out["contact"] == round(sum(r["contact"] for r in reports) / len(reports), 3)
    assert out["frames"] == sum(r["frames"] for r in reports)
    weighted = lambda k: sum(r[k] * r["frames"] for r in reports) / out["frames"]
    assert out["foot_skate"] == round(weighted("foot_skate"), 4) and out["jerk_ratio"] == round(weighted("jerk_ratio"), 3)
