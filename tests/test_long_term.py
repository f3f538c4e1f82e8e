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
    from purposer_lite.long_term import heading, repose

    for yaw in (-2.5, 0.0, 1.0, 3.0):
        Rz = rot_z(torch.tensor(yaw))
        standing = matrix_to_rot6d(Rz)
        pitch = torch.tensor([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])      # about the left axis: lying on the back
        lying = matrix_to_rot6d(Rz @ pitch)
        assert abs(float(heading(standing)) - yaw) < 1e-5 and abs(float(heading(lying)) - yaw) < 1e-5
    q = torch.zeros(22, 6)
    q[:, 0] = q[:, 4] = 1                                                # identity rotations
    r, q2 = repose(torch.tensor([1.0, 2.0, 0.9]), q, (3.0, -1.0), 2.0)
    assert torch.allclose(r, torch.tensor([3.0, -1.0, 0.9])) and abs(float(heading(q2[0])) - 2.0) < 1e-5
    assert torch.equal(q2[1:], q[1:])                                    # only the root turns


def test_handover_offsets_follow_the_data(debug_dataset):
    from purposer_lite.long_term import Chainer, handover_offsets

    ho = handover_offsets(debug_dataset)
    assert ho, "the debug dataset has sit / lie / stand_up clips"
    for key, modes in ho.items():
        if len(key) == 3 and key[2] == "edge":     # lie clips start standing just in front of the edge
            assert key[0] == "lie" and 0.0 < modes < 0.3, (key, modes)
            continue
        if len(key) == 3:                # ("lie", label, "spot"): the pelvis lies a little towards the head end,
            lo, hi, depth = modes        # on the centre line (data_synth: 0.125 +- 0.05 m)
            assert key[0] == "lie" and key[2] == "spot" and 0.0 < lo < hi < 0.3 and abs(depth) < 0.02, (key, modes)
            continue
        action, label = key
        for dx, dy, dyaw in modes:
            if action == "sit":          # starts standing in front of the seat, back to it
                assert 0.4 < dx < 0.8 and abs(dy) < 0.1 and abs(dyaw) < 0.5, (label, dx, dy, dyaw)
            elif action == "stand_up":   # ends about a step and a half in front
                assert -1.2 < dx < -0.6 and abs(dy) < 0.1, (label, dx, dy)
            else:                        # lie: starts standing, back to the bed, turned by 90 degrees from lying
                assert abs(abs(dyaw) - np.pi / 2) < 0.2, (label, dyaw)
    # start_of and end_of are inverse
    q = torch.zeros(22, 6)
    q[:, 0] = q[:, 4] = 1
    target = (torch.tensor([2.0, 1.0, 0.5]), q)
    for mode in [(0.58, 0.0, 0.0), (0.0, -0.45, -np.pi / 2)]:
        xy, yaw = Chainer.start_of(target, mode)
        end_xy, end_yaw = Chainer.end_of(xy, yaw, mode)
        assert np.allclose(end_xy, [2.0, 1.0], atol=1e-6) and abs(end_yaw) < 1e-6
    assert np.allclose(Chainer.start_of(target, (0.58, 0.0, 0.0))[0], [2.58, 1.0])   # facing +x: in front is +x


