"""Seeded rooms with furniture: generation, meshes, point clouds, signed distance.

A room is the rectangle ``[0, size_x] x [0, size_y]`` (metres) with walls
around it. Items from the catalogue (``furniture.py``) are placed one by one,
wall items backed against a wall, the others free; each placement must keep
clear of walls, of other items, and of the approach zone in front of every
item a person interacts with, so that the room stays walkable. A room that
cannot be furnished after several tries raises :class:`RoomTooSmallError`.
"""
from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import trimesh

from .checks import check_seed
from .furniture import AFFORDANCES, AGAINST_WALL, LABELS, Item, Surface, make_item
from .sdf import box_sdf, union_sdf

POINT_LABELS: tuple[str, ...] = ("floor", "wall") + LABELS
APPROACH_DEPTH = 0.9   # metres kept free in front of interactive items
GAP = 0.08             # minimum gap between items and to walls


class RoomTooSmallError(ValueError):
    pass


@dataclass(frozen=True)
class SceneConfig:
    """How rooms are drawn. ``furniture`` maps label -> (min count, max count)."""

    size_min: tuple = (4.0, 3.6)
    size_max: tuple = (6.5, 5.5)
    wall_height: float = 2.6
    # cluttered on purpose: free-standing chairs and tables leave gaps that paths pass through, so a
    # motion that ignores the room bumps into things (the non-collision metric can tell)
    furniture: dict = field(
        default_factory=lambda: {"bed": (0, 1), "couch": (0, 1), "chair": (2, 4),
                                 "table": (0, 2), "desk": (0, 1), "cabinet": (0, 2)}
    )
    require: tuple = ("chair", ("bed", "couch"))  # labels (or alternatives) every room must have
    max_tries: int = 40

    def validate(self) -> None:
        for name in ("size_min", "size_max"):
            v = getattr(self, name)
            if len(v) != 2 or not all(np.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"SceneConfig.{name} must be two positive sizes in metres, got {v}")
        if any(a > b for a, b in zip(self.size_min, self.size_max)):
            raise ValueError(f"SceneConfig.size_min {self.size_min} exceeds size_max {self.size_max}")
        if not self.wall_height > 0:
            raise ValueError(f"SceneConfig.wall_height must be positive, got {self.wall_height}")
        for label, (lo, hi) in self.furniture.items():
            if label not in LABELS:
                raise ValueError(f"unknown furniture label {label!r}; the catalogue has {', '.join(LABELS)}")
            if not (0 <= lo <= hi):
                raise ValueError(f"furniture count for {label!r} must satisfy 0 <= min <= max, got ({lo}, {hi})")
        for req in self.require:
            alts = req if isinstance(req, tuple) else (req,)
            for r in alts:
                if r not in LABELS:
                    raise ValueError(f"SceneConfig.require names an unknown label {r!r}; the catalogue has {', '.join(LABELS)}")
            if not any(self.furniture.get(r, (0, 0))[1] >= 1 for r in alts):
                raise ValueError(f"SceneConfig.require asks for {' or '.join(alts)}, but SceneConfig.furniture allows "
                                 f"none of them")


def _points(points) -> torch.Tensor:
    """World points ``(..., 3)`` as float32, finite, or a ValueError saying what is wrong."""
    try:
        pts = torch.as_tensor(points, dtype=torch.float32)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"points must be an array of numbers ({e})") from None
    if pts.shape[-1:] != (3,):
        raise ValueError(f"points must end in 3 coordinates, got shape {tuple(pts.shape)}")
    if not torch.isfinite(pts).all():
        raise ValueError(f"points contain NaN or inf values ({int((~torch.isfinite(pts)).any(-1).sum())} of "
                         f"{pts[..., 0].numel()} points)")
    return pts


