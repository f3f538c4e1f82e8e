import numpy as np
import pytest
import torch

from data_synth.actions import ACTIONS, ActionError, generate_clip
from data_synth.body_surface import surface_points
from data_synth.rotations import rot6d_to_matrix
from data_synth.skeleton import JOINT_INDEX, forward_kinematics
from data_synth.stats import foot_skate


def _posed(clip):
    R = rot6d_to_matrix(torch.tensor(clip.rot6d))
    return forward_kinematics(R, torch.tensor(clip.root))


@pytest.mark.parametrize("action", ACTIONS)
def test_every_action_is_plausible(scene, grid, action):
    for k in range(3):
        clip = generate_clip(scene, grid, action, np.random.default_rng([k, 5]), frames=64)
        assert clip.root.shape == (64, 3) and clip.rot6d.shape == (64, 22, 6) and clip.joints.shape == (64, 22, 3)
        assert clip.path.shape == (64, 2) and clip.foot_contact.shape == (64, 2) and clip.body_contact.shape == (64,)
        joints, grot = _posed(clip)
        assert torch.allclose(joints, torch.tensor(clip.joints), atol=1e-4)   # joints are FK of the motion
        sd = scene.sdf(surface_points(joints, grot))
        assert float((sd > 0).float().mean()) > 0.99, "the body passes through furniture"
        speed, n = foot_skate(joints[None], torch.tensor(clip.foot_contact)[None])
        assert speed < 0.02, f"planted feet slide at {speed:.3f} m/s"
        assert n > 0 or action == "lie"   # a lie clip may be all on the bed
        # frame-to-frame joint jumps stay human (< 10 m/s)
        assert float((joints[1:] - joints[:-1]).norm(dim=-1).max()) * 30 < 10.0
        if action in ("sit", "lie"):
            d_final = float(scene.sdf(surface_points(joints[-1], grot[-1]), [clip.object_id]).min())
            assert 0.0 < d_final < 0.02, "the final pose should rest on the object"
            assert clip.body_contact[-1] and clip.object_label in ("chair", "couch", "bed")
        if action == "stand_up":
            assert clip.body_contact[0] and not clip.body_contact[-1]
        if action in ("walk", "idle"):
            assert clip.object_id == -1 and clip.object_label == "none"


def test_sit_height_and_lie_is_horizontal(scene, grid):
    sit = generate_clip(scene, grid, "sit", np.random.default_rng(1))
    obj = scene.object(sit.object_id)
    top = obj.surface_world("seat")[3].top
    pelvis_z = sit.root[-1, 2]
    assert top + 0.1 < pelvis_z < top + 0.3
    lie = generate_clip(scene, grid, "lie", np.random.default_rng(2))
    j = lie.joints[-1]
    spine_axis = j[JOINT_INDEX["neck"]] - j[JOINT_INDEX["pelvis"]]
    assert abs(spine_axis[2]) < 0.1 * np.linalg.norm(spine_axis)


def test_a_lying_body_rests_on_its_back_and_its_heels(scene, grid):
    """The legs slope down from the hips (which sit ahead of the pelvis joint) so that the heels rest on the
    mattress with the back: on the final frame the chest and both feet are within 2 cm of the bed and the
    shins within 6 cm (legs in line with the hip joints left the feet and shins about 12 cm above it)."""
    from data_synth.body_surface import CAPSULES, SURFACE_CAPSULE

    names = [c.name for c in CAPSULES]
    for seed in range(3):
        lie = generate_clip(scene, grid, "lie", np.random.default_rng([seed, 2]))
        joints, grot = _posed(lie)
        d = scene.sdf(surface_points(joints[-1], grot[-1]), [lie.object_id])
        near = {n: float(d[SURFACE_CAPSULE == names.index(n)].min()) for n in ("chest", "left_foot", "right_foot",
                                                                               "left_shin", "right_shin")}
        assert near["chest"] < 0.02 and near["left_foot"] < 0.02 and near["right_foot"] < 0.02, near
        assert 0.0 < min(near.values()), near                        # resting on it, not through it
        assert near["left_shin"] < 0.06 and near["right_shin"] < 0.06, near


def test_some_sit_clips_start_standing_by_the_seat(scene, grid):
    """Issue 15: sit approaches start 0.3-2.5 m from where the pelvis ends, a fifth of them within 0.6 m
    (the body already standing by the seat, turned any way: it turns and sits), so that the data's
    start-to-end distances reach below 0.5 m; a near start stands in the room, off the furniture."""
    near, n = 0, 40
    for seed in range(n):
        clip = generate_clip(scene, grid, "sit", np.random.default_rng(seed))
        d = float(np.linalg.norm(clip.root[-1, :2] - clip.root[0, :2]))
        assert d > 0.3, f"seed {seed}: a sit clip starting {d:.2f} m from its seat pelvis stands in the seat"
        near += d < 0.5
    # measured: 6 of 40 here (data version 5, starts measured from the feet: none, the nearest 0.64 m)
    assert near >= 0.1 * n, f"{near} of {n} sit clips start within 0.5 m"


def test_walk_follows_its_path(scene, grid):
    clip = generate_clip(scene, grid, "walk", np.random.default_rng(3))
    d = np.linalg.norm(clip.root[:, None, :2] - clip.path[None], axis=-1).min(1)
    assert d.max() < 0.25
    moved = np.linalg.norm(clip.root[-1, :2] - clip.root[0, :2])
    assert moved > 0.8


