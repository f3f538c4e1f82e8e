import json
import math

import numpy as np
import pytest
import torch

from data_synth import dataset
from data_synth.dataset import DatasetConfig, DatasetError
from data_synth.frames import clip_to_world, world_to_clip
from data_synth.rotations import rot6d_to_matrix
from data_synth.skeleton import forward_kinematics


def test_split_by_scene_and_counts(debug_dataset):
    ds = debug_dataset
    tr, te = set(ds.train["scene_id"].tolist()), set(ds.test["scene_id"].tolist())
    assert tr and te and not (tr & te)
    assert set(ds.scene_ids("train")) == tr and set(ds.scene_ids("test")) == te
    assert len(ds) == 5 * 10
    assert ds.train["rot6d"].shape[1:] == (64, 22, 6)
    assert ds.train["points"].shape[1:] == (512, 3)


def test_canonical_frame(debug_dataset):
    d = debug_dataset.train
    assert torch.allclose(d["root"][:, 0, :2], torch.zeros(len(d["root"]), 2), atol=1e-5)
    fwd = d["rot6d"][:, 0, 0, :2]                     # first column of the root rotation, xy
    yaw = torch.atan2(fwd[:, 1], fwd[:, 0])
    assert float(yaw.abs().max()) < 1e-4
    joints, _ = forward_kinematics(rot6d_to_matrix(d["rot6d"]), d["root"])
    assert torch.allclose(joints, d["joints"], atol=1e-4)


def test_scene_points_in_clip_frame(debug_dataset):
    ds = debug_dataset
    for i in range(0, 20, 5):
        c = ds.clip("train", i)
        scene = ds.scene(int(c["scene_id"]))
        world = clip_to_world(c["points"], c["frame"].tolist())
        furn = c["point_labels"] >= 2
        # furniture points sit on the furniture surface once mapped back to the room
        assert float(scene.sdf(world[furn]).abs().max()) < 1e-3
        floor = c["point_labels"] == 0
        assert float(world[floor][:, 2].abs().max()) < 0.021
        # ...and they were cropped around the clip's first frame
        centre = clip_to_world(c["root"][:1], c["frame"].tolist())[0, :2]
        assert float((world[:, :2] - centre).norm(dim=-1).max()) <= 3.0 + 1e-4


def test_scene_crop_does_not_see_the_future(scene, grid):
    """What the model sees of the room depends on the first frame only: move every later frame
    of a clip (here by 2 m) and the crop stays the same, point for point."""
    from dataclasses import replace as dc_replace

    from data_synth.actions import generate_clip

    cfg = DatasetConfig()
    pts, labs = scene.point_cloud(cfg.points_per_scene, seed=0)
    pts, labs = pts.numpy().astype(np.float64), labs.numpy()
    clip = generate_clip(scene, grid, "sit", np.random.default_rng(3))
    moved = dc_replace(clip, root=clip.root.copy(), joints=clip.joints.copy())
    moved.root[1:, :2] += 2.0
    moved.joints[1:, :, :2] += 2.0
    a = dataset.canonicalise(clip, pts, labs, cfg, np.random.default_rng(5))
    b = dataset.canonicalise(moved, pts, labs, cfg, np.random.default_rng(5))
    assert np.array_equal(a["points"], b["points"]) and np.array_equal(a["point_labels"], b["point_labels"])
    assert not np.allclose(a["root"], b["root"])                       # (the motion did change)
    # ...while moving the first frame moves the crop
    first = dc_replace(clip, root=clip.root.copy())
    first.root[0, :2] += 1.0
    c = dataset.canonicalise(first, pts, labs, cfg, np.random.default_rng(5))
    assert not np.array_equal(a["points"], c["points"])


def test_interaction_clips_vary_where_they_end(debug_dataset):
    """Where a sit or lie clip ends, seen from its first frame, must vary (issue 15): otherwise a
    target pose says nothing the action does not, and a model learns to ignore it."""
    from data_synth.stats import end_spread

    s = end_spread(list(debug_dataset.splits.values()))
    for a in ("sit", "lie"):
        if a in s["end_offset_std_m"]:
            assert min(s["end_offset_std_m"][a]) > 0.15, (a, s)
            assert s["start_to_end_m"][a]["p90"] - s["start_to_end_m"][a]["p10"] > 0.3, (a, s)


