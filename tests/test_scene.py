import numpy as np
import pytest
import torch
import trimesh

from data_synth.furniture import AFFORDANCES, LABELS, make_item
from data_synth.scene import (POINT_LABELS, RoomTooSmallError, Scene, SceneConfig, _overlap, _rect_corners,
                              generate_scene)


def test_catalogue_has_required_items():
    for label in ("chair", "couch", "bed", "table"):
        assert label in LABELS
    assert "desk" in LABELS or "cabinet" in LABELS
    rng = np.random.default_rng(0)
    for label in LABELS:
        item = make_item(label, rng)
        assert item.boxes and all(np.all(h > 0) for _, h in item.boxes)
        if "sit" in AFFORDANCES[label]:
            assert item.seat is not None and 0.35 < item.seat.top < 0.6
        if "lie" in AFFORDANCES[label]:
            assert item.bed is not None and item.bed.width > 1.75   # a 1.75 m body fits
    with pytest.raises(ValueError, match="unknown furniture label 'sofa'"):
        make_item("sofa", rng)


def test_deterministic_by_seed_and_varied():
    a, b = generate_scene(5, seed=1), generate_scene(5, seed=1)
    assert a.to_dict() == b.to_dict()
    c = generate_scene(5, seed=2)
    assert a.to_dict() != c.to_dict()
    sizes = {tuple(np.round(generate_scene(i, 0).size, 2)) for i in range(10)}
    assert len(sizes) == 10


def test_furniture_inside_room_without_overlap():
    for i in range(20):
        s = generate_scene(i, seed=0)
        labels = [o.label for o in s.objects]
        assert "chair" in labels and ("bed" in labels or "couch" in labels)
        rects = []
        for o in s.objects:
            corners = _rect_corners(o.x, o.y, o.yaw, *o.item.footprint)
            assert np.all(corners > -1e-9) and np.all(corners[:, 0] < s.size[0]) and np.all(corners[:, 1] < s.size[1])
            rects.append(corners)
        for i1 in range(len(rects)):
            for i2 in range(i1 + 1, len(rects)):
                assert not _overlap(rects[i1], rects[i2])


def test_sdf_matches_trimesh(scene):
    """Magnitude: trimesh's exact distance to the furniture triangles. Sign: trimesh's
    containment test on each (watertight) box part; its containment on the whole,
    non-watertight union of touching parts is unreliable, so we do not use it."""
    rng = np.random.default_rng(0)
    mesh = trimesh.util.concatenate(scene.furniture_meshes())
    lo, hi = mesh.bounds
    pts = rng.uniform(lo - 0.3, hi + 0.3, size=(3000, 3))
    surf, face = trimesh.sample.sample_surface(mesh, 500, seed=1)
    pts = np.concatenate([pts, surf - 0.01 * mesh.face_normals[face]])   # just inside the surface
    ours = scene.sdf(torch.tensor(pts)).numpy()
    dist = np.abs(trimesh.proximity.signed_distance(mesh, pts))
    inside = np.zeros(len(pts), bool)
    for o in scene.objects:
        for c, h in o.item.boxes:
            T = trimesh.transformations.rotation_matrix(o.yaw, [0, 0, 1])
            T[:3, 3] = o.to_world(c)
            inside |= trimesh.creation.box(extents=2 * h, transform=T).contains(pts)
    assert inside.sum() > 300 and (~inside).sum() > 1000
    np.testing.assert_allclose(np.abs(ours), dist, atol=1e-4)
    assert np.array_equal(ours < 0, inside)


def test_sdf_known_points(scene):
    obj = scene.objects[0]
    c, h, _ = obj.boxes()
    inside = torch.tensor(c[0])[None].float()
    assert float(scene.sdf(inside)) < 0 and bool(scene.inside(inside))
    top = c[0][2] + h[0][2]
    above = torch.tensor([[c[0][0], c[0][1], top + 0.1]])    # 10 cm above the middle of the first box
    assert abs(float(scene.sdf(above, [obj.id])) - 0.1) < 1e-5
    with pytest.raises(ValueError, match="3 coordinates"):
        scene.sdf(torch.zeros(4, 2))


def test_inside_agrees_with_sdf(scene):
    pts = torch.rand(5000, 3) * torch.tensor([scene.size[0], scene.size[1], 1.2])
    assert torch.equal(scene.inside(pts), scene.sdf(pts) < 0)


def test_point_cloud(scene):
    pts, labels = scene.point_cloud(4000, seed=3)
    assert pts.shape == (4000, 3) and labels.shape == (4000,)
    assert int(labels.max()) < len(POINT_LABELS)
    furn = labels >= 2
    assert furn.sum() >= 1900
    # furniture points lie on the furniture surface
    assert float(scene.sdf(pts[furn]).abs().max()) < 1e-4
    assert torch.allclose(pts, scene.point_cloud(4000, seed=3)[0])
    with pytest.raises(ValueError):
        scene.point_cloud(0)


def test_round_trip_dict(scene):
    again = Scene.from_dict(scene.to_dict())
    pts = torch.rand(100, 3) * 4
    assert torch.allclose(scene.sdf(pts), again.sdf(pts))
    with pytest.raises(ValueError, match="malformed"):
        Scene.from_dict({"id": 1})


@pytest.mark.parametrize("cfg,msg", [
    (SceneConfig(size_min=(-1, 4)), "positive"),
    (SceneConfig(size_min=(0, 4)), "positive"),
    (SceneConfig(size_min=(8, 8), size_max=(7, 7)), "exceeds"),
    (SceneConfig(wall_height=0), "wall_height"),
    (SceneConfig(furniture={"sofa": (0, 1)}), "unknown furniture label"),
    (SceneConfig(furniture={"chair": (2, 1)}), "min <= max"),
])
def test_bad_config(cfg, msg):
    with pytest.raises(ValueError, match=msg):
        generate_scene(0, 0, cfg)


def test_room_too_small():
    with pytest.raises(RoomTooSmallError, match="could not fit"):
        generate_scene(0, 0, SceneConfig(max_tries=5), size=(1.5, 1.5))
    with pytest.raises(ValueError, match="positive"):
        generate_scene(0, 0, size=(3.0, -2.0))
