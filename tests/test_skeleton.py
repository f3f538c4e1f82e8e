import math

import pytest
import torch

from data_synth import body_surface as bs
from data_synth.rotations import rot_z
from data_synth.skeleton import (CHAINS, JOINT_NAMES, NUM_JOINTS, PARENTS, REST_OFFSETS, STAND_PELVIS_HEIGHT,
                                 forward_kinematics, rest_joints)


def test_names_parents_offsets():
    assert NUM_JOINTS == 22 and len(set(JOINT_NAMES)) == 22
    assert JOINT_NAMES[:4] == ("pelvis", "left_hip", "right_hip", "spine1")   # SMPL order
    assert PARENTS[0] == -1 and all(0 <= p < i for i, p in enumerate(PARENTS) if i)
    for chain in CHAINS:
        for a, b in zip(chain[:-1], chain[1:]):
            assert PARENTS[JOINT_NAMES.index(b)] == JOINT_NAMES.index(a)
    assert REST_OFFSETS.shape == (22, 3)
    # left joints are on +y (our world: x forward, y left, z up)
    assert all(REST_OFFSETS[JOINT_NAMES.index(n)][1] > 0 for n in ("left_hip", "left_collar"))


def test_fk_identity_is_rest_and_standing_height():
    j = rest_joints()
    assert j.shape == (22, 3)
    assert torch.allclose(j[0], torch.zeros(3))
    foot = JOINT_NAMES.index("left_foot")
    # the toe sits 3 cm above the ground when the pelvis is at standing height (sole of the foot capsule on 0)
    assert abs(float(STAND_PELVIS_HEIGHT + j[foot, 2]) - 0.03) < 1e-6


def test_fk_batched_and_rigid():
    B, T = 3, 4
    R = torch.eye(3).expand(B, T, 22, 3, 3).clone()
    R[..., 0, :, :] = rot_z(math.pi / 2)
    trans = torch.randn(B, T, 3)
    joints, grot = forward_kinematics(R, trans)
    assert joints.shape == (B, T, 22, 3) and grot.shape == (B, T, 22, 3, 3)
    expected = (rot_z(math.pi / 2) @ rest_joints().T).T + trans[..., None, :]
    assert torch.allclose(joints, expected, atol=1e-5)


def test_fk_bone_lengths_preserved_under_any_rotation():
    g = torch.Generator().manual_seed(0)
    from data_synth.rotations import axis_angle_to_matrix
    R = axis_angle_to_matrix(torch.randn(10, 22, 3, generator=g))
    joints, _ = forward_kinematics(R, torch.zeros(10, 3))
    for j in range(1, 22):
        d = (joints[:, j] - joints[:, PARENTS[j]]).norm(dim=-1)
        assert torch.allclose(d, REST_OFFSETS[j].norm().expand(10), atol=1e-5)


def test_fk_bad_shapes():
    with pytest.raises(ValueError, match="rotations must end in"):
        forward_kinematics(torch.eye(3).expand(21, 3, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="root_translation"):
        forward_kinematics(torch.eye(3).expand(2, 22, 3, 3), torch.zeros(3, 3))


def test_surface_and_markers():
    assert 60 <= bs.NUM_MARKERS <= 70 and len(set(bs.MARKER_NAMES)) == bs.NUM_MARKERS
    R = torch.eye(3).expand(22, 3, 3)
    joints, grot = forward_kinematics(R, torch.zeros(3))
    pts = bs.surface_points(joints, grot)
    assert pts.shape == (bs.NUM_SURFACE_POINTS, 3)
    # every point lies on its capsule: distance to the segment equals the radius
    for k in range(bs.NUM_SURFACE_POINTS):
        cap = bs.CAPSULES[int(bs.SURFACE_CAPSULE[k])]
        j = JOINT_NAMES.index(cap.joint)
        a, b = joints[j] + torch.tensor(cap.a), joints[j] + torch.tensor(cap.b)
        ab = b - a
        t = ((pts[k] - a) @ ab / (ab @ ab).clamp_min(1e-12)).clamp(0, 1)
        assert abs(float((pts[k] - (a + t * ab)).norm()) - cap.radius) < 1e-5
    m = bs.markers(joints, grot)
    assert torch.allclose(m, pts[bs.MARKER_IDS])