@dataclass
class SceneObject:
    id: int
    label: str
    x: float
    y: float
    yaw: float
    item: Item

    # --- item frame <-> world -------------------------------------------------
    def to_world(self, p_local: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        p = np.asarray(p_local, float)
        return np.stack([self.x + c * p[..., 0] - s * p[..., 1], self.y + s * p[..., 0] + c * p[..., 1], p[..., 2]], -1)

    def boxes(self):
        """World boxes: centers (M, 3), halves (M, 3), yaws (M,)."""
        centers = np.stack([self.to_world(c) for c, _ in self.item.boxes])
        halves = np.stack([h for _, h in self.item.boxes])
        return centers, halves, np.full(len(halves), self.yaw)

    def mesh(self) -> trimesh.Trimesh:
        parts = []
        for (c, h) in self.item.boxes:
            T = trimesh.transformations.rotation_matrix(self.yaw, [0, 0, 1])
            T[:3, 3] = self.to_world(c)
            parts.append(trimesh.creation.box(extents=2 * h, transform=T))
        m = trimesh.util.concatenate(parts)
        m.metadata["label"] = self.label
        return m

    @property
    def affordances(self):
        return AFFORDANCES[self.label]

    def surface_world(self, kind: str = "seat"):
        """Interaction surface ``(center (3,), forward (2,), along (2,), Surface)`` in world."""
        surf: Surface | None = getattr(self.item, kind)
        if surf is None:
            raise ValueError(f"{self.label} #{self.id} has no {kind} surface")
        center = self.to_world(np.array([surf.cx, surf.cy, surf.top]))
        fwd = np.array([np.cos(self.yaw), np.sin(self.yaw)])
        along = np.array([-np.sin(self.yaw), np.cos(self.yaw)])
        return center, fwd, along, surf


@dataclass
class Scene:
    id: int
    size: tuple
    wall_height: float
    objects: list

    # --- geometry -------------------------------------------------------------
    def box_arrays(self, object_ids=None):
        """``(centers (M,3), halves (M,3), yaws (M,), owner (M,))`` as float32 tensors (owner int64)."""
        key = None if object_ids is None else tuple(object_ids)
        cache = self.__dict__.setdefault("_box_cache", {})
        if key not in cache:
            cache[key] = self._box_arrays(object_ids)
        return cache[key]

    def _box_arrays(self, object_ids):
        objs = self.objects if object_ids is None else [self.object(i) for i in object_ids]
        if not objs:
            z = torch.zeros(0, 3)
            return z, z, torch.zeros(0), torch.zeros(0, dtype=torch.long)
        cs, hs, ys, ow = [], [], [], []
        for o in objs:
            c, h, y = o.boxes()
            cs.append(c), hs.append(h), ys.append(y), ow.append(np.full(len(y), o.id))
        f = lambda a: torch.tensor(np.concatenate(a), dtype=torch.float32)
        return f(cs), f(hs), f(ys), torch.tensor(np.concatenate(ow), dtype=torch.long)

    def sdf(self, points, object_ids=None) -> torch.Tensor:
        """Signed distance of world points ``(..., 3)`` to the furniture (negative inside).

        ``object_ids`` restricts it to some items (e.g. the target of an interaction). A room without
        furniture (or an empty ``object_ids``) is infinitely far: ``+inf`` everywhere, which the generator's
        clearance tests rely on; ``purposer_lite.metrics.min_distance`` refuses such a room instead.
        """
        pts = _points(points)
        c, h, y, _ = self.box_arrays(object_ids)
        return union_sdf(box_sdf(pts, c, h, y))

    def inside(self, points) -> torch.Tensor:
        """``(...)`` bool: is each point ``(..., 3)`` strictly inside some furniture (sdf < 0)?

        Same answer as ``sdf(points) < 0``, faster: boxes that cannot contain any
        of the points (outside their bounding box) are skipped.
        """
        pts = _points(points)
        c, h, y, _ = self.box_arrays()
        if len(c) == 0:
            return torch.zeros(pts.shape[:-1], dtype=torch.bool)
        flat = pts.reshape(-1, 3)
        lo, hi = flat.min(0).values, flat.max(0).values
        reach = h.norm(dim=-1, keepdim=True)          # a box's bounding sphere radius
        keep = ((c + reach >= lo) & (c - reach <= hi)).all(dim=-1)
        if not keep.any():
            return torch.zeros(pts.shape[:-1], dtype=torch.bool)
        return (box_sdf(pts, c[keep], h[keep], y[keep]) < 0).any(dim=-1)

    def solid(self, points) -> torch.Tensor:
        """``(...)`` bool: is each point ``(..., 3)`` inside furniture or beyond a wall (outside the
        room's rectangle)? What a body must not enter: the non-collision metric counts both, since
        a motion that leaves the room walks through a wall. The floor is not counted (feet rest on it)."""
        pts = _points(points)
        beyond = (pts[..., 0] < 0) | (pts[..., 0] > self.size[0]) | (pts[..., 1] < 0) | (pts[..., 1] > self.size[1])
        return beyond | self.inside(pts)

    def object(self, obj_id: int) -> SceneObject:
        for o in self.objects:
            if o.id == obj_id:
                return o
        raise KeyError(f"scene {self.id} has no object #{obj_id}; it has {self.describe_objects()}")

    def objects_with(self, label: str) -> list:
        if label not in LABELS:
            raise ValueError(f"unknown object label {label!r}; labels are {', '.join(LABELS)}")
        return [o for o in self.objects if o.label == label]

    def describe_objects(self) -> str:
        return ", ".join(f"{o.label} #{o.id}" for o in self.objects) or "no furniture"

    def contains_xy(self, xy, margin: float = 0.0) -> np.ndarray:
        xy = np.asarray(xy, float)
        return (xy[..., 0] >= margin) & (xy[..., 0] <= self.size[0] - margin) & \
               (xy[..., 1] >= margin) & (xy[..., 1] <= self.size[1] - margin)

    # --- meshes and points ----------------------------------------------------
    def room_meshes(self) -> list:
        """Floor and four walls as labelled trimesh meshes (walls 0.1 m thick, outside the room)."""
        sx, sy, h, t = self.size[0], self.size[1], self.wall_height, 0.1
        spec = [("floor", (sx / 2, sy / 2, -0.01), (sx, sy, 0.02)),
                ("wall", (-t / 2, sy / 2, h / 2), (t, sy + 2 * t, h)),
                ("wall", (sx + t / 2, sy / 2, h / 2), (t, sy + 2 * t, h)),
                ("wall", (sx / 2, -t / 2, h / 2), (sx, t, h)),
                ("wall", (sx / 2, sy + t / 2, h / 2), (sx, t, h))]
        out = []
        for label, c, e in spec:
            m = trimesh.creation.box(extents=e, transform=trimesh.transformations.translation_matrix(c))
            m.metadata["label"] = label
            out.append(m)
        return out

    def furniture_meshes(self) -> list:
        return [o.mesh() for o in self.objects]

    def point_cloud(self, n: int, seed: int = 0):
        """Sample ``n`` surface points with per-point labels (indices into :data:`POINT_LABELS`).

        Returns ``points (n, 3) float32`` and ``labels (n,) int64``. Furniture gets
        half the points (area-weighted among items), floor and walls the rest,
        so that small items are not drowned by the walls.
        """
        if n <= 0:
            raise ValueError(f"number of points must be positive, got {n}")
        rng = np.random.default_rng(seed)
        room = [m for m in self.room_meshes() if m.metadata["label"] == "floor"]
        room += [m for m in self.room_meshes() if m.metadata["label"] == "wall"]
        furn = self.furniture_meshes()
        n_furn = n // 2 if furn else 0
        pts, labs = [], []
        for group, count in ((furn, n_furn), (room, n - n_furn)):
            if count == 0:
                continue
            areas = np.array([m.area for m in group])
            counts = rng.multinomial(count, areas / areas.sum())
            for m, k in zip(group, counts):
                if k:
                    p, _ = trimesh.sample.sample_surface(m, int(k), seed=int(rng.integers(2**31)))
                    pts.append(p)
                    labs.append(np.full(int(k), POINT_LABELS.index(m.metadata["label"])))
        return torch.tensor(np.concatenate(pts), dtype=torch.float32), torch.tensor(np.concatenate(labs))

    # --- (de)serialisation ------------------------------------------------------
    def to_dict(self) -> dict:
        def item_dict(it: Item):
            return dict(label=it.label, boxes=[[c.tolist(), h.tolist()] for c, h in it.boxes],
                        footprint=list(it.footprint), params=it.params,
                        seat=asdict(it.seat) if it.seat else None, bed=asdict(it.bed) if it.bed else None)
        return dict(id=self.id, size=list(self.size), wall_height=self.wall_height,
                    objects=[dict(id=o.id, label=o.label, x=o.x, y=o.y, yaw=o.yaw, item=item_dict(o.item))
                             for o in self.objects])

    @classmethod
    def from_dict(cls, d: dict) -> "Scene":
        try:
            objs = []
            for o in d["objects"]:
                it = o["item"]
                item = Item(it["label"], [(np.array(c, float), np.array(h, float)) for c, h in it["boxes"]],
                            tuple(it["footprint"]), seat=Surface(**it["seat"]) if it["seat"] else None,
                            bed=Surface(**it["bed"]) if it["bed"] else None, params=it.get("params", {}))
                objs.append(SceneObject(int(o["id"]), o["label"], float(o["x"]), float(o["y"]), float(o["yaw"]), item))
            scene = cls(int(d["id"]), tuple(d["size"]), float(d["wall_height"]), objs)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"malformed scene description: {e!r}") from None
        for o in scene.objects:
            for what, label in (("label", o.label), ("item label", o.item.label)):
                if label not in LABELS:
                    raise ValueError(f"malformed scene description: object #{o.id} has the unknown {what} "
                                     f"{label!r} (known: {', '.join(LABELS)})")
        return scene


