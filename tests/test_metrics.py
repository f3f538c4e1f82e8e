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