def test_world_clip_round_trip():
    p = np.random.default_rng(0).normal(size=(10, 3))
    f = (1.5, -2.0, 0.7)
    assert np.allclose(clip_to_world(world_to_clip(p, f), f), p)
    q = world_to_clip(np.array([[1.5 + math.cos(0.7), -2.0 + math.sin(0.7), 0.0]]), f)
    assert np.allclose(q, [[1.0, 0.0, 0.0]])


def test_cache_and_determinism(debug_dataset_dir, tmp_path):
    before = (debug_dataset_dir / "train.pt").stat().st_mtime_ns
    dataset.build(debug_dataset_dir, "debug", 0, workers=1, progress=False)
    assert (debug_dataset_dir / "train.pt").stat().st_mtime_ns == before      # reused, not rebuilt
    again = dataset.build(tmp_path / "again", "debug", 0, workers=2, progress=False)
    m1 = json.loads((debug_dataset_dir / "manifest.json").read_text())
    m2 = json.loads((again / "manifest.json").read_text())
    assert m1["files"] == m2["files"]                                        # byte-identical builds
    other = dataset.build(tmp_path / "other", "debug", 1, workers=1, progress=False)
    assert json.loads((other / "manifest.json").read_text())["files"] != m1["files"]


def test_missing_and_corrupt(tmp_path, debug_dataset_dir):
    with pytest.raises(DatasetError, match="no dataset directory"):
        dataset.load(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no manifest.json"):
        dataset.load(tmp_path / "empty")
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(debug_dataset_dir, bad)
    size = (bad / "train.pt").stat().st_size
    (bad / "train.pt").write_bytes(b"not a torch file".ljust(size, b"."))      # same size: past the cheap check
    with pytest.raises(DatasetError, match="train.pt is corrupt"):
        dataset.load(bad)
    with pytest.raises(DatasetError, match="checksum"):
        dataset.load(bad, verify=True)
    (bad / "train.pt").write_bytes(b"not a torch file")
    with pytest.raises(DatasetError, match=f"train.pt has 16 bytes, its manifest says {size}"):
        dataset.load(bad)
    (bad / "manifest.json").write_text("{ truncated")
    with pytest.raises(DatasetError, match="corrupt"):
        dataset.load(bad)
    (bad / "manifest.json").unlink()
    shutil.copy(debug_dataset_dir / "manifest.json", bad / "manifest.json")
    shutil.copy(debug_dataset_dir / "train.pt", bad / "train.pt")
    (bad / "test.pt").unlink()
    with pytest.raises(DatasetError, match="test.pt is missing"):
        dataset.load(bad)


@pytest.mark.parametrize("kw,msg", [
    (dict(frames=7), "even"), (dict(train_scenes=0), "positive"), (dict(clips_per_scene=-3), "positive"),
    (dict(action_mix={"fly": 1.0}), "unknown action"), (dict(crop_radius=0.0), "crop_radius"),
])
def test_bad_config(kw, msg, tmp_path):
    with pytest.raises(ValueError, match=msg):
        dataset.build(tmp_path, DatasetConfig(**kw))


def test_unknown_preset(tmp_path):
    with pytest.raises(ValueError, match="unknown preset 'huge'.*tiny"):
        dataset.build(tmp_path, "huge")


def test_stats_ground_truth(debug_dataset):
    from data_synth.stats import dataset_stats
    s = dataset_stats(debug_dataset)
    assert s["clips"] == 50 and s["train_scenes"] == 3 and s["test_scenes"] == 2
    assert s["scenes_in_both_splits"] == 0
    assert sum(s["clips_per_action"].values()) == 50
    assert s["gt_noncollision"] >= 0.99 and s["gt_contact_002"] >= 0.95 and s["foot_skate"] <= 0.05
    for a, q in s["start_to_end_m"].items():
        assert 0 <= q["p10"] <= q["p50"] <= q["p90"], (a, q)
    assert set(s["end_offset_std_m"]) <= set(s["clips_per_action"])


def test_end_spread_known_answer():
    from data_synth.actions import ACTIONS
    from data_synth.stats import end_spread

    root = torch.zeros(4, 8, 3)
    root[:, -1, :2] = torch.tensor([[1.0, 0.0], [3.0, 0.0], [0.0, 2.0], [0.0, -2.0]])
    s = end_spread([dict(root=root, action=torch.full((4,), ACTIONS.index("sit")))])
    assert s["end_offset_std_m"]["sit"] == pytest.approx([float(torch.tensor([1.0, 3, 0, 0]).std()),
                                                         float(torch.tensor([0.0, 0, 2, -2]).std())], abs=1e-3)
    assert s["start_to_end_m"]["sit"]["p50"] == pytest.approx(2.0)