# ---------------------------------------------------------------------------------------------
# generation


def _rect_corners(x, y, yaw, hx, hy):
    c, s = np.cos(yaw), np.sin(yaw)
    loc = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return np.stack([x + c * loc[:, 0] - s * loc[:, 1], y + s * loc[:, 0] + c * loc[:, 1]], -1)


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads given as (4, 2) corners."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _zones(obj: SceneObject):
    """Footprint (grown by GAP/2) and, for interactive items, the approach zone in front."""
    hx, hy = obj.item.footprint
    foot = _rect_corners(obj.x, obj.y, obj.yaw, hx + GAP / 2, hy + GAP / 2)
    if not AFFORDANCES[obj.label]:
        return foot, None
    c, s = np.cos(obj.yaw), np.sin(obj.yaw)
    ax, ay = obj.x + c * (hx + APPROACH_DEPTH / 2), obj.y + s * (hx + APPROACH_DEPTH / 2)
    return foot, _rect_corners(ax, ay, obj.yaw, APPROACH_DEPTH / 2, min(hy, 0.6))


def _inside(corners, size, margin):
    return bool(np.all(corners >= margin) and np.all(corners[:, 0] <= size[0] - margin)
                and np.all(corners[:, 1] <= size[1] - margin))


def _place(item: Item, rng, size, placed, obj_id, tries=60):
    hx, hy = item.footprint
    for _ in range(tries):
        if item.label in AGAINST_WALL:
            wall = int(rng.integers(4))   # 0: x=0, 1: x=max, 2: y=0, 3: y=max; front faces into the room
            yaw = (0.0, np.pi, np.pi / 2, -np.pi / 2)[wall]
            along = size[1] if wall < 2 else size[0]
            t = rng.uniform(hy + GAP, along - hy - GAP) if along > 2 * (hy + GAP) else None
            if t is None:
                continue
            off = hx + GAP
            x, y = ((off, t), (size[0] - off, t), (t, off), (t, size[1] - off))[wall]
        else:
            yaw = rng.uniform(-np.pi, np.pi)
            x, y = rng.uniform(0, size[0]), rng.uniform(0, size[1])
        obj = SceneObject(obj_id, item.label, float(x), float(y), float(yaw), item)
        foot, zone = _zones(obj)
        if not _inside(foot, size, GAP / 2) or (zone is not None and not _inside(zone, size, 0.3)):
            continue
        ok = True
        for other in placed:
            ofoot, ozone = _zones(other)
            if _overlap(foot, ofoot) or (ozone is not None and _overlap(foot, ozone)) or \
               (zone is not None and _overlap(zone, ofoot)):
                ok = False
                break
        if ok:
            return obj
    return None


