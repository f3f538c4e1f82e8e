"""Known-answer tests for the metrics (Sec. 4.1)."""
import math

import pytest
import torch

from data_synth.scene import Scene
from data_synth.furniture import Item
from data_synth.scene import SceneObject
from purposer_lite import metrics


def box_scene():
    """One 1 x 1 x 0.5 m box (a 'seat') centred at (2, 2)."""
    item = Item("chair", [(torch.tensor([0.0, 0.0, 0.25]).numpy(), torch.tensor([0.5, 0.5, 0.25]).numpy())], (0.5, 0.5))
    return Scene(0, (4.0, 4.0), 2.6, [SceneObject(0, "chair", 2.0, 2.0, 0.0, item)])


def test_apd_known_answers():
    x = torch.randn(1, 5, 4, 3)
    same = x.expand(20, 5, 4, 3)
    assert metrics.apd(same) == pytest.approx(0.0, abs=1e-6)
    two = torch.stack([torch.zeros(5, 4, 3), torch.ones(5, 4, 3)])      # distance sqrt(12) between the two
    assert metrics.apd(two) == pytest.approx(math.sqrt(12), rel=1e-5)   # (d + d) / (2 * 1)
    cases = torch.stack([two, 2 * two])
    assert metrics.apd(cases) == pytest.approx(1.5 * math.sqrt(12), rel=1e-5)


@pytest.mark.parametrize("bad,msg", [(torch.zeros(1, 5, 4, 3), "K=2"), (torch.zeros(3, 0, 4, 3), "empty"),
                                     (torch.full((3, 5, 4, 3), math.nan), "NaN"), (torch.zeros(3, 5), "must be")])
def test_apd_bad_input(bad, msg):
    with pytest.raises(ValueError, match=msg):
        metrics.apd(bad)


def test_noncollision_and_contact_known_answers():
    s = box_scene()
    inside = torch.tensor([[[2.0, 2.0, 0.2], [2.1, 2.0, 0.3], [3.5, 3.5, 0.5], [0.5, 0.5, 1.0]]])   # 2 of 4 inside
    assert metrics.noncollision(s, inside).tolist() == [0.5]
    assert metrics.noncollision(s.sdf, inside).tolist() == [0.5]
    resting = torch.tensor([[[2.0, 2.0, 0.505], [2.0, 2.2, 0.9]]])      # 5 mm above the seat
    assert metrics.contact(s, resting, 0.02).tolist() == [True]
    assert metrics.contact(s, resting, 0.001).tolist() == [False]
    away = resting + torch.tensor([0.0, 0.0, 0.3])
    assert metrics.contact(s, away, 0.02).tolist() == [False]
    assert metrics.min_distance(s, resting).item() == pytest.approx(0.005, abs=1e-6)
    with pytest.raises(ValueError, match="NaN"):
        metrics.noncollision(s, inside * math.nan)


def test_path_and_target_error_known_answers():
    root = torch.zeros(1, 8, 3)
    root[..., 0] = torch.arange(8.0)
    path = root[:, 1::2, :2] + torch.tensor([0.0, 0.1])
    assert metrics.path_error(root, path).item() == pytest.approx(0.1, abs=1e-6)
    joints = torch.zeros(2, 8, 22, 3)
    target = torch.zeros(2, 22, 3)
    target[..., 2] = 0.03
    assert metrics.target_error(joints, target).tolist() == pytest.approx([0.03, 0.03])
    with pytest.raises(ValueError, match="do not match"):
        metrics.path_error(root, path[:, :3])
    with pytest.raises(ValueError, match="target pose must be"):
        metrics.target_error(joints, target[:, :21])


def test_apd_cases_with_mismatched_sample_counts():
    with pytest.raises(ValueError, match="same number of samples"):
        metrics.apd([torch.zeros(5, 4, 3, 3), torch.zeros(6, 4, 3, 3)])
    with pytest.raises(ValueError, match="empty"):
        metrics.apd([])
    two = [torch.stack([torch.zeros(5, 4, 3), torch.ones(5, 4, 3)])] * 3
    assert metrics.apd(two) == pytest.approx(math.sqrt(12), rel=1e-5)