def test_long_term_plumbing_with_untrained_models(debug_dataset):
    """The planner end to end with random weights: every command yields its segments, back to back,
    in order, and the motion stays finite. (What trained models achieve: `bench long`, notebook 07.)"""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.long_term import generate_long_term, handover_offsets
    from purposer_lite.train_gpt import gpt_config_for
    from data_synth.actions import generate_clip
    from data_synth.navigation import OccupancyGrid

    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=32, groups=3, codes=11, code_dim=4)).eval()
    small = dict(n_layer=1, n_head=2, n_embd=32, point_width=16)
    loco = PurposerGPT(gpt_config_for(vq, 64, GPTConfig.locomotion(**small))).eval()
    inter = PurposerGPT(gpt_config_for(vq, 64, GPTConfig.interaction(**small))).eval()
    targets = TargetPoseVAE(TargetConfig(width=32)).eval()
    scene = next(s for s in map(debug_dataset.scene, debug_dataset.scene_ids("test") + debug_dataset.scene_ids("train"))
                 if s.objects_with("chair") and (s.objects_with("couch") or s.objects_with("bed")))
    lie_on = "couch" if scene.objects_with("couch") else "bed"
    walk_to = next(o.label for o in scene.objects if o.label in ("table", "desk", "cabinet", "chair"))
    commands = [("sit", "chair"), ("lie", lie_on), ("walk", walk_to)]
    idle = generate_clip(scene, OccupancyGrid(scene), "idle", np.random.default_rng(0), frames=8)
    m = generate_long_term(scene, commands, vq, loco, inter, targets, start=(idle.root[:2], idle.rot6d[:2]), seed=0,
                           candidates=2, handover=handover_offsets(debug_dataset))
    assert torch.isfinite(m.root).all() and torch.isfinite(m.rot6d).all() and len(m.root) == len(m.rot6d)
    assert m.segments[0].start == 2 and m.segments[-1].end == len(m.root)
    for a, b in zip(m.segments, m.segments[1:]):
        assert a.end == b.start                                   # back to back
    assert m.seams == [s.start for s in m.segments]
    acts = [s.action for s in m.segments]
    assert "sit" in acts and "lie" in acts and acts.index("sit") < acts.index("lie")
    # every interaction is left by standing up: from the chair, and from lying (a lie clip played backwards)
    assert acts[acts.index("sit") + 1] == "stand_up" and acts[acts.index("lie") + 1] == "stand_up"
    up = m.segments[acts.index("lie") + 1]
    lie = m.segments[acts.index("lie")]
    assert torch.allclose(m.root[up.start], m.root[lie.end - 1], atol=0.2)   # it starts where we lie
    assert m.segments[-1].command == f"walk:{walk_to}"           # walk:TABLE walks up to it
    for s in m.segments:
        assert (s.path_err_cm is not None) == (s.kind == "locomotion")
        assert (s.target_err_cm is not None) == (s.kind == "interaction")


def test_walk_profile_starts_and_stops_at_rest():
    from purposer_lite.long_term import Chainer

    for length, speed in [(0.3, 1.1), (1.4, 1.1), (3.0, 1.5)]:
        d = Chainer.walk_profile(length, speed)
        v = np.diff(d) * 30
        assert d[0] == 0 and abs(d[-1] - length) < 1e-6 and np.all(v >= -1e-9)      # from 0 to the goal, forwards
        assert v[0] < 0.1 * speed and v[-1] < 0.1 * speed and v.max() <= speed + 1e-6  # at rest at both ends
    assert len(Chainer.walk_profile(3.0, 1.5)) < len(Chainer.walk_profile(3.0, 1.0))   # faster is sooner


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


def test_fit_to_body_moves_the_target_within_the_seat(debug_dataset):
    """A sit target follows the body along the seat and a little in depth, never off the seat."""
    from purposer_lite.long_term import Chainer, LongMotion

    from data_synth.actions import ACTIONS

    d = debug_dataset.train
    i = next(i for i in range(len(d["action"])) if ACTIONS[int(d["action"][i])] == "sit"
             and debug_dataset.scene(int(d["scene_id"][i])).object(int(d["object_id"][i])).label == "couch")
    scene = debug_dataset.scene(int(d["scene_id"][i]))
    couch = scene.object(int(d["object_id"][i]))
    ch = Chainer.__new__(Chainer)
    ch.scene = scene
    centre, fwd, along, surf = couch.surface_world("seat")
    r, q = Chainer.to_world(d["root"][i, -1:], d["rot6d"][i, -1:], d["frame"][i].tolist())   # a seated pose on it
    tgt = ch.placed("sit", couch, (r[0], q[0]), centre[:2] + 0.1 * along, float(couch.yaw))
    q = q[0]
    mode = (0.58, 0.0, 0.0)
    start, _ = Chainer.start_of(tgt, mode)
    for off_along, off_fwd in [(0.1, 0.0), (0.0, 0.05), (0.0, 0.5), (5.0, 0.0)]:
        body = torch.tensor([[*(start + off_along * along + off_fwd * fwd), 0.9]], dtype=torch.float32)
        moved = ch.fit_to_body("sit", couch, LongMotion(body, q[None]), tgt, mode)
        d = moved[0][:2].numpy() - tgt[0][:2].numpy()
        room = surf.width / 2 - 0.45
        assert abs(float(np.dot(moved[0][:2].numpy() - centre[:2], along))) <= room + 1e-4      # stays on the seat
        assert -0.03 - 1e-4 <= float(d @ fwd) <= 0.08 + 1e-4                                   # a little in depth
        if off_along == 0.1:
            assert abs(float(d @ along) - 0.1) < 1e-3 and abs(float(d @ fwd)) < 1e-3
        if off_fwd == 0.05:
            assert abs(float(d @ fwd) - 0.05) < 1e-3
    assert torch.allclose(ch.fit_to_body("sit", couch, LongMotion(torch.tensor([[*start, 0.9]], dtype=torch.float32),
                                                                  q[None]), tgt, mode)[0], tgt[0])  # already there