def test_walk_style_varies_and_seed_is_deterministic(scene, grid):
    a = generate_clip(scene, grid, "walk", np.random.default_rng(7))
    b = generate_clip(scene, grid, "walk", np.random.default_rng(7))
    assert np.array_equal(a.rot6d, b.rot6d) and np.array_equal(a.root, b.root)
    speeds = []
    for s in range(6):
        c = generate_clip(scene, grid, "walk", np.random.default_rng(100 + s))
        speeds.append(np.linalg.norm(np.diff(c.root[:20, :2], axis=0), axis=1).mean() * 30)
    assert np.std(speeds) > 0.03


def test_feet_alternate_when_walking(scene, grid):
    clip = generate_clip(scene, grid, "walk", np.random.default_rng(4))
    fc = clip.foot_contact
    assert (~fc[:, 0]).any() and (~fc[:, 1]).any()       # each foot swings
    assert not ((~fc[:, 0]) & (~fc[:, 1])).any()         # never both in the air (walking, not running)


def test_bad_requests(scene, grid, rng):
    with pytest.raises(ActionError, match="unknown action 'dance'"):
        generate_clip(scene, grid, "dance", rng)
    table_like = [o for o in scene.objects if o.label in ("table", "cabinet", "desk")]
    if table_like:
        with pytest.raises(ActionError, match=f"cannot lie on a {table_like[0].label}"):
            generate_clip(scene, grid, "lie", rng, object_id=table_like[0].id)
    with pytest.raises(ActionError, match="has no object #99"):
        generate_clip(scene, grid, "sit", rng, object_id=99)
    with pytest.raises(ActionError, match="at least 8 frames"):
        generate_clip(scene, grid, "walk", rng, frames=2)


def test_clips_are_windows_of_varied_performances():
    """Sit clips start at many distances from where they end (standing, mid-stride, mid-turn), always
    some way before lowering onto the seat; walk clips sometimes start or end mid-stride;
    every sit still ends seated on its object."""
    from data_synth.navigation import OccupancyGrid
    from data_synth.scene import generate_scene

    dist, first_speed, last_speed = [], [], []
    for sid in range(3):
        scene = generate_scene(sid, seed=1)
        grid = OccupancyGrid(scene)
        for k in range(8):
            sit = generate_clip(scene, grid, "sit", np.random.default_rng([sid, k]))
            dist.append(float(np.linalg.norm(sit.root[-1, :2] - sit.root[0, :2])))
            assert sit.body_contact[-1]
            # every sit clip has at least 16 frames (8 latent steps) before the pelvis sinks 10 cm into the
            # lowering, so where it ends is still to be decided (with holds up to 49 frames: from frame 5)
            z = sit.root[:, 2]
            assert int(np.argmax(z < z[0] - 0.1)) >= 16, (sid, k, z)
            walk = generate_clip(scene, grid, "walk", np.random.default_rng([sid, k, 1]))
            v = np.linalg.norm(np.diff(walk.root[:, :2], axis=0), axis=1) * 30
            first_speed.append(v[0]), last_speed.append(v[-1])
    assert min(dist) < 0.8 and max(dist) > 1.2, sorted(dist)       # the seated pelvis lies 0.45 m or more from an upright start
    assert max(first_speed) > 0.8 and min(first_speed) < 0.3       # some start mid-stride, some from a standstill
    assert max(last_speed) > 0.5                                    # some end mid-stride


def test_walking_onto_a_seat_ends_in_a_pivot(scene, grid):
    """plan_walk with exact final spots: the walk lands on them, and turns towards the final heading
    while walking in (the last strides lead), so no more than one pair of in-place steps follows."""
    from data_synth.frames import wrap
    from data_synth.locomotion import Feet, Style, plan_walk

    style = Style()
    start = Feet.standing(np.array([0.0, 0.0]), 0.0, style.stance_width)
    goal = Feet.standing(np.array([2.0, 0.0]), np.pi, style.stance_width)     # a half turn at the end
    steps, cur = plan_walk(start, np.array([[0.0, 0.0], [2.0, 0.0]]), style, final_feet=goal)
    assert np.allclose(cur.xy, goal.xy) and np.allclose(wrap(cur.yaw - goal.yaw), 0)
    yaws = np.array([y for _, _, y in steps])
    turning = np.abs(wrap(yaws - np.pi)) < np.abs(wrap(yaws - 0.0))
    assert turning.sum() <= 4                                              # 2 leading strides + 1 pair
    last = {0: 0.0, 1: 0.0}
    for f, _, y in steps:                                                  # no foot spins more than 140 degrees a swing
        assert abs(wrap(y - last[f])) <= np.deg2rad(140), (f, y, last[f])
        last[f] = y


def test_some_walks_start_facing_away_from_their_way():
    """A walk may start facing anywhere and turn on the spot towards its route first (the planner's walks start
    where a body stood up from a chair, facing away from it): over windows that start at the standstill, some
    leave at more than 90 degrees from the way the body faced; every walk stays plausible."""
    from data_synth.navigation import OccupancyGrid
    from data_synth.scene import generate_scene

    angles = []
    for sid in range(3):
        scene = generate_scene(sid, seed=1)
        grid = OccupancyGrid(scene)
        for k in range(12):
            walk = generate_clip(scene, grid, "walk", np.random.default_rng([sid, k, 2]), frames=64)
            facing = rot6d_to_matrix(torch.tensor(walk.rot6d[0, 0]))[:2, 0].numpy()      # the pelvis's forward axis
            away = walk.root[-1, :2] - walk.root[0, :2]
            if np.linalg.norm(away) > 0.3:
                cos = float(away @ facing / (np.linalg.norm(away) * np.linalg.norm(facing)))
                angles.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
            assert walk.foot_contact.any(axis=1).all()                                  # a foot always down
    assert len(angles) >= 20
    assert max(angles) > 90 and np.median(angles) < 45, sorted(np.round(angles))