def test_frechet_distance_known_answers():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(4000, 3, generator=g)
    assert metrics.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    # a shifted copy: the covariances are equal, FD = |shift|^2 exactly
    assert metrics.frechet_distance(a, a + torch.tensor([3.0, 0.0, 4.0])) == pytest.approx(25.0, rel=1e-6)
    # scaled by 2 (same mean): FD = tr(S + 4S - 2 * 2S) = tr(S)
    S = torch.cov(a.T.double())
    assert metrics.frechet_distance(a, 2 * a) == pytest.approx(float(S.trace()), rel=1e-3)
    # two independent samples of one Gaussian are close, a wider one is not
    b = torch.randn(4000, 3, generator=g)
    assert metrics.frechet_distance(a, b) < 0.02 < metrics.frechet_distance(a, 1.5 * b)


@pytest.mark.parametrize("a,b,msg", [(torch.zeros(10, 3), torch.zeros(10, 4), "different widths"),
                                     (torch.zeros(1, 3), torch.zeros(10, 3), "at least 2"),
                                     (torch.zeros(0, 3), torch.zeros(10, 3), "at least 2"),
                                     (torch.full((10, 3), math.nan), torch.zeros(10, 3), "NaN"),
                                     (torch.zeros(10), torch.zeros(10), "must be")])
def test_frechet_distance_bad_input(a, b, msg):
    with pytest.raises(ValueError, match=msg):
        metrics.frechet_distance(a, b)


def test_nll_known_answers():
    K = 16
    idx = torch.randint(0, K, (2, 5, 3))
    assert metrics.nll(torch.zeros(2, 5, 3, K), idx) == pytest.approx(math.log(K), rel=1e-6)   # uniform
    sure = torch.nn.functional.one_hot(idx, K).float() * 50
    assert metrics.nll(sure, idx) == pytest.approx(0.0, abs=1e-6)
    half = torch.zeros(2, 5, 3, K)
    half[:, 2:] = sure[:, 2:]
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[:, :2] = True
    assert metrics.nll(half, idx, mask) == pytest.approx(math.log(K), rel=1e-6)
    for bad, msg in [((torch.zeros(2, 5, 3, K), idx[:, :4]), "must match"),
                     ((torch.zeros(2, 5, 3, K), idx + K), r"in \[0, 16\)"),
                     ((torch.zeros(2, 5, 3, K), idx, torch.zeros(2, 5, dtype=torch.bool)), "empty"),
                     ((torch.full((2, 5, 3, K), math.nan), idx), "NaN")]:
        with pytest.raises(ValueError, match=msg):
            metrics.nll(*bad)


def test_foot_skate_known_answers():
    from data_synth.stats import FOOT_JOINTS

    j = torch.zeros(1, 10, 22, 3)
    j[..., 2] = 1.0                                      # everything in the air
    ankle, toe = FOOT_JOINTS[0]
    j[:, :, ankle, 2], j[:, :, toe, 2] = 0.08, 0.03      # the left foot planted
    assert metrics.foot_skate(j) == pytest.approx(0.0)
    j[:, :, [ankle, toe], 0] = torch.arange(10.0)[None, :, None] * 0.01   # sliding 1 cm a frame = 0.3 m/s
    assert metrics.foot_skate(j, fps=30) == pytest.approx(0.3, rel=1e-5)
    j[:, :, [ankle, toe], 2] = 0.5                                          # lifted: sliding in the air is walking
    assert metrics.foot_skate(j) == 0.0
    with pytest.raises(ValueError, match="T >= 2"):
        metrics.foot_skate(j[:, :1])


def standing(T: int, yaw=None):
    """A motion of the rest pose standing on the floor (pelvis 0.98 m up), ``(1, T, 3)``, ``(1, T, 22, 6)``;
    ``yaw (T,)`` turns the pelvis about z."""
    from data_synth.rotations import matrix_to_rot6d, rot_z

    root = torch.zeros(1, T, 3)
    root[..., 2] = 0.98
    R = torch.eye(3).expand(1, T, 22, 3, 3).clone()
    if yaw is not None:
        R[:, :, 0] = rot_z(torch.as_tensor(yaw, dtype=torch.float32))
    return root, matrix_to_rot6d(R)