def _couch_sit(debug_dataset):
    """A scene, its couch, and a seated pose from the dataset on it (room coordinates)."""
    from purposer_lite.long_term import Chainer

    from data_synth.actions import ACTIONS

    d = debug_dataset.train
    i = next(i for i in range(len(d["action"])) if ACTIONS[int(d["action"][i])] == "sit"
             and debug_dataset.scene(int(d["scene_id"][i])).object(int(d["object_id"][i])).label == "couch")
    scene = debug_dataset.scene(int(d["scene_id"][i]))
    r, q = Chainer.to_world(d["root"][i, -1:], d["rot6d"][i, -1:], d["frame"][i].tolist())
    return scene, scene.object(int(d["object_id"][i])), (r[0], q[0])


def test_move_on_never_sets_a_target_down_on_the_backrest(debug_dataset):
    """Pushed towards the backrest, a seated target is not lifted onto it (place_on would set it
    down on whatever is under it): the move is halved until it is not lifted."""
    from purposer_lite.long_term import Chainer, heading

    scene, couch, seated = _couch_sit(debug_dataset)
    ch = Chainer.__new__(Chainer)
    ch.scene = scene
    centre, fwd, along, surf = couch.surface_world("seat")
    tgt = ch.placed("sit", couch, seated, centre[:2], float(couch.yaw))
    yaw = float(heading(tgt[1][0]))
    back = ch.move_on("sit", couch, tgt, tgt[0][:2].numpy() - 0.5 * fwd, yaw, depth=(-0.5, 0.5))
    z = float(ch.placed("sit", couch, tgt, tgt[0][:2].numpy(), yaw)[0][2])    # set down again where it is
    assert float(back[0][2]) - z <= 0.03 + 1e-6                             # not lifted onto the backrest
    assert ch.penetration(back) <= ch.penetration(tgt) + 0.005
    front = ch.move_on("sit", couch, tgt, tgt[0][:2].numpy() + 0.05 * fwd, yaw, depth=(-0.5, 0.5))
    assert abs(float((front[0][:2] - tgt[0][:2]).numpy() @ fwd) - 0.05) < 1e-3   # a free move is made in full


def test_refit_standing_moves_a_little_and_keeps_the_heading(scene, grid):
    from purposer_lite.long_term import Chainer, heading

    ch = Chainer.__new__(Chainer)
    ch.scene = scene
    xy = grid.random_free_point(np.random.default_rng(0))
    q = torch.zeros(22, 6)
    q[:, 0] = q[:, 4] = 1
    tgt = (torch.tensor([*xy, 0.93], dtype=torch.float32), q)
    moved = ch.refit_standing(radius=0.1)(tgt, xy + np.array([0.5, 0.0]), 1.0)
    assert np.allclose(moved[0][:2].numpy(), xy + np.array([0.1, 0.0]), atol=1e-5) or \
        np.linalg.norm(moved[0][:2].numpy() - xy) < 0.1                       # (halved if it would touch furniture)
    assert abs(float(moved[0][2]) - 0.93) < 1e-6
    assert abs(float(heading(moved[1][0]))) < 1e-5                          # a turn's heading is its purpose
    turned = ch.refit_standing(radius=0.1, turn=np.deg2rad(10))(tgt, xy, 1.0)
    assert abs(float(heading(turned[1][0])) - np.deg2rad(10)) < 1e-5


