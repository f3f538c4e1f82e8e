"""Long-term generation in a scene (Sec. 3.5, the paper's Figure 1).

A list of ``(action, object)`` commands becomes one continuous motion by chaining short clips,
each conditioned on the **last 2 frames** of the motion so far (one latent step, the minimum,
since T / T' = 2):

1. the target pose of the command is sampled by the semantic-target model (``targets.py``);
2. an A* route leads from where the body is towards it; the *locomotion* configuration (path +
   goal XY) walks the route, one clip per stretch of it, until the body is ``approach`` metres
   from the target (for ``walk:OBJECT``: until the free spot in front of the object);
3. the *interaction* configuration (target pose at the last step + action) ends the motion in
   that target pose;
4. to leave a seat the interaction model stands up towards a standing pose of the target model;
   the dataset has no clip that gets up from lying, so getting up is the lie-down clip that would
   have led to the present pose, played backwards.

Every clip is generated in its own canonical frame (its first observed frame at the origin,
facing +x, the room cropped around it as in training), decoded, moved to meet the last observed
frame (``meet``), mapped back to the room and appended without its 2 observed frames. Each clip is
the best of ``LongTermConfig.candidates`` samples by the error it is measured by: mean distance to
its path (locomotion) or final-frame distance to its target pose (interaction). Errors are always
against what the clip was asked for: the path handed to it and the target pose as the target model
sampled it; nothing is moved after sampling.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from data_synth.actions import ACTIONS
from data_synth.checks import check_motion, check_seed
from data_synth.dataset import DatasetConfig, scene_crop
from data_synth.frames import frame_of, motion_to_clip, world_to_clip
from data_synth.furniture import AFFORDANCES, LABELS
from data_synth.locomotion import FPS
from data_synth.navigation import OccupancyGrid, PathError, resample_path
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix, slerp

from . import metrics
from .conditioning import Conditions, target_at_last_step, with_target_codes
from .features import motion_joints
from .sampling import sample
from .targets import sample_targets

COMMAND_ACTIONS = ("sit", "lie", "walk")
WALK_SPEED = 1.1    # m/s along a path given to the locomotion model (the dataset walks at 1-1.6 m/s)
WALK_RAMP = 0.5     # s to reach that speed from a standstill, and to stop at the end of a walk


@dataclass(frozen=True)
class LongTermConfig:
    """Every number of the planner, each with its reason."""

    candidates: int = 4        # samples per clip, the one nearest to its path / target kept (1: no choice at all)
    temperature: float = 1.0   # sampling temperature of both GPTs (1: the trained distribution)
    speed: float = WALK_SPEED  # m/s along the path given to the locomotion model
    ramp: float = WALK_RAMP    # s to reach it from a standstill, and to stop at the end of a walk
    approach: float = 1.0      # m from the target where the interaction clip takes over (its data start 0.3-2.5 m away)
    seam_fade: int = 8         # frames over which the decoder's miss of the last observed frame fades out (``meet``)
    points: int = 8192         # points sampled on the room once; every clip sees a crop of them, as in training
    max_clips: int = 40        # a command list that needs more clips than this is stopped with an error

    def validate(self):
        if not (isinstance(self.candidates, int) and self.candidates >= 1):
            raise ValueError(f"LongTermConfig.candidates must be an integer >= 1, got {self.candidates!r}")
        if not (isinstance(self.seam_fade, int) and self.seam_fade >= 0):
            raise ValueError(f"LongTermConfig.seam_fade must be an integer >= 0, got {self.seam_fade!r}")
        for k in ("temperature", "speed", "ramp", "approach"):
            if not (np.isfinite(getattr(self, k)) and getattr(self, k) > 0):
                raise ValueError(f"LongTermConfig.{k} must be a positive number, got {getattr(self, k)!r}")


class CommandError(ValueError):
    """A command that cannot be carried out in this room (with the list of what exists)."""


@dataclass
class Segment:
    command: str
    kind: str                 # "locomotion" or "interaction"
    action: str
    start: int                # first frame in the full motion
    end: int                  # one past the last frame
    object_id: int = -1
    path: np.ndarray | None = None          # (T', 2) room coordinates: the path the clip was given
    target: tuple | None = None             # (root (3,), rot6d (J, 6)) room coordinates: the target it was given
    path_err_cm: float | None = None
    target_err_cm: float | None = None
    samples: int = 0                        # samples decoded to choose this clip


@dataclass
class LongMotion:
    root: torch.Tensor        # (T, 3) room coordinates
    rot6d: torch.Tensor       # (T, J, 6), joint 0 in room coordinates
    segments: list = field(default_factory=list)
    seams: list = field(default_factory=list)   # frame indices where a new clip starts


# --- commands -----------------------------------------------------------------------------------


MAX_COMMANDS = 20          # a long motion of ~2 minutes; more is a typo or a script gone wrong


def parse_commands(text: str) -> list:
    """``"sit:chair,lie:bed"`` -> ``[("sit", "chair"), ("lie", "bed")]`` (``walk:table`` walks up to it)."""
    if not isinstance(text, str):
        raise CommandError(f"commands must be a string like \"sit:chair,lie:bed\", got {type(text).__name__}")
    out = []
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        if ":" not in part:
            raise CommandError(f"command {part!r} is not ACTION:OBJECT (e.g. sit:chair)")
        a, o = (s.strip().lower() for s in part.split(":", 1))
        out.append((a, o))
    if not out:
        raise CommandError("no commands given (e.g. --commands \"sit:chair,lie:bed\")")
    if len(out) > MAX_COMMANDS:
        raise CommandError(f"{len(out)} commands given, at most {MAX_COMMANDS} per motion (each takes seconds to "
                           f"generate); split the list")
    return out


def check_names(commands):
    """Check actions and object labels before anything is loaded."""
    for a, o in commands:
        if a not in COMMAND_ACTIONS:
            raise CommandError(f"unknown action {a!r}; actions are {', '.join(COMMAND_ACTIONS)}")
        label = o.split("#")[0]
        if label not in LABELS:
            raise CommandError(f"unknown object {o!r}; objects are {', '.join(LABELS)}")
        if a != "walk" and a not in AFFORDANCES[label]:
            ok = [l for l, acts in AFFORDANCES.items() if a in acts]
            raise CommandError(f"cannot {a} on a {label}; {a} works on {', '.join(ok)}")
    return commands


def resolve(scene, commands):
    """Check commands against the room: every object must be there."""
    check_names(commands)
    for a, o in commands:
        objs = scene.objects_with(o.split("#")[0])
        if "#" in o:
            objs = [x for x in objs if str(x.id) == o.split("#")[1]]
        if not objs:
            raise CommandError(f"this room (scene {scene.id}) has no {o}; it has {scene.describe_objects()}")
    return commands


# --- the planner ------------------------------------------------------------------------------------


class Planner:
    """Sec. 3.5 in a room: ``walk_to`` (locomotion clips along A*), ``interact`` (one interaction clip to a
    target pose), ``stand_up``; every clip through ``clip``."""

    def __init__(self, scene, vq, loco, inter, targets, config: LongTermConfig = LongTermConfig(), seed: int = 0):
        config.validate()
        self.scene, self.vq, self.loco, self.inter, self.targets, self.cfg = scene, vq, loco, inter, targets, config
        self.grid = OccupancyGrid(scene)
        self.f, self.steps = vq.cfg.downsample, loco.cfg.steps
        pts, labs = scene.point_cloud(config.points, seed=seed)
        self.pts, self.labs = pts.numpy().astype(np.float64), labs.numpy()
        self.rng = np.random.default_rng(seed)
        self.on = None                                    # (object, action) the body is sitting / lying on

    def clip(self, motion: LongMotion, model, action: str, path=None, target=None):
        """The best of ``candidates`` clips after ``motion``: ``(root (n, 3), rot6d (n, J, 6))`` of its new
        frames in the room, and its error (m) against the ``path (T', 2)`` or ``target (root, rot6d)`` (room)."""
        dev = next(model.parameters()).device
        frame = frame_of(motion.root[-self.f:], motion.rot6d[-self.f:])
        obs_r, obs_q = motion_to_clip(motion.root[-self.f:], motion.rot6d[-self.f:], frame)
        observed = self.vq.encode(obs_r[None].to(dev), obs_q[None].to(dev))                # (1, 1, G)
        p, labs = scene_crop(self.pts, self.labs, frame, DatasetConfig.points_per_clip, DatasetConfig.crop_radius, self.rng)
        cond = Conditions(points=torch.tensor(p, dtype=torch.float32)[None], point_labels=torch.as_tensor(labs)[None].long(),
                          action=torch.tensor([ACTIONS.index(action)]))
        if path is not None:
            cond.path = torch.tensor(world_to_clip(path, frame), dtype=torch.float32)[None]   # (1, T', 2)
            cond.goal = cond.path[:, -1]
        if target is not None:
            tr, tq = motion_to_clip(target[0][None], target[1][None], frame)
            goal = motion_joints(tr[None], tq[None])[0, 0]                                    # (J, 3)
            cond.target, cond.target_mask = target_at_last_step(goal[None], self.steps)
            cond = with_target_codes(cond, self.vq, tr, tq)
        k = self.cfg.candidates
        idx = sample(model, cond, k=k, observed=observed, seed=int(self.rng.integers(2**31)),
                     temperature=self.cfg.temperature, vq=self.vq)
        r, q = (x.cpu() for x in self.vq.decode(idx))
        r = meet(r, obs_r[-1], self.f - 1, self.cfg.seam_fade)
        if target is not None:
            err = metrics.target_error(motion_joints(r[:, -1:], q[:, -1:]), goal.expand(k, -1, -1))
        else:
            err = metrics.path_error(r, cond.path.expand(k, -1, -1), self.f)
        best = int(err.argmin())
        r, q = motion_to_clip(r[best], q[best], frame, inverse=True)
        r = r + (motion.root[-1] - r[self.f - 1])                   # (float round-off)
        return r[self.f:], q[self.f:], float(err[best])

    def walk_to(self, motion: LongMotion, goal_xy, command: str, stop: float = 0.0):
        """Locomotion clips along an A* route to ``goal_xy`` until the body is ``stop`` m from it."""
        here = motion.root[-1, :2].numpy().astype(float)
        route = self.route(here, np.asarray(goal_xy, float))
        dense = resample_path(route, 400)
        arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
        goal_xy = np.asarray(goal_xy, float)
        remaining = lambda s: float(np.hypot(*(_at(dense, arc, s) - goal_xy)))            # straight-line, m
        s0 = 0.0
        v0 = float((motion.root[-1, :2] - motion.root[-2, :2]).norm()) * FPS if len(motion.root) > 1 else 0.0
        for _ in range(self.cfg.max_clips):
            if remaining(s0) <= stop + 0.05 or s0 >= arc[-1] - 0.02:
                return
            # where the path is at the end of each step: accelerate from v0 to the pace; a leg that would
            # pass the end of the walk slows down to it instead
            t = np.arange(1, self.steps) * self.f / FPS
            v = np.minimum(v0 + (self.cfg.speed - v0) * np.clip(t / self.cfg.ramp, 0, 1), self.cfg.speed)
            s = s0 + np.cumsum(np.r_[v[0], (v[1:] + v[:-1]) / 2] * self.f / FPS)
            end = arc[-1] if stop == 0 else _arc_within(dense, arc, goal_xy, stop)
            if s[-1] >= end:
                s = s0 + (end - s0) * _ease(t / t[-1])
            pts = np.stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])], -1)
            path = np.concatenate([motion.root[-1:, :2].numpy(), pts])                     # (T', 2)
            r, q, err = self.clip(motion, self.loco, "walk", path=path)
            self.append(motion, r, q, Segment(command, "locomotion", "walk", 0, 0, path=path, path_err_cm=100 * err,
                                              samples=self.cfg.candidates))
            s0, v0 = float(s[-1]), float(v[-1]) if s[-1] < end else 0.0
        raise CommandError(f"{command}: still {remaining(s0):.2f} m from the goal after {self.cfg.max_clips} clips")

    def interact(self, motion: LongMotion, action: str, obj, target, command: str):
        """One interaction clip that ends in ``target`` (room frame), measured against it."""
        r, q, err = self.clip(motion, self.inter, action, target=target)
        self.append(motion, r, q, Segment(command, "interaction", action, 0, 0, object_id=obj.id, target=target,
                                          target_err_cm=100 * err, samples=self.cfg.candidates))

    def stand_up(self, motion: LongMotion):
        """Leave the seat or bed the body is on."""
        obj, state = self.on
        self.on = None
        cmd = f"stand_up:{obj.label}"
        if state == "sit":
            self.interact(motion, "stand_up", obj, self.sample_target("stand_up", obj), cmd)
            return
        # from lying: the lie-down clip from where the last one started, towards the present pose, backwards
        lie = next(s for s in reversed(motion.segments) if s.action == "lie")
        before = LongMotion(motion.root[:lie.start], motion.rot6d[:lie.start])
        stand = (before.root[-1].clone(), before.rot6d[-1].clone())
        r, q, _ = self.clip(before, self.inter, "lie", target=(motion.root[-1].clone(), motion.rot6d[-1].clone()))
        r, q = torch.flip(r, [0]), torch.flip(q, [0])
        shift = motion.root[-1] - r[0]
        r, stand = r + shift, (stand[0] + shift, stand[1])
        tj = motion_joints(stand[0][None, None], stand[1][None, None])[0]
        err = float(metrics.target_error(motion_joints(r[None, -1:], q[None, -1:]), tj)[0])
        self.append(motion, r[1:], q[1:], Segment(cmd, "interaction", "stand_up", 0, 0, object_id=obj.id, target=stand,
                                                  target_err_cm=100 * err, samples=self.cfg.candidates))

    # --- pieces ---------------------------------------------------------------------------------------
    def sample_target(self, action, obj):
        r, q = sample_targets(self.targets, self.scene, action, obj.id, seed=int(self.rng.integers(2**31)))
        return r[0], q[0]

    def route(self, start, goal_xy):
        """A* from ``start`` towards ``goal_xy``; a goal on furniture (a seat) or in a clearance zone is
        reached by a last straight stretch from the free point nearest to it."""
        via = goal_xy if self.grid.is_free(goal_xy) else self.nearest_free(goal_xy, start)
        try:
            route = self.grid.astar(start, via) if self.grid.is_free(start) else np.array([start, via])
        except PathError:
            route = np.array([start, via])
        return route if via is goal_xy else np.vstack([route, goal_xy])

    def nearest_free(self, xy, towards):
        free = np.argwhere(~self.grid.blocked)
        if len(free) == 0:
            raise CommandError(f"scene {self.scene.id} has no free floor to walk on")
        c = self.grid.center(free.T).T                                       # (n, 2)
        d = np.linalg.norm(c - xy, axis=1) + 0.2 * np.linalg.norm(c - towards, axis=1) / (1 + np.linalg.norm(xy - towards))
        return c[int(d.argmin())]

    def approach_spot(self, obj):
        """The free point in front of an object nearest to its front (where ``walk:OBJECT`` ends)."""
        fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
        front = np.array([obj.x, obj.y]) + fwd * obj.item.footprint[0]
        return self.nearest_free(front + 0.3 * fwd, front + 2 * fwd)

    @staticmethod
    def append(motion, r, q, seg: Segment, blend: int = 4):
        """Append a clip's new frames; the first ``blend`` rotations cross-fade from the last pose so far
        (the decoder reproduces the observed frames only approximately) along the shortest arc between the
        two (``slerp``: an average of 6D vectors half a turn apart would be no rotation at all)."""
        w = torch.arange(1, blend + 1, dtype=torch.float32) / (blend + 1)
        n = min(blend, len(r))
        q = q.clone()
        last = rot6d_to_matrix(motion.rot6d[-1]).expand(n, -1, -1, -1)
        q[:n] = matrix_to_rot6d(slerp(last, rot6d_to_matrix(q[:n]), w[:n, None]))
        seg.start = len(motion.root)
        motion.seams.append(seg.start)
        motion.root, motion.rot6d = torch.cat([motion.root, r]), torch.cat([motion.rot6d, q])
        seg.end = len(motion.root)
        motion.segments.append(seg)


