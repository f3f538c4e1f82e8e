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
