"""The furniture catalogue: each item is a few boxes plus its interaction surfaces.

Every item is built in its own frame: origin on the floor at the centre of its
footprint, +x pointing to the *front* (the side a person approaches from),
z up. Boxes are axis-aligned in that frame, so the scene's exact signed
distance is a min over boxes (``sdf.py``). Dimensions are drawn from ranges
typical of real furniture (metres), so every seeded room differs.

Interaction surfaces are data:
- ``seat``: where the buttocks rest, ``(cx, cy, top_z, depth_x, width_y)``;
  sitting faces +x, so the approach side is the front.
- ``bed``: the lying surface, same fields, plus ``head_dir``: which end (+1 = +y,
  -1 = -y) the head goes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LABELS: tuple[str, ...] = ("chair", "couch", "bed", "table", "desk", "cabinet")
# Which actions each label supports (the rest are obstacles).
AFFORDANCES: dict[str, tuple[str, ...]] = {
    "chair": ("sit", "stand_up"),
    "couch": ("sit", "stand_up", "lie"),
    "bed": ("sit", "stand_up", "lie"),
    "table": (),
    "desk": (),
    "cabinet": (),
}
# Items that stand with their back against a wall.
AGAINST_WALL = {"couch", "bed", "desk", "cabinet"}


@dataclass
class Surface:
    cx: float
    cy: float
    top: float
    depth: float   # extent along x (front-back)
    width: float   # extent along y
    head_dir: int = 0


@dataclass
class Item:
    """A furniture item in its own frame (see module docstring)."""

    label: str
    boxes: list            # list of (center (3,), half extents (3,)) in the item frame
    footprint: tuple       # (half_x, half_y) of the bounding rectangle
    seat: Surface | None = None
    bed: Surface | None = None
    params: dict = field(default_factory=dict)


def _box(cx, cy, cz, sx, sy, sz):
    return (np.array([cx, cy, cz], float), np.array([sx / 2, sy / 2, sz / 2], float))


def _legs(dx, dy, h, t):
    """Four square legs of side t under a top of size (dx, dy), height h."""
    ox, oy = dx / 2 - t / 2, dy / 2 - t / 2
    return [_box(sx * ox, sy * oy, h / 2, t, t, h) for sx in (-1, 1) for sy in (-1, 1)]


def make_chair(rng: np.random.Generator) -> Item:
    d, w = rng.uniform(0.46, 0.56), rng.uniform(0.44, 0.54)
    h = rng.uniform(0.42, 0.48)        # seat top
    t, back_h, back_t = 0.04, rng.uniform(0.38, 0.5), 0.05
    boxes = _legs(d, w, h - t, t) + [_box(0, 0, h - t / 2, d, w, t)]
    boxes.append(_box(-d / 2 + back_t / 2, 0, h + back_h / 2, back_t, w, back_h))
    seat = Surface(back_t / 2, 0.0, h, d - back_t, w)
    return Item("chair", boxes, (d / 2, w / 2), seat=seat, params=dict(seat_height=h))


def make_couch(rng: np.random.Generator) -> Item:
    d, w = rng.uniform(0.85, 0.95), rng.uniform(2.2, 2.5)
    h = rng.uniform(0.40, 0.45)
    back_t, back_h = rng.uniform(0.18, 0.24), rng.uniform(0.35, 0.45)
    arm_t, arm_h = rng.uniform(0.12, 0.16), rng.uniform(0.18, 0.25)
    inner_w = w - 2 * arm_t
    boxes = [
        _box(0, 0, h / 2, d, inner_w, h),                                     # base + cushion
        _box(-d / 2 + back_t / 2, 0, h + back_h / 2, back_t, inner_w, back_h),  # backrest
    ]
    for s in (-1, 1):
        boxes.append(_box(0, s * (w / 2 - arm_t / 2), (h + arm_h) / 2, d, arm_t, h + arm_h))
    seat = Surface(back_t / 2, 0.0, h, d - back_t, inner_w, head_dir=int(rng.choice([-1, 1])))
    return Item("couch", boxes, (d / 2, w / 2), seat=seat, bed=seat, params=dict(seat_height=h))


def make_bed(rng: np.random.Generator) -> Item:
    # the long axis is y so that the front (+x) is a long side to approach from
    d, w = rng.uniform(1.4, 1.7), rng.uniform(2.0, 2.2)
    h = rng.uniform(0.45, 0.52)        # mattress top
    head_t, head_h = 0.06, rng.uniform(0.4, 0.6)
    head_dir = int(rng.choice([-1, 1]))
    boxes = [
        _box(0, -head_dir * head_t / 2, h / 2, d, w - head_t, h),
        _box(0, head_dir * (w / 2 - head_t / 2), (h + head_h) / 2, d, head_t, h + head_h),
    ]
    mattress = Surface(0.0, -head_dir * head_t / 2, h, d, w - head_t, head_dir=head_dir)
    return Item("bed", boxes, (d / 2, w / 2), seat=mattress, bed=mattress, params=dict(seat_height=h))


def make_table(rng: np.random.Generator) -> Item:
    d, w = rng.uniform(0.7, 1.0), rng.uniform(0.9, 1.5)
    h, t = rng.uniform(0.7, 0.76), 0.04
    boxes = _legs(d, w, h - t, 0.06) + [_box(0, 0, h - t / 2, d, w, t)]
    return Item("table", boxes, (d / 2, w / 2))


def make_desk(rng: np.random.Generator) -> Item:
    d, w = rng.uniform(0.55, 0.7), rng.uniform(1.0, 1.4)
    h, t = rng.uniform(0.72, 0.76), 0.04
    pedestal_w = 0.4
    boxes = [
        _box(0, 0, h - t / 2, d, w, t),
        _box(0, w / 2 - pedestal_w / 2, (h - t) / 2, d, pedestal_w, h - t),    # drawers
        _box(0, -w / 2 + 0.03, (h - t) / 2, d, 0.06, h - t),                 # side panel
    ]
    return Item("desk", boxes, (d / 2, w / 2))


def make_cabinet(rng: np.random.Generator) -> Item:
    d, w, h = rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.2), rng.uniform(0.8, 1.9)
    return Item("cabinet", [_box(0, 0, h / 2, d, w, h)], (d / 2, w / 2))


CATALOGUE = {
    "chair": make_chair,
    "couch": make_couch,
    "bed": make_bed,
    "table": make_table,
    "desk": make_desk,
    "cabinet": make_cabinet,
}
assert tuple(CATALOGUE) == LABELS


def make_item(label: str, rng: np.random.Generator) -> Item:
    if label not in CATALOGUE:
        raise ValueError(f"unknown furniture label {label!r}; the catalogue has {', '.join(LABELS)}")
    return CATALOGUE[label](rng)