def meet(root, last, at: int, fade: int):
    """Decoded roots ``(k, T, 3)`` moved so that frame ``at`` is ``last`` (the last observed frame), the move
    fading out linearly over the ``fade`` frames after it. The decoder reproduces the observed frames only
    roughly (centimetres, more in height), and the root's height is absolute: shifting the whole clip by
    that miss would carry it to the seat at the end."""
    w = torch.clamp(1 - (torch.arange(root.shape[1]) - at) / (fade + 1), 0, 1)
    return root + (last - root[:, at])[:, None] * w[None, :, None]


def _at(dense, arc, s):
    return np.array([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])])


def _arc_within(dense, arc, goal_xy, stop):
    """The first arc length of the route at which it is within ``stop`` m of ``goal_xy`` (else its end)."""
    near = np.flatnonzero(np.linalg.norm(dense - goal_xy, axis=1) <= stop)
    return float(arc[near[0]]) if len(near) else float(arc[-1])


def _ease(u):
    u = np.clip(u, 0, 1)
    return u * u * (3 - 2 * u) * 0.5 + u * 0.5        # half linear, half smoothstep: arrives slowing down


START_DEPTH_M = 0.05     # a start body reaching this deep into furniture is a start inside it


def _check_start_clear(scene, root, rot6d):
    """Refuse a start motion whose last frame stands inside furniture: every later segment would begin there."""
    from data_synth.stats import body_surface_from_motion

    if not scene.objects:
        return
    pts = body_surface_from_motion(root[-1:], rot6d[-1:])[0]
    d = scene.sdf(pts)
    if float(d.min()) < -START_DEPTH_M:
        obj = min(scene.objects, key=lambda o: float(scene.sdf(pts, [o.id]).min()))
        raise ValueError(f"the start motion ends inside {obj.label} #{obj.id} of room {scene.id} (a body point "
                         f"{-float(d.min()) * 100:.0f} cm deep): start at a free spot (e.g. demo.start_motion(scene, seed))")


