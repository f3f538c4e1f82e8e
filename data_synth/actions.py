"""Procedural actions in a scene: walk, sit, stand_up, lie, idle.

Each action is composed of phases (``phases.py``: walk/turn with planted
feet, lower onto a seat, lie back, rise, hold), posed with leg IK, then cut to
a fixed length: clips that *end* in an interaction (sit, lie) keep their last
frames, the others keep their first frames, the way HUMANISE clips are short
motions around one interaction. Style (speed, step length, stance, lean, arm
swing, timing) is drawn per clip from the seeded generator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import phases as ph
from . import posing
from .body_surface import surface_points
from .furniture import AFFORDANCES
from .locomotion import FPS, Feet, Style, execute_steps, minjerk, plan_walk
from .navigation import OccupancyGrid, PathError, resample_path
from .rotations import matrix_to_rot6d
from .scene import Scene

ACTIONS: tuple[str, ...] = ("walk", "sit", "stand_up", "lie", "idle")
OBJECT_ACTIONS = ("sit", "stand_up", "lie")
CONTACT_THRESHOLD = 0.02   # body-to-object distance counted as contact (m), as in HUMANISE


class ActionError(ValueError):
    """An action that cannot be generated as asked (unknown action, wrong object...)."""


@dataclass
class Clip:
    """One motion in world coordinates (T frames at 30 fps)."""

    scene_id: int
    action: str
    object_id: int            # -1 when the action has no target object
    object_label: str         # "none" when the action has no target object
    root: np.ndarray          # (T, 3) pelvis translation
    rot6d: np.ndarray         # (T, J, 6) local joint rotations, 6D (joint 0 = global root)
    joints: np.ndarray        # (T, J, 3) joint positions (FK of the above)
    path: np.ndarray          # (T, 2) the planned 2D route, resampled in arc length
    foot_contact: np.ndarray  # (T, 2) bool, left/right foot planted on the floor
    body_contact: np.ndarray  # (T,) bool, body within CONTACT_THRESHOLD of the target object

    def __len__(self):
        return len(self.root)


def check_action(action: str, scene: Scene | None = None, object_id: int | None = None):
    if action not in ACTIONS:
        raise ActionError(f"unknown action {action!r}; actions are {', '.join(ACTIONS)}")
    if scene is None or action not in OBJECT_ACTIONS:
        return None
    if object_id is None:
        cands = [o for o in scene.objects if action in AFFORDANCES[o.label]]
        if not cands:
            raise ActionError(f"scene {scene.id} has nothing to {action} on; it has {scene.describe_objects()}")
        return cands
    try:
        obj = scene.object(object_id)
    except KeyError as e:
        raise ActionError(str(e.args[0])) from None
    if action not in AFFORDANCES[obj.label]:
        ok = [l for l, a in AFFORDANCES.items() if action in a]
        raise ActionError(f"cannot {action} on a {obj.label} (#{obj.id}); {action} works on {', '.join(ok)}")
    return [obj]


def generate_clip(scene: Scene, grid: OccupancyGrid, action: str, rng: np.random.Generator,
                  frames: int = 64, object_id: int | None = None) -> Clip:
    """Generate one clip of ``frames`` frames of ``action`` in ``scene``.

    ``object_id`` picks the target for sit / stand_up / lie (default: a random
    item that affords the action).
    """
    if frames < 8:
        raise ActionError(f"clips need at least 8 frames, got {frames}")
    cands = check_action(action, scene, object_id)
    style = Style.sample(rng)
    obj = cands[int(rng.integers(len(cands)))] if cands else None
    if action == "walk":
        targets, route, end_aligned = _walk(grid, style, rng, frames)
    elif action == "idle":
        targets, route, end_aligned = _idle(grid, style, rng)
    elif action == "sit":
        targets, route, end_aligned = _sit(scene, grid, obj, style, rng)
    elif action == "stand_up":
        targets, route, end_aligned = _stand_up(scene, obj, style, rng)
    else:
        targets, route, end_aligned = _lie(scene, grid, obj, style, rng)
    n = len(targets.root_pos)
    if n < frames:   # pad with a still pose on the side that is cut otherwise
        pad = ph.hold(targets, frames - n, at=0 if end_aligned else -1)
        targets = ph.cat([pad, targets] if end_aligned else [targets, pad])
    idx = np.arange(len(targets.root_pos))
    idx = idx[-frames:] if end_aligned else idx[:frames]
    targets = ph.take(targets, idx)
    return _finish(scene, action, obj, targets, route, frames)


def _finish(scene, action, obj, targets, route, frames) -> Clip:
    posed = posing.pose(targets)
    joints = posed["joints"]
    if obj is not None:
        d = scene.sdf(surface_points(joints, posed["grot"]), [obj.id]).min(dim=-1).values.numpy()
        body_contact = d < CONTACT_THRESHOLD
    else:
        body_contact = np.zeros(frames, bool)
    import torch
    rot6d = matrix_to_rot6d(torch.tensor(posed["rot"], dtype=torch.float32)).numpy()
    ankle_h = targets.ankles[:, :, 2]
    foot_contact = ankle_h < 0.08 + 1e-3   # planted feet sit at ankle height exactly
    planted = np.r_[[[True, True]], np.linalg.norm(np.diff(targets.ankles[:, :, :2], axis=0), axis=-1) < 1e-4]
    foot_contact &= planted | np.r_[planted[1:], [[True, True]]]
    return Clip(scene.id, action, obj.id if obj else -1, obj.label if obj else "none",
                targets.root_pos.astype(np.float32), rot6d, joints.numpy(),
                resample_path(np.asarray(route, float), frames).astype(np.float32),
                foot_contact, body_contact)


# ---------------------------------------------------------------------------------------------


def _walk(grid, style, rng, frames):
    speed = style.step_length / (style.step_time + style.double_support)
    want = speed * frames / FPS * rng.uniform(0.8, 1.3)
    start = grid.random_free_point(rng)
    route = None
    for _ in range(20):
        goal = grid.random_free_point(rng)
        if np.linalg.norm(goal - start) < 0.6 * want:
            continue
        try:
            route = grid.astar(start, goal)
            break
        except PathError:
            continue
    if route is None:
        route = np.array([start, start])
    d0 = route[1] - route[0]
    yaw0 = np.arctan2(d0[1], d0[0]) + rng.uniform(-0.3, 0.3)
    feet = Feet.standing(start, yaw0, style.stance_width)
    steps, _ = plan_walk(feet, route, style)
    gait = execute_steps(feet, steps, style)
    return ph.walk_targets(gait, style, rng), route, False


def _idle(grid, style, rng):
    c = grid.random_free_point(rng)
    yaw0 = rng.uniform(-np.pi, np.pi)
    turn = rng.choice([0.0, rng.uniform(-np.pi, np.pi)], p=[0.3, 0.7])
    feet = Feet.standing(c, yaw0, style.stance_width)
    steps, _ = plan_walk(feet, np.array([c]), style, final_yaw=yaw0 + turn)
    gait = execute_steps(feet, steps, style)
    t = ph.walk_targets(gait, style, rng)
    rest = ph.hold(t, int(rng.integers(20, 60)))
    n = len(rest.root_pos)
    phase = np.linspace(0, rng.uniform(1, 3) * np.pi, n)
    rest.head_pitch = rest.head_pitch + 0.15 * np.sin(phase)       # look around a little
    rest.spine = rest.spine + np.stack([0.03 * np.sin(phase), np.zeros(n), 0.1 * np.sin(0.7 * phase)], -1)
    return ph.cat([t, rest]), np.array([c, c]), False


def _seat_spot(obj, rng):
    _, _, _, surf = obj.surface_world("seat")
    room = max(0.0, surf.width / 2 - 0.45)
    return rng.uniform(-room, room) if obj.label != "chair" else 0.0


def _approach(grid, feet_goal: Feet, obj, style, rng):
    """Walk from a free point to the given final feet spots (and heading).

    The turn happens a little in front of the spot (feet sweep wide while
    turning), then one small step back per foot lands exactly on it.
    """
    fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
    c = feet_goal.center() + 0.2 * fwd
    side = np.array([-fwd[1], fwd[0]])
    route = [c]
    for _ in range(12):
        a = c + fwd * rng.uniform(0.45, 0.85) + side * rng.uniform(-0.6, 0.6)
        if not grid.is_free(a):
            continue
        start = None
        for _ in range(10):
            s = grid.random_free_point(rng)
            if 0.4 < np.linalg.norm(s - a) < 2.2:
                start = s
                break
        if start is None:
            route = [a, c]
            break
        try:
            route = list(grid.astar(start, a)) + [c]
            break
        except PathError:
            continue
    route = np.array(route if len(route) > 1 else [c + fwd * 0.5, c])
    d0 = route[1] - route[0]
    feet = Feet.standing(route[0], np.arctan2(d0[1], d0[0]), style.stance_width)
    steps, _ = plan_walk(feet, route, style, final_feet=feet_goal)
    gait = execute_steps(feet, steps, style)
    return ph.walk_targets(gait, style, rng), route


def _lower(standing, seated, rng):
    """Frames from the end of a walk down onto the seat (feet stay planted)."""
    n = int(rng.integers(20, 28))
    u = np.arange(1, n + 1) / n
    back = minjerk(np.clip(u / 0.75, 0, 1))
    down = minjerk(np.clip((u - 0.12) / 0.88, 0, 1))
    t = ph.blend(standing, seated, n, {"root_rot": minjerk(u)})
    p0, p1 = standing.root_pos[-1], seated.root_pos[0]
    t.root_pos = np.stack([p0[0] + back * (p1[0] - p0[0]), p0[1] + back * (p1[1] - p0[1]),
                           p0[2] + down * (p1[2] - p0[2])], -1)
    bump = 0.45 * np.sin(np.pi * np.clip(u / 0.9, 0, 1)) ** 2       # lean forward while lowering
    t.root_rot = t.root_rot @ posing.ry(bump)
    t.spine[:, 0] += 0.3 * bump
    t.ankles[:] = seated.ankles[0]
    t.foot_rot[:] = seated.foot_rot[0]
    return t


def _sit(scene, grid, obj, style, rng):
    seated, _ = ph.seated(scene, obj, _seat_spot(obj, rng), rng)
    walk, route = _approach(grid, ph.feet_of(seated), obj, style, rng)
    low = _lower(walk, seated, rng)
    return ph.cat([walk, low, ph.hold(seated, int(rng.integers(4, 12)))]), route, True


def _stand_up(scene, obj, style, rng):
    seated, _ = ph.seated(scene, obj, _seat_spot(obj, rng), rng)
    feet = ph.feet_of(seated)
    fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
    c = feet.center()
    route = np.array([c, c + fwd * rng.uniform(0.5, 0.8)])
    steps, _ = plan_walk(feet, route, style)
    gait = execute_steps(feet, steps, style)
    walk = ph.walk_targets(gait, style, rng)
    rise = ph.take(_lower(ph.take(walk, [0]), seated, rng), slice(None, None, -1))
    return ph.cat([ph.hold(seated, int(rng.integers(4, 15))), rise, walk]), route, False


def _lie(scene, grid, obj, style, rng):
    _, _, _, surf = obj.surface_world("bed")
    head = surf.head_dir if surf.head_dir else 1
    # pelvis along the bed so that the body (0.75 m towards the head, 1.0 m towards the feet) fits
    lo, hi = -surf.width / 2 + 1.0, surf.width / 2 - 0.75
    if head < 0:
        lo, hi = -hi, -lo
    along = float(np.clip(head * 0.125 + rng.uniform(-0.05, 0.05), lo, hi)) if lo <= hi else head * 0.125
    seated, _ = ph.seated(scene, obj, along, rng, lean=0.0)
    lying = ph.lying(scene, obj, along, head, rng)
    walk, route = _approach(grid, ph.feet_of(seated), obj, style, rng)
    low = _lower(walk, seated, rng)
    n = int(rng.integers(26, 34))
    u = np.arange(1, n + 1) / n
    lie = ph.blend(seated, lying, n, {"root_rot": minjerk(u)})
    # feet: first up (clear the mattress edge), then across onto the bed
    a0, a1 = seated.ankles[0], lying.ankles[0]
    top = surf.top + 0.2
    zu = np.where((u < 0.45)[:, None], a0[:, 2][None] + (top - a0[:, 2][None]) * minjerk(u / 0.45)[:, None],
                  top + (a1[:, 2][None] - top) * minjerk((u - 0.45) / 0.55)[:, None])
    xy = a0[None, :, :2] + minjerk((u - 0.2) / 0.8)[:, None, None] * (a1[None, :, :2] - a0[None, :, :2])
    lie.ankles = np.concatenate([xy, zu[..., None]], -1)
    lie = ph.lift_clear(scene, lie, [obj.id])   # other items are beyond the approach zone
    return ph.cat([walk, low, lie, ph.hold(lying, int(rng.integers(4, 10)))]), route, True
