import math

import pytest
import torch

from data_synth.rotations import (axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix,
                                  rot_x, rot_y, rot_z)


def random_rotations(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    aa = torch.randn(n, 3, generator=g)
    aa = aa / aa.norm(dim=-1, keepdim=True) * torch.rand(n, 1, generator=g) * math.pi
    return aa


def test_known_answers():
    x = torch.tensor([1.0, 0, 0])
    assert torch.allclose(rot_z(math.pi / 2) @ x, torch.tensor([0.0, 1, 0]), atol=1e-6)
    assert torch.allclose(rot_y(math.pi / 2) @ torch.tensor([0.0, 0, 1]), x, atol=1e-6)
    assert torch.allclose(rot_x(math.pi / 2) @ torch.tensor([0.0, 1, 0]), torch.tensor([0.0, 0, 1]), atol=1e-6)
    assert torch.allclose(axis_angle_to_matrix(torch.tensor([0, 0, math.pi / 2])), rot_z(math.pi / 2), atol=1e-6)


def test_axis_angle_round_trip_including_small_and_pi():
    aa = torch.cat([random_rotations(200), torch.tensor([[0.0, 0, 0], [1e-8, 0, 0], [math.pi, 0, 0],
                                                          [0, -math.pi, 0]])])
    R = axis_angle_to_matrix(aa)
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand_as(R), atol=1e-5)
    assert torch.allclose(torch.det(R), torch.ones(len(R)), atol=1e-5)
    R2 = axis_angle_to_matrix(matrix_to_axis_angle(R))
    assert torch.allclose(R, R2, atol=1e-4)


def test_rot6d_round_trip_and_projection():
    R = axis_angle_to_matrix(random_rotations(100, seed=1))
    assert torch.allclose(rot6d_to_matrix(matrix_to_rot6d(R)), R, atol=1e-5)
    # any non-degenerate 6-vector gives a proper rotation
    M = rot6d_to_matrix(torch.randn(50, 6))
    assert torch.allclose(M @ M.transpose(-1, -2), torch.eye(3).expand_as(M), atol=1e-5)
    assert torch.allclose(torch.det(M), torch.ones(50), atol=1e-5)


def test_batched_shapes():
    aa = torch.zeros(2, 5, 22, 3)
    assert axis_angle_to_matrix(aa).shape == (2, 5, 22, 3, 3)
    assert matrix_to_rot6d(axis_angle_to_matrix(aa)).shape == (2, 5, 22, 6)


@pytest.mark.parametrize("fn,bad", [(axis_angle_to_matrix, torch.zeros(4, 2)), (rot6d_to_matrix, torch.zeros(3, 5)),
                                    (matrix_to_rot6d, torch.zeros(3, 3, 2))])
def test_bad_shapes_raise(fn, bad):
    with pytest.raises(ValueError, match="trailing shape"):
        fn(bad)


def test_slerp_stays_on_the_shortest_arc():
    import math

    from data_synth.rotations import rot_z, slerp

    a, b = rot_z(torch.tensor(0.2)), rot_z(torch.tensor(0.2 + 0.9 * math.pi))      # almost half a turn apart
    mid = slerp(a, b, torch.tensor([0.0, 0.5, 1.0]))
    assert torch.allclose(mid[0], a, atol=1e-5) and torch.allclose(mid[2], b, atol=1e-5)
    assert torch.allclose(mid[1], rot_z(torch.tensor(0.2 + 0.45 * math.pi)), atol=1e-5)
    assert torch.allclose(mid[1] @ mid[1].transpose(-1, -2), torch.eye(3), atol=1e-5)   # a rotation, unlike (a + b) / 2