def test_motion_quality_sliding_planted_feet_known_speed():
    root, rot6d = standing(20)
    q = metrics.motion_quality(root, rot6d, foot_contact=torch.ones(1, 20, 2, dtype=torch.bool))
    assert q["foot_skate"] == pytest.approx(0.0, abs=1e-6) and q["foot_skate_at_contacts"] == pytest.approx(0.0, abs=1e-6)
    root[..., 0] = torch.arange(20.0) * 0.01                                  # the whole body slides 1 cm a frame
    q = metrics.motion_quality(root, rot6d, foot_contact=torch.ones(1, 20, 2, dtype=torch.bool))
    assert q["foot_skate"] == pytest.approx(0.3, rel=1e-4)                   # the height rule: both feet low
    assert q["foot_skate_at_contacts"] == pytest.approx(0.3, rel=1e-4)
    contact = torch.zeros(1, 20, 2, dtype=torch.bool)                         # labelled in the air: nothing counts
    assert metrics.motion_quality(root, rot6d, foot_contact=contact)["foot_skate_at_contacts"] == 0.0
    assert q["jerk"] == pytest.approx(0.0, abs=1e-6)                          # constant velocity: no jerk
    with pytest.raises(ValueError, match="foot_contact"):
        metrics.motion_quality(root, rot6d, foot_contact=torch.ones(1, 19, 2, dtype=torch.bool))


def test_motion_quality_jerk_of_a_cubic():
    root, rot6d = standing(12)
    a = 0.002
    root[..., 0] = a * torch.arange(12.0) ** 3                                # x = a t^3: third difference 6a everywhere
    assert metrics.motion_quality(root, rot6d)["jerk"] == pytest.approx(6 * a, rel=1e-3)
    root[..., 0] = 0.05 * torch.arange(12.0) ** 2                             # a parabola: constant acceleration
    assert metrics.motion_quality(root, rot6d)["jerk"] == pytest.approx(0.0, abs=2e-5)


def test_motion_quality_counts_an_inserted_flip():
    yaw = torch.linspace(0, 0.3, 30)                                          # a slow, smooth turn: 0.6 degrees a frame
    root, rot6d = standing(30, yaw)
    smooth = metrics.motion_quality(root, rot6d, jump_p99=0.02)
    assert smooth["heading_p99_deg"] == pytest.approx(math.degrees(0.3 / 29), rel=1e-3)
    assert smooth["glitch_frames"] == 0
    yaw = yaw.clone()
    yaw[15] += math.pi                                                        # the pelvis flips for one frame
    root, rot6d = standing(30, yaw)
    q = metrics.motion_quality(root, rot6d, jump_p99=0.02)
    assert q["glitch_frames"] == 2                                            # into the flip and out of it
    assert q["heading_p99_deg"] > 170
    assert q["frame_jump_ratio_max"] > 3
    one = metrics.motion_quality(root[0], rot6d[0], jump_p99=0.02)           # one motion without the batch axis
    assert one["glitch_frames"] == 2


def test_motion_quality_bad_input():
    root, rot6d = standing(3)
    with pytest.raises(ValueError, match="at least 4 frames"):
        metrics.motion_quality(root, rot6d)
    root, rot6d = standing(8)
    with pytest.raises(ValueError, match="jump_p99"):
        metrics.motion_quality(root, rot6d, jump_p99=0.0)
    root[0, 3, 0] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        metrics.motion_quality(root, rot6d)


def test_beside_data_ratios():
    out = metrics.beside_data(dict(jerk=0.02, heading_p99_deg=9.0, foot_skate=0.5),
                              dict(jerk=0.01, heading_p99_deg=4.5, foot_skate=0.0))
    assert out["jerk_ratio"] == pytest.approx(2.0) and out["heading_ratio"] == pytest.approx(2.0)
    assert out["data_foot_skate"] == 0.0 and "foot_skate_ratio" not in out