def test_a_refitted_clip_reports_the_target_it_was_made_for(debug_dataset):
    """With untrained models every sample misses, so the planner moves the sit target (a refit) and
    draws again: the segment then carries the moved target, still on the seat, moved a few cm only;
    without a refit it carries the target it was given."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.long_term import Chainer, LongMotion
    from purposer_lite.train_gpt import gpt_config_for

    from data_synth.actions import generate_clip
    from data_synth.navigation import OccupancyGrid

    scene, couch, seated = _couch_sit(debug_dataset)
    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=32, groups=3, codes=11, code_dim=4)).eval()
    small = dict(n_layer=1, n_head=2, n_embd=32, point_width=16)
    loco = PurposerGPT(gpt_config_for(vq, 64, GPTConfig.locomotion(**small))).eval()
    inter = PurposerGPT(gpt_config_for(vq, 64, GPTConfig.interaction(**small))).eval()
    ch = Chainer(scene, vq, loco, inter, TargetPoseVAE(TargetConfig(width=32)).eval(), candidates=2, rounds=1,
                 max_rounds=4)
    tgt = ch.placed("sit", couch, seated, seated[0][:2].numpy(), float(couch.yaw))
    idle = generate_clip(scene, OccupancyGrid(scene), "idle", np.random.default_rng(0), frames=8)
    for refit in (None, ch.refit_on("sit", couch, depth=0.1)):
        motion = LongMotion(torch.as_tensor(idle.root[:2]), torch.as_tensor(idle.rot6d[:2]))
        ch.draws = 0
        ch.interact(motion, "sit", couch, "sit:couch", target=tgt, refit=refit)
        seg = motion.segments[-1]
        assert 1 <= ch.draws <= 4
        moved = (seg.target[0] - tgt[0]).numpy()
        if refit is None:
            assert np.allclose(moved, 0)
        else:
            assert 0.01 < np.linalg.norm(moved[:2]) <= 2 * 0.15 + 1e-4 and moved[2] <= 2 * 0.03 + 0.05  # (+ set down)
        tj = motion_joints(seg.target[0][None, None], seg.target[1][None, None])
        end = motion_joints(motion.root[None, -1:], motion.rot6d[None, -1:])
        assert abs(seg.target_err_cm - 100 * float((tj - end).norm(dim=-1).mean())) < 1e-3   # its error is against it


def test_final_distance_tells_a_seated_body_from_a_floating_one(debug_dataset):
    """The touch test of interaction samples: a dataset's seated pose touches its couch (the
    contact metric's 2 cm), the same pose 0.3 m above and 0.4 m in front of it does not."""
    from purposer_lite.long_term import Chainer

    scene, couch, (r, q) = _couch_sit(debug_dataset)
    ch = Chainer.__new__(Chainer)
    ch.scene = scene
    frame = (0.5, -0.2, 0.7)                                             # any clip frame
    away = torch.tensor([*(0.4 * couch.surface_world("seat")[1][:2]), 0.3], dtype=torch.float32)
    cr, cq = Chainer.to_clip(torch.stack([r, r + away]), torch.stack([q, q]), frame)
    d = ch.final_distance(cr, cq, frame, couch.id)
    assert d.shape == (2,) and float(d[0]) < 0.02 and float(d[1]) > 0.1


def test_undo_removes_the_last_clip():
    """A turn outside its bound is undone (and taken in halves): undo restores the motion before it."""
    from purposer_lite.long_term import Chainer, LongMotion, Segment

    q = torch.zeros(5, 22, 6)
    q[..., 0] = q[..., 4] = 1
    m = LongMotion(torch.zeros(5, 3), q.clone())
    ch = Chainer.__new__(Chainer)
    ch.append(m, torch.ones(4, 3), q[:4].clone(), Segment("a", "interaction", "idle", 0, 0))
    ch.append(m, 2 * torch.ones(3, 3), q[:3].clone(), Segment("b", "interaction", "idle", 0, 0))
    assert len(m.root) == 12 and m.seams == [5, 9] and [s.command for s in m.segments] == ["a", "b"]
    Chainer.undo(m)
    assert len(m.root) == len(m.rot6d) == 9 and m.seams == [5] and [s.command for s in m.segments] == ["a"]
    assert torch.equal(m.root[5:], torch.ones(4, 3))


def test_a_walk_that_sinks_is_outside_its_bound():
    """Walk samples are scored on the path, the end point and posture: one that follows its path
    but sinks to a seat's height on the way (the next clip would start crouched) is outside the
    bound; the same walk upright is within it, and one that ends 15 cm off is outside."""
    from purposer_lite.long_term import STAGE2_BOUNDS, WALK_SINK, Chainer

    ch = Chainer.__new__(Chainer)
    ch.f, ch.standing = 4, (torch.tensor([0.0, 0.0, 0.935]), torch.zeros(22, 6))
    T = 32
    x = torch.linspace(0, 1.2, T)
    upright = torch.stack([x, torch.zeros(T), torch.full((T,), 0.93)], -1)
    sunk = upright.clone()
    sunk[T // 2:, 2] = 0.62
    off = upright.clone()
    off[-4:, 1] = 0.15
    dip = upright.clone()
    dip[T // 2, 2] = 0.935 - WALK_SINK + 0.005                          # within the allowed dip
    r = torch.stack([upright, sunk, off, dip])
    path = upright[ch.f - 1::ch.f, :2][None]                             # (1, T', 2): the steps' positions
    score, outside = ch.walk_score(r, path, STAGE2_BOUNDS["locomotion"])
    assert outside.tolist() == [False, True, True, False]
    assert float(score[0]) < 1e-6 and abs(float(score[1]) - 2 * (0.935 - WALK_SINK - 0.62)) < 1e-5