def generate_scene(scene_id: int, seed: int, config: SceneConfig | None = None, size: tuple | None = None) -> Scene:
    """Draw one room. Deterministic in ``(seed, scene_id, config)``.

    ``size`` fixes the room size instead of drawing it (used to test small rooms).
    """
    cfg = config or SceneConfig()
    cfg.validate()
    seed = check_seed(seed)
    if isinstance(scene_id, bool) or not isinstance(scene_id, numbers.Integral) or scene_id < 0:
        raise ValueError(f"scene_id must be a non-negative integer, got {scene_id!r}")
    if size is not None:
        if len(size) != 2 or not all(np.isfinite(s) and s > 0 for s in size):
            raise ValueError(f"room size must be two positive numbers in metres, got {size}")
    rng = np.random.default_rng([seed, scene_id, 7])
    for _ in range(cfg.max_tries):
        sz = tuple(float(s) for s in size) if size is not None else \
            (float(rng.uniform(cfg.size_min[0], cfg.size_max[0])), float(rng.uniform(cfg.size_min[1], cfg.size_max[1])))
        labels = []
        for label, (lo, hi) in cfg.furniture.items():
            labels += [label] * int(rng.integers(lo, hi + 1))
        for req in cfg.require:
            alts = req if isinstance(req, tuple) else (req,)
            if not any(a in labels for a in alts):
                labels.append(alts[int(rng.integers(len(alts)))])
        # big wall items first, then the rest: placement succeeds more often
        order = sorted(labels, key=lambda l: ("bed", "couch", "desk", "cabinet", "table", "chair").index(l))
        placed, failed = [], False
        for label in order:
            obj = _place(make_item(label, rng), rng, sz, placed, len(placed))
            if obj is None:
                if any(label == r or (isinstance(r, tuple) and label in r) for r in cfg.require):
                    failed = True
                    break
                continue  # optional item that does not fit: leave it out
            placed.append(obj)
        if not failed:
            return Scene(scene_id, sz, cfg.wall_height, placed)
    raise RoomTooSmallError(
        f"could not fit the required furniture {cfg.require} into a room of size "
        f"{size if size is not None else (cfg.size_min, cfg.size_max)} m after {cfg.max_tries} tries; "
        "use a larger room or fewer items"
    )