def generate_long_term(scene, commands, vq, loco, inter, targets, start, config: LongTermConfig = LongTermConfig(),
                       seed: int = 0) -> LongMotion:
    """Carry out ``commands`` (``[(action, label)]``) in ``scene`` from ``start``, an initial motion
    ``(root (T0, 3), rot6d (T0, J, 6))`` of at least 2 frames in room coordinates."""
    if len(commands) == 0:
        raise CommandError("commands is empty: give at least one (action, label), e.g. [('sit', 'chair')]")
    resolve(scene, commands)
    seed = check_seed(seed)
    if start is None or not isinstance(start, (tuple, list)) or len(start) != 2 or len(start[0]) < 2:
        raise ValueError("start must be a motion (root, rot6d) of at least 2 frames (e.g. demo.start_motion(scene, seed))")
    root, rot6d = check_motion(torch.as_tensor(start[0], dtype=torch.float32),
                               torch.as_tensor(start[1], dtype=torch.float32), "the start motion")
    if not bool(scene.contains_xy(root[-1, :2].numpy())):
        raise ValueError(f"the start motion ends at ({float(root[-1, 0]):.2f}, {float(root[-1, 1]):.2f}), outside room "
                         f"{scene.id} [0, {scene.size[0]:.2f}] x [0, {scene.size[1]:.2f}]")
    _check_start_clear(scene, root, rot6d)
    plan = Planner(scene, vq, loco, inter, targets, config, seed)
    motion = LongMotion(root, rot6d)
    for action, label in commands:
        cmd = f"{action}:{label}"
        here = motion.root[-1, :2].numpy()
        objs = scene.objects_with(label.split("#")[0])
        if "#" in label:
            objs = [o for o in objs if str(o.id) == label.split("#")[1]]
        obj = min(objs, key=lambda o: np.hypot(o.x - here[0], o.y - here[1]))
        if plan.on is not None and plan.on[0].id == obj.id and plan.on[1] == action:
            continue                                       # already doing it
        if plan.on is not None:
            plan.stand_up(motion)
        if action == "walk":
            plan.walk_to(motion, plan.approach_spot(obj), cmd)
            continue
        target = plan.sample_target(action, obj)
        plan.walk_to(motion, target[0][:2].numpy().astype(float), cmd, stop=config.approach)
        plan.interact(motion, action, obj, target, cmd)
        plan.on = (obj, action)
    return motion
