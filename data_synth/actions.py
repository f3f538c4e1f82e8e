"""Procedural actions in a scene: walk, sit, stand_up, lie, idle.

Each action is a *performance* composed of phases (``phases.py``: walk/turn with
planted feet, lower onto a seat, lie back, rise, hold), posed with leg IK, and a
clip is a window of it, the way HUMANISE clips are short motions around one
interaction:

- sit and lie clips end in the interaction (held a few frames, sometimes up to 0.6 s); the performance
  starts 0.3 to 2.5 m from where the pelvis ends on the seat or bed (a fifth of them within 0.6 m: the
  body standing by the seat, turned any way), anywhere around it and facing anywhere,
  so the window may start standing, mid-stride or mid-turn, but always upright: never
  already lowering onto the seat, where nothing would be left for the target pose to decide;
- walk clips are windows of a longer walk from a standstill to a standstill: its start, its
  end, or a random offset, so they may start or end mid-stride;
- stand_up clips start seated (held a random time), idle clips start standing.

Where the body ends relative to where the clip starts must vary, or a model conditioned
on a target pose learns that the pose says nothing new and ignores it (DESIGN.md): the
seat spot, how deep and how turned one sits, the feet, the lying spot, depth and turn are
drawn independently. Style (speed, step length, stance, lean, arm swing, timing) is
drawn per clip from the seeded generator.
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
CONTACT_ACTIONS = ("sit", "lie")   # end touching their object: contact and target error judge their last frame
CONTACT_THRESHOLD = 0.02   # body-to-object distance counted as contact (m), as in HUMANISE
NEAR_START = 0.2           # share of sit / lie performances that start standing by the seat (0.35-0.6 m from it)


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
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)):
        raise ActionError(f"frames must be a whole number of frames, got {frames!r}")
    if frames < 8:
        raise ActionError(f"clips need at least 8 frames, got {frames}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator (np.random.default_rng(seed)), got {type(rng).__name__}")
    cands = check_action(action, scene, object_id)
    style = Style.sample(rng)
    obj = cands[int(rng.integers(len(cands)))] if cands else None
    if action == "walk":
        targets, route, window = _walk(grid, style, rng, frames)
    elif action == "idle":
        targets, route, window = _idle(grid, style, rng)
    elif action == "sit":
        targets, route, window = _sit(scene, grid, obj, style, rng)
    elif action == "stand_up":
        targets, route, window = _stand_up(scene, grid, obj, style, rng)
    else:
        targets, route, window = _lie(scene, grid, obj, style, rng)
    targets = _window(targets, frames, window, rng)
    return _finish(scene, action, obj, targets, route, frames)


def _window(t, frames: int, where: str, rng):
    """The clip's ``frames`` of a performance: its last frames (``"end"``), its first (``"start"``),
    or (``"any"``) either of them or a window at a random offset. A performance shorter than the clip is padded with
    a still pose on the side the window would otherwise cut."""
    n = len(t.root_pos)
    if n < frames:
        pad = ph.hold(t, frames - n, at=0 if where == "end" else -1)
        return ph.cat([pad, t] if where == "end" else [t, pad])
    if where == "any":                      # a third from the standstill, a fifth to it, the rest anywhere
        where = rng.choice(["start", "end", "random"], p=[0.3, 0.2, 0.5])
    off = {"end": n - frames, "start": 0}.get(where)
    if off is None:
        off = int(rng.integers(0, n - frames + 1))
    return ph.take(t, np.arange(off, off + frames))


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
    """A walk from a standstill to a standstill, longer than the clip (it is cut at a random offset);
    two in five start facing anywhere and turn towards the route first."""
    speed = style.step_length / (style.step_time + style.double_support)
    want = speed * frames / FPS * rng.uniform(1.0, 1.8)
    start = grid.random_free_point(rng)
    dist, route_to = grid.routes_from(start)
    route, best = None, 0.0
    for _ in range(20):               # a reachable goal far enough away, else the farthest one drawn
        goal = grid.random_free_point(rng)
        d = float(np.linalg.norm(goal - start))
        if d < max(best, 0.5) or not np.isfinite(dist[grid.cell(goal)]):
            continue
        route, best = goal, d
        if d >= 0.6 * want:
            break
    route = route_to(route) if route is not None else np.array([start, start])
    d0 = route[1] - route[0]
    # mostly facing the way out, else facing anywhere and turning on the spot first (a body that has
    # just stood up from a chair faces away from it, and its next walk may lead back past it)
    yaw0 = np.arctan2(d0[1], d0[0]) + (rng.uniform(-0.3, 0.3) if rng.random() < 0.6 else rng.uniform(-np.pi, np.pi))
    feet = Feet.standing(start, yaw0, style.stance_width)
    steps, _ = plan_walk(feet, route, style)
    gait = execute_steps(feet, steps, style)
    return ph.walk_targets(gait, style, rng), route, "any"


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
    return ph.cat([t, rest]), np.array([c, c]), "start"


def _seat_spot(obj, rng):
    """Where across the seat to sit (m from its centre): anywhere the body fits."""
    _, _, _, surf = obj.surface_world("seat")
    room = max(0.0, surf.width / 2 - 0.3)
    return rng.uniform(-room, room)


def _start_near(grid, centre, fwd, rng, near=(0.3, 2.5), stand=None):
    """A free start point ``near[0]`` to ``near[1]`` m from ``centre`` (the distance drawn uniformly,
    then as many bearings tried as it takes, the distance shrinking only if none is free), anywhere
    around it; closer than 0.9 m only in front (``fwd``), where the approach zone is. Within 0.3 m of
    ``stand`` (where the body will stand before it sits) counts as free: the body stands there anyway."""
    d = rng.uniform(*near)
    for _ in range(6):
        for _ in range(16):
            a = rng.uniform(-np.pi, np.pi) if d >= 0.9 else np.arctan2(fwd[1], fwd[0]) + rng.uniform(-1.2, 1.2)
            s = centre + d * np.array([np.cos(a), np.sin(a)])
            if grid.is_free(s) or (d < 0.9 and bool(grid.scene.contains_xy(s, 0.3))
                                   and (float(grid.dist[grid.cell(s)]) > 0.2
                                        or (stand is not None and np.linalg.norm(s - stand) < 0.3))):
                return s, d
        d = max(near[0], 0.8 * d)
    return None, None


def _approach(grid, feet_goal: Feet, obj, style, rng, spot=None):
    """Walk from a start 0.3 to 2.5 m away from ``spot`` (where the pelvis ends on the seat or bed;
    default: the final feet) in any direction, facing anywhere, onto the given final feet spots and
    heading, ending in a pivot onto them (``locomotion.turn_steps``). Measured from the seat, a near
    start is the body already standing in front of it, turned any way: it only turns and sits.

    Far starts go by A* to a free point in front of the item, then straight on; near ones (in
    the approach zone in front of it, kept free of other items) go straight."""
    fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
    side = np.array([-fwd[1], fwd[0]])
    c = feet_goal.center() + 0.12 * fwd
    route = None
    centre, stand = (feet_goal.center(), None) if spot is None else (spot, feet_goal.center())
    # a fifth of the approaches to a seat start by it (0.39 m from the seat is on the feet spot)
    near = (0.35, 0.6) if spot is not None and rng.random() < NEAR_START else (0.3, 2.5)
    for _ in range(12):
        s, d = _start_near(grid, centre, fwd, rng, near=near, stand=stand)
        if s is None:
            break
        if d < 0.9:
            route = np.array([s, c])
            break
        u = (s - c) / max(np.linalg.norm(s - c), 1e-9)
        if grid.line_free(s, c + 0.45 * u) and np.dot(u, fwd) > 0.2:
            route = np.array([s, c])             # in sight of the spot, from in front: straight there
            break
        # the last free point before the seat: mostly beside the spot, so that the walk arrives
        # side-on and a quarter turn, not a half turn, faces it away from the seat
        a = c + fwd * rng.uniform(0.1, 0.45) + side * rng.choice([-1, 1]) * rng.uniform(0.35, 0.8)
        if not grid.is_free(a):
            continue
        try:
            route = np.concatenate([grid.astar(s, a), [c]])
            break
        except PathError:
            continue
    if route is None or np.linalg.norm(route[-1] - route[0]) < 1e-3:
        route = np.array([c + fwd * 0.5, c])
    d0 = route[1] - route[0]
    face = np.arctan2(d0[1], d0[0])
    yaw0 = face + rng.normal(0, 0.3) if rng.random() < 0.6 else rng.uniform(-np.pi, np.pi)
    feet = Feet.standing(route[0], yaw0, style.stance_width)
    steps, _ = plan_walk(feet, route, style, final_feet=feet_goal)
    gait = execute_steps(feet, steps, style)
    return ph.walk_targets(gait, style, rng), route


def _lower(walk, seated, rng, overlap: int = 0):
    """Frames from a walk down onto the seat. The lowering starts ``overlap`` frames before the walk
    ends (the pelvis already moves back and down while the last foot lands); the feet follow the
    walk until it ends, then stay planted. Returns the walk's frames before the overlap and the
    lowering, to be concatenated."""
    overlap = int(np.clip(overlap, 0, len(walk.root_pos) - 1))
    k = len(walk.root_pos) - 1 - overlap
    standing = ph.take(walk, [k])
    n = int(rng.integers(16, 25)) + overlap // 2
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
    t.ankles[:overlap] = walk.ankles[k + 1:]
    t.foot_rot[:overlap] = walk.foot_rot[k + 1:]
    return ph.take(walk, slice(0, k + 1)), t


def _final_hold(rng) -> int:
    """Frames an interaction is held at the end of its clip: mostly a few, sometimes up to 0.6 s
    (then the clip starts later in the performance, closer to the seat, often mid-turn).

    No longer: with holds up to 49 frames, a 64-frame sit clip could start with the body already
    lowering onto the seat, where its first frames decide where it ends and the target pose has
    nothing left to say; on such clips the interaction model followed its target much less than on the
    clips that still walk there, and it learned from them that the target matters less; the cap raised its
    follow slope (``docs/results/notes.md``)."""
    return int(rng.integers(1, 7)) if rng.random() < 0.6 else int(rng.integers(7, 19))


def _sit(scene, grid, obj, style, rng):
    seated, _ = ph.seated(scene, obj, _seat_spot(obj, rng), rng)
    walk, route = _approach(grid, ph.feet_of(seated), obj, style, rng, spot=seated.root_pos[0, :2])
    walk, low = _lower(walk, seated, rng, overlap=int(rng.integers(0, 13)))
    return ph.cat([walk, low, ph.hold(seated, _final_hold(rng))]), route, "end"


def _stand_up(scene, grid, obj, style, rng):
    """Rise from a seat and walk off towards a free point 0.5 to 2 m away (any direction)."""
    seated, _ = ph.seated(scene, obj, _seat_spot(obj, rng), rng)
    feet = ph.feet_of(seated)
    fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
    c = feet.center()
    a = c + fwd * rng.uniform(0.5, 0.8)
    route = np.array([c, a])
    s, _ = _start_near(grid, a, fwd, rng, near=(0.3, 1.5))
    if s is not None and grid.is_free(a):
        try:
            route = np.concatenate([[c], grid.astar(a, s)])
        except PathError:
            pass
    steps, _ = plan_walk(feet, route, style)
    gait = execute_steps(feet, steps, style)
    walk = ph.walk_targets(gait, style, rng)
    rise = ph.take(_lower(ph.take(walk, [0]), seated, rng)[1], slice(None, None, -1))
    return ph.cat([ph.hold(seated, int(rng.integers(4, 15))), rise, walk]), route, "start"


def _lie(scene, grid, obj, style, rng):
    """Sit on the edge (a spot of its own), lie back onto a spot drawn independently along the
    mattress, at a drawn depth and turn."""
    _, _, _, surf = obj.surface_world("bed")
    head = surf.head_dir if surf.head_dir else 1
    # pelvis along the bed so that the body (0.75 m towards the head, 1.0 m towards the feet) fits
    lo, hi = -surf.width / 2 + 1.0, surf.width / 2 - 0.75
    if head < 0:
        lo, hi = -hi, -lo
    along = float(rng.uniform(lo, hi)) if lo <= hi else (lo + hi) / 2
    room = max(0.0, surf.depth / 2 - 0.32)                          # the body is about 0.5 m wide
    depth = float(rng.uniform(-room, room))
    turn = float(rng.uniform(-1, 1) * min(0.2, 0.5 * room + 0.05))
    seated, _ = ph.seated(scene, obj, _seat_spot(obj, rng), rng, lean=0.0)
    lying = ph.lying(scene, obj, along, head, rng, depth=depth, turn=turn)
    walk, route = _approach(grid, ph.feet_of(seated), obj, style, rng, spot=seated.root_pos[0, :2])
    walk, low = _lower(walk, seated, rng, overlap=int(rng.integers(0, 13)))
    n = int(rng.integers(24, 32))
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
    return ph.cat([walk, low, lie, ph.hold(lying, _final_hold(rng))]), route, "end"
