"""Long-term generation in a scene (Sec. 3.5, the paper's Figure 1).

A list of ``(action, object)`` commands becomes one continuous motion by chaining short
clips, each conditioned on the **last 2 frames** of the one before (one latent step, the
minimum, since T / T' = 2):

- to reach an object that is not within reach, an A* path from the current position to
  a spot in front of it, walked by the *locomotion* configuration (path + target XY),
  cut into clip-length pieces;
- at the object, the *interaction* configuration (target pose + action) drives the body
  to a target pose sampled by the semantic-target model (``targets.py``);
- leaving a seat or bed for another object first stands up (an interaction towards a
  standing target pose in front of it).

Each clip is generated in its own canonical frame (the first observed frame at the
origin, facing +x), decoded, mapped back to the room, and appended without its 2 observed
frames; the decoded clip is translated so its last observed frame meets the motion so far
(the decoder reproduces the observed frames only up to its reconstruction error).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from data_synth.actions import ACTIONS
from data_synth.dataset import clip_to_world, world_to_clip
from data_synth.furniture import AFFORDANCES, LABELS
from data_synth.navigation import OccupancyGrid, PathError, resample_path
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix, rot_z

from . import metrics
from .conditioning import TARGET_DIM, Conditions
from .features import motion_joints
from .sampling import sample
from .targets import sample_targets

COMMAND_ACTIONS = ("sit", "lie", "walk")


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
    path: np.ndarray | None = None          # (T', 2) room coordinates (locomotion)
    target: tuple | None = None             # (root (3,), rot6d (J, 6)) room coordinates (interaction)
    path_err_cm: float | None = None
    target_err_cm: float | None = None


@dataclass
class LongMotion:
    root: torch.Tensor        # (T, 3) room coordinates
    rot6d: torch.Tensor       # (T, J, 6), joint 0 in room coordinates
    segments: list = field(default_factory=list)
    seams: list = field(default_factory=list)   # frame indices where a new clip starts


def parse_commands(text: str) -> list:
    """``"sit:chair,lie:bed"`` -> ``[("sit", "chair"), ("lie", "bed")]`` (``walk:table`` walks up to it)."""
    out = []
    for part in [p.strip() for p in text.split(",") if p.strip()]:
        if ":" not in part:
            raise CommandError(f"command {part!r} is not ACTION:OBJECT (e.g. sit:chair)")
        a, o = (s.strip().lower() for s in part.split(":", 1))
        out.append((a, o))
    if not out:
        raise CommandError("no commands given (e.g. --commands \"sit:chair,lie:bed\")")
    return out


def check_names(commands):
    """Check actions and object labels before anything is loaded."""
    for a, o in commands:
        if a not in COMMAND_ACTIONS:
            raise CommandError(f"unknown action {a!r}; actions are {', '.join(COMMAND_ACTIONS)}")
        if o.split("#")[0] not in LABELS:
            raise CommandError(f"unknown object {o!r}; objects are {', '.join(LABELS)}")
        if a != "walk" and a not in AFFORDANCES[o.split("#")[0]]:
            ok = [l for l, acts in AFFORDANCES.items() if a in acts]
            raise CommandError(f"cannot {a} on a {o.split('#')[0]}; {a} works on {', '.join(ok)}")
    return commands


def resolve(scene, commands):
    """Check commands against the room: every object must be there."""
    for a, o in commands:
        if a not in COMMAND_ACTIONS:
            raise CommandError(f"unknown action {a!r}; actions are {', '.join(COMMAND_ACTIONS)}")
        label = o.split("#")[0]
        if label not in LABELS:
            raise CommandError(f"unknown object {o!r}; objects are {', '.join(LABELS)}")
        objs = scene.objects_with(label)
        if "#" in o:
            objs = [x for x in objs if str(x.id) == o.split("#")[1]]
        if not objs:
            raise CommandError(f"this room (scene {scene.id}) has no {o}; it has {scene.describe_objects()}")
        if a != "walk" and a not in AFFORDANCES[label]:
            ok = [l for l, acts in AFFORDANCES.items() if a in acts]
            raise CommandError(f"cannot {a} on a {label}; {a} works on {', '.join(ok)}")
    return commands


class Chainer:
    """Generates clip after clip from the motion so far."""

    def __init__(self, scene, vq, loco, inter, targets, seed=0, points=8192, temperature=1.0, candidates=8):
        self.scene, self.vq, self.loco, self.inter, self.targets = scene, vq, loco, inter, targets
        self.grid = OccupancyGrid(scene)
        self.steps, self.f = loco.cfg.steps, vq.cfg.downsample
        self.frames = self.steps * self.f
        pts, labs = scene.point_cloud(points, seed=seed)
        self.pts, self.labs = pts.numpy().astype(np.float64), labs
        self.rng = np.random.default_rng(seed)
        self.seed, self.temperature, self.candidates = seed, temperature, candidates

    # --- frames ---------------------------------------------------------------------------------
    @staticmethod
    def frame_of(root, rot6d):
        fwd = rot6d_to_matrix(rot6d[0, 0])[:, 0]          # where the body faces at the first frame
        return (float(root[0, 0]), float(root[0, 1]), float(torch.atan2(fwd[1], fwd[0])))

    @staticmethod
    def to_clip(root, rot6d, frame):
        r = torch.tensor(world_to_clip(root.numpy(), frame), dtype=torch.float32)
        q = rot6d.clone()
        q[:, 0] = matrix_to_rot6d(rot_z(torch.tensor(-frame[2], dtype=torch.float32)) @ rot6d_to_matrix(q[:, 0]))
        return r, q

    @staticmethod
    def to_world(root, rot6d, frame):
        r = torch.tensor(clip_to_world(root.numpy(), frame), dtype=torch.float32)
        q = rot6d.clone()
        q[:, 0] = matrix_to_rot6d(rot_z(torch.tensor(frame[2], dtype=torch.float32)) @ rot6d_to_matrix(q[:, 0]))
        return r, q

    def points_near(self, centre_xy, frame, n=512):
        near = np.flatnonzero(np.linalg.norm(self.pts[:, :2] - np.asarray(centre_xy), axis=1) < 3.0)
        near = near if len(near) else np.arange(len(self.pts))
        pick = self.rng.choice(near, n, replace=len(near) < n)
        p = torch.tensor(world_to_clip(self.pts[pick], frame), dtype=torch.float32)
        return p[None], self.labs[pick][None].long()

    # --- one clip -------------------------------------------------------------------------------
    def clip(self, motion: LongMotion, model, action: str, centre_xy, path_w=None, target_w=None):
        """Generate one clip after ``motion``; returns its new frames in room coordinates."""
        last_r, last_q = motion.root[-self.f:], motion.rot6d[-self.f:]
        frame = self.frame_of(last_r, last_q)
        obs_r, obs_q = self.to_clip(last_r, last_q, frame)
        observed = self.vq.encode(obs_r[None], obs_q[None])                       # (1, 1, G)
        points, labels = self.points_near(centre_xy, frame)
        cond = Conditions(points=points, point_labels=labels, action=torch.tensor([ACTIONS.index(action)]))
        if path_w is not None:
            cond.path = torch.tensor(world_to_clip(path_w, frame), dtype=torch.float32)[None]
            cond.goal = cond.path[:, -1]
        if target_w is not None:
            tr, tq = self.to_clip(target_w[0][None], target_w[1][None], frame)
            mask = torch.zeros(1, self.steps, dtype=torch.bool)
            mask[:, -1] = True
            cond.target = torch.zeros(1, self.steps, TARGET_DIM)
            cond.target[:, -1] = motion_joints(tr[None], tq[None])[0, 0].flatten()
            cond.target_mask = mask
        # best of `candidates` samples: the one that ends closest to its target / follows its path best
        idx = sample(model, cond, k=self.candidates, observed=observed, seed=int(self.rng.integers(2**31)),
                     temperature=self.temperature)
        r, q = self.vq.decode(idx)
        if cond.target is not None:
            goal = cond.target[0, -1].view(-1, 3)
            score = metrics.target_error(motion_joints(r[:, -1:], q[:, -1:]), goal.expand(len(r), -1, -1))
        else:
            score = metrics.path_error(r, cond.path.expand(len(r), -1, -1), self.f)
        best = int(score.argmin())
        r, q = self.to_world(r[best], q[best], frame)
        r = r + (motion.root[-1] - r[self.f - 1])          # meet the motion so far at the last observed frame
        return r[self.f:], q[self.f:]

    def append(self, motion, r, q, seg: Segment, blend: int = 4):
        # cross-fade the first frames from the last pose so far: the decoder reproduces the observed
        # frames only approximately, and a seam should not jump (6D averages stay valid rotations)
        w = torch.arange(1, blend + 1, dtype=torch.float32) / (blend + 1)
        n = min(blend, len(r))
        q = q.clone()
        r = r.clone()
        last_q = matrix_to_rot6d(rot6d_to_matrix(motion.rot6d[-1]))
        q[:n] = (1 - w[:n, None, None]) * last_q + w[:n, None, None] * q[:n]
        q[:n] = matrix_to_rot6d(rot6d_to_matrix(q[:n]))
        seg.start = len(motion.root)
        motion.seams.append(seg.start)
        motion.root = torch.cat([motion.root, r])
        motion.rot6d = torch.cat([motion.rot6d, q])
        seg.end = len(motion.root)
        motion.segments.append(seg)

    # --- commands -------------------------------------------------------------------------------
    def walk_to(self, motion, goal_xy, command, speed=1.1):
        start = motion.root[-1, :2].numpy().astype(float)
        try:
            route = self.grid.astar(start, goal_xy) if self.grid.is_free(start) else np.array([start, goal_xy])
        except PathError:
            route = np.array([start, goal_xy])          # start inside a clearance zone: walk straight out
        dense = resample_path(route, 400)
        arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
        if arc[-1] > 0.25:                                 # face the way first (walk clips start facing it)
            ahead = dense[min(len(dense) - 1, int(np.searchsorted(arc, 0.5)))] - dense[0]
            self.turn_to(motion, float(np.arctan2(ahead[1], ahead[0])), f"turn ({command})")
        done, pieces = 0.0, 0
        t = (np.arange(1, self.steps) * self.f) / 30.0                          # steps after the observed one
        while arc[-1] - done > 0.25 and pieces < 12:
            s = np.minimum(done + speed * t, arc[-1])
            pts = np.stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])], -1)
            path = np.concatenate([motion.root[-1:, :2].numpy(), pts])            # (T', 2)
            r, q = self.clip(motion, self.loco, "walk", pts.mean(0), path_w=path)
            seg = Segment(command, "locomotion", "walk", 0, 0, path=path)
            full_r = torch.cat([motion.root[-self.f:], r])
            seg.path_err_cm = 100 * float(metrics.path_error(full_r[None], torch.tensor(path, dtype=torch.float32)[None], self.f)[0])
            self.append(motion, r, q, seg)
            done = float(s[-1])
            pieces += 1

    def turn_to(self, motion, yaw, command):
        """Turn on the spot (an idle clip of the interaction model towards the current pose, turned)."""
        r0, q0 = motion.root[-1], motion.rot6d[-1]
        fwd = rot6d_to_matrix(q0[0])[:, 0]
        delta = float(yaw - torch.atan2(fwd[1], fwd[0]))
        delta = (delta + np.pi) % (2 * np.pi) - np.pi
        if abs(delta) < np.deg2rad(30):
            return
        q = q0.clone()
        q[0] = matrix_to_rot6d(rot_z(torch.tensor(delta, dtype=torch.float32)) @ rot6d_to_matrix(q0[0]))
        self.interact(motion, "idle", None, command, target=(r0.clone(), q))

    def interact(self, motion, action, obj, command, target=None):
        if target is None:
            target = sample_targets(self.targets, self.scene, action, obj.id, seed=int(self.rng.integers(2**31)))
            target = (target[0][0], target[1][0])
        r, q = self.clip(motion, self.inter, action, target[0][:2].numpy(), target_w=target)
        seg = Segment(command, "interaction", action, 0, 0, object_id=obj.id if obj is not None else -1, target=target)
        tj = motion_joints(target[0][None, None], target[1][None, None])[0, 0]
        seg.target_err_cm = 100 * float(metrics.target_error(motion_joints(r[None, -1:], q[None, -1:]), tj[None])[0])
        self.append(motion, r, q, seg)

    def approach_spot(self, obj):
        """A free point in front of an object, where an interaction clip can start."""
        fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
        side = np.array([-fwd[1], fwd[0]])
        c, _, _, _ = obj.surface_world("seat")
        for d in (0.45, 0.6, 0.8, 1.0, 1.3):
            for lat in (0.0, 0.3, -0.3, 0.6, -0.6):
                p = c[:2] + fwd * (obj.item.footprint[0] + d) + side * lat
                if self.grid.is_free(p):
                    return p
        raise CommandError(f"no free spot in front of {obj.label} #{obj.id} to approach it from")


def generate_long_term(scene, commands, vq, loco, inter, targets, start=None, seed: int = 0,
                       temperature: float = 1.0, candidates: int = 8) -> LongMotion:
    """Carry out ``commands`` (``[(action, label)]``) in ``scene``; ``start`` is an initial
    motion ``(root (T0, 3), rot6d (T0, J, 6))`` of at least 2 frames in room coordinates."""
    resolve(scene, commands)
    ch = Chainer(scene, vq, loco, inter, targets, seed=seed, temperature=temperature, candidates=candidates)
    if start is None:
        raise ValueError("a start motion of at least 2 frames is needed (e.g. from data_synth.generate_clip)")
    motion = LongMotion(root=torch.as_tensor(start[0], dtype=torch.float32), rot6d=torch.as_tensor(start[1], dtype=torch.float32))
    if len(motion.root) < 2:
        raise ValueError("the start motion needs at least 2 frames")
    on = None                                            # the object we sit / lie on, if any
    for action, label in commands:
        cmd = f"{action}:{label}"
        here = motion.root[-1, :2].numpy()
        objs = scene.objects_with(label.split("#")[0])
        if "#" in label:
            objs = [o for o in objs if str(o.id) == label.split("#")[1]]
        obj = min(objs, key=lambda o: np.hypot(o.x - here[0], o.y - here[1]))
        if on is not None and (on.id != obj.id or action == "walk"):
            ch.interact(motion, "stand_up", on, f"stand_up:{on.label}")
            on = None
        if on is None:
            spot = ch.approach_spot(obj)
            if np.linalg.norm(spot - motion.root[-1, :2].numpy()) > 0.4:
                ch.walk_to(motion, spot, cmd)
        if action != "walk":
            if on is None:
                ch.turn_to(motion, obj.yaw, f"turn ({cmd})")      # back to the seat, as sit and lie clips start
            ch.interact(motion, action, obj, cmd)
            on = obj
    return motion
