"""Long-term generation in a scene (Sec. 3.5, the paper's Figure 1).

A list of ``(action, object)`` commands becomes one continuous motion by chaining short
clips, each conditioned on the **last 2 frames** of the one before (one latent step, the
minimum, since T / T' = 2):

- the interaction configuration (target pose + action) drives the body to a target pose
  sampled by the semantic-target model (``targets.py``);
- each interaction clip starts where the dataset's clips of that action start, seen from
  their final pose (``handover_offsets``): a sit clip starts standing 0.58 m in front of
  the seated pose, back to the seat; a lie clip starts *seated* on the edge, turned 90
  degrees; a stand-up clip ends 0.94 m in front of the seat. The planner therefore first
  samples the target, then derives the start from it: a body chained into a clip from a
  state the clips never start from lands far from its target;
- to reach that start, an A* path from the current position, walked by the *locomotion*
  configuration (path + target XY), cut into clip-length pieces, then a turn on the spot
  (an idle clip of the interaction configuration towards the current pose, turned);
- lying down on an object one is not seated on first sits down where that lie starts;
  leaving a seat or bed for another object first stands up.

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
from data_synth.dataset import clip_to_world, rotate_xy, world_to_clip
from data_synth.furniture import AFFORDANCES, LABELS
from data_synth.navigation import OccupancyGrid, PathError, resample_path
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix, rot_z
from data_synth.stats import body_surface_from_motion

from . import metrics
from .conditioning import TARGET_DIM, Conditions, with_target_codes
from .features import motion_joints
from .sampling import sample
from .targets import place_on, sample_targets

COMMAND_ACTIONS = ("sit", "lie", "walk")
HANDOVER_ACTIONS = ("sit", "lie", "stand_up")

# Measured on the tiny preset's training clips (``handover_offsets(ds)``), used when no
# dataset is at hand: where a clip starts in the frame of its final pose, (dx, dy, dyaw) per mode.
DEFAULT_HANDOVER = {
    ("sit", "chair"): [(0.58, 0.0, 0.0)], ("sit", "couch"): [(0.58, 0.0, 0.0)], ("sit", "bed"): [(0.58, 0.0, 0.0)],
    ("lie", "couch"): [(0.0, -0.45, -np.pi / 2), (0.0, 0.45, np.pi / 2)],
    ("lie", "bed"): [(0.0, -0.86, -np.pi / 2), (0.0, 0.86, np.pi / 2)],
    ("stand_up", "chair"): [(-0.94, 0.0, 0.0)], ("stand_up", "couch"): [(-0.94, 0.0, 0.0)],
    ("stand_up", "bed"): [(-0.93, 0.0, 0.0)],
}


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


def heading(rot6d_root: torch.Tensor) -> torch.Tensor:
    """Yaw of a body from its pelvis' left axis, ``(..., 6) -> (...)``: well defined standing,
    seated and lying on the back alike (the forward axis points up when lying)."""
    left = rot6d_to_matrix(rot6d_root)[..., :, 1]
    return torch.atan2(-left[..., 0], left[..., 1])


def repose(root: torch.Tensor, rot6d: torch.Tensor, xy, yaw: float):
    """A pose ``root (3,)``, ``rot6d (J, 6)`` turned about the vertical to face ``yaw`` and moved to ``xy``."""
    d = float(yaw - heading(rot6d[0]))
    q = rot6d.clone()
    q[0] = matrix_to_rot6d(rot_z(torch.tensor(d, dtype=torch.float32)) @ rot6d_to_matrix(rot6d[0]))
    r = root.clone()
    r[:2] = torch.as_tensor(np.asarray(xy, float), dtype=torch.float32)
    return r, q


def handover_offsets(ds, split: str = "train") -> dict:
    """Where the dataset's sit / lie / stand_up clips start, seen from their final pose:
    ``{(action, label): [(dx, dy, dyaw), ...]}``, the median of each mode (a mode per sign of
    the turn when clips turn by more than 45 degrees, e.g. lying down to the left or right)."""
    labels, split = ds.manifest["object_labels"], ds.splits[split]
    out = {}
    for a in HANDOVER_ACTIONS:
        for li, label in enumerate(labels):
            m = (split["action"] == ACTIONS.index(a)) & (split["object_label"] == li)
            if int(m.sum()) < 3:
                continue
            r, q = split["root"][m], split["rot6d"][m]
            y0, y1 = heading(q[:, 0, 0]), heading(q[:, -1, 0])
            rel = (r[:, 0, :2] - r[:, -1, :2]).numpy()
            off = rotate_xy(rel, -y1.numpy())                                   # (n, 2) in the final pose's frame
            dyaw = torch.atan2(torch.sin(y0 - y1), torch.cos(y0 - y1)).numpy()
            groups = [dyaw < 0, dyaw >= 0] if np.median(np.abs(dyaw)) > np.pi / 4 else [np.ones(len(dyaw), bool)]
            out[(a, label)] = [(float(np.median(off[g, 0])), float(np.median(off[g, 1])), float(np.median(dyaw[g])))
                               for g in groups if g.sum()]
    return out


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

    def __init__(self, scene, vq, loco, inter, targets, seed=0, points=8192, temperature=1.0, candidates=8,
                 handover=None):
        self.scene, self.vq, self.loco, self.inter, self.targets = scene, vq, loco, inter, targets
        self.handover = {**DEFAULT_HANDOVER, **(handover or {})}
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
    def clip(self, motion: LongMotion, model, action: str, centre_xy, path_w=None, target_w=None, candidates=None):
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
            cond = with_target_codes(cond, self.vq, tr, tq)
        # best of `candidates` samples: the one that ends closest to its target / follows its path best
        idx = sample(model, cond, k=candidates or self.candidates, observed=observed, seed=int(self.rng.integers(2**31)),
                     temperature=self.temperature)
        r, q = self.vq.decode(idx)
        if cond.target is not None:
            goal = cond.target[0, -1].view(-1, 3)
            score = metrics.target_error(motion_joints(r[:, -1:], q[:, -1:]), goal.expand(len(r), -1, -1))
        else:                  # follow the path, and above all end where it ends (the next clip starts there)
            score = metrics.path_error(r, cond.path.expand(len(r), -1, -1), self.f) + \
                (r[:, -1, :2] - cond.path[:, -1]).norm(dim=-1)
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
    def route(self, start, goal_xy, out_dir=None):
        """An A* route; a goal inside a clearance zone (a spot right in front of a seat) is reached
        by a last straight leg from the nearest free point in ``out_dir`` (away from the object)."""
        start, goal_xy = np.asarray(start, float), np.asarray(goal_xy, float)
        if not self.grid.is_free(start):
            return np.array([start, goal_xy])             # start inside a clearance zone: walk straight out
        via = goal_xy
        if not self.grid.is_free(goal_xy) and out_dir is not None:
            for d in np.arange(0.1, 1.6, 0.1):
                if self.grid.is_free(goal_xy + d * np.asarray(out_dir)):
                    via = goal_xy + d * np.asarray(out_dir)
                    break
        try:
            route = self.grid.astar(start, via)
        except PathError:
            return np.array([start, goal_xy])
        return route if via is goal_xy else np.vstack([route, goal_xy])

    def walk_to(self, motion, goal_xy, command, speed=1.1, out_dir=None, ramp=0.5):
        """Walk (locomotion clips along an A* path) from a standstill to ``goal_xy``."""
        start = motion.root[-1, :2].numpy().astype(float)
        dense = resample_path(self.route(start, goal_xy, out_dir), 400)
        arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
        if arc[-1] > 0.25:                                 # face the way first (walk clips start facing it)
            ahead = dense[min(len(dense) - 1, int(np.searchsorted(arc, 0.5)))] - dense[0]
            self.turn_to(motion, float(np.arctan2(ahead[1], ahead[0])), f"turn ({command})")
        done, pieces = 0.0, 0
        t = (np.arange(1, self.steps) * self.f) / 30.0                          # steps after the observed one
        while arc[-1] - done > 0.03 and pieces < 12:
            # walk clips start from a standstill: the first piece speeds up over `ramp` seconds
            run = np.where(t < ramp, 0.5 * speed * t ** 2 / ramp, speed * (t - ramp / 2)) if pieces == 0 else speed * t
            s = np.minimum(done + run, arc[-1])
            pts = np.stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])], -1)
            path = np.concatenate([motion.root[-1:, :2].numpy(), pts])            # (T', 2)
            last = arc[-1] - s[-1] < 0.03            # the piece that arrives: where it stops, the next clip starts
            r, q = self.clip(motion, self.loco, "walk", pts.mean(0), path_w=path,
                             candidates=4 * self.candidates if last else None)
            seg = Segment(command, "locomotion", "walk", 0, 0, path=path)
            full_r = torch.cat([motion.root[-self.f:], r])
            seg.path_err_cm = 100 * float(metrics.path_error(full_r[None], torch.tensor(path, dtype=torch.float32)[None], self.f)[0])
            self.append(motion, r, q, seg)
            done = float(s[-1])
            pieces += 1

    def turn_to(self, motion, yaw, command, max_turn=np.deg2rad(110)):
        """Turn on the spot (idle clips of the interaction model towards the current pose, turned);
        a turn wider than ``max_turn`` is taken in two halves, each a common idle clip."""
        delta = float(yaw - heading(motion.rot6d[-1, 0]))
        delta = (delta + np.pi) % (2 * np.pi) - np.pi
        if abs(delta) < np.deg2rad(30):
            return
        parts = 2 if abs(delta) > max_turn else 1
        for _ in range(parts):
            r0, q0 = motion.root[-1], motion.rot6d[-1]
            q = q0.clone()
            q[0] = matrix_to_rot6d(rot_z(torch.tensor(delta / parts, dtype=torch.float32)) @ rot6d_to_matrix(q0[0]))
            # the next clip starts from this heading: take the best of more samples
            self.interact(motion, "idle", None, command, target=(r0.clone(), q), candidates=4 * self.candidates)

    def interact(self, motion, action, obj, command, target=None, candidates=None):
        if target is None:
            target = sample_targets(self.targets, self.scene, action, obj.id, seed=int(self.rng.integers(2**31)))
            target = (target[0][0], target[1][0])
        r, q = self.clip(motion, self.inter, action, target[0][:2].numpy(), target_w=target, candidates=candidates)
        seg = Segment(command, "interaction", action, 0, 0, object_id=obj.id if obj is not None else -1, target=target)
        tj = motion_joints(target[0][None, None], target[1][None, None])[0, 0]
        seg.target_err_cm = 100 * float(metrics.target_error(motion_joints(r[None, -1:], q[None, -1:]), tj[None])[0])
        self.append(motion, r, q, seg)

    # --- targets and where their clips start -------------------------------------------------
    def sample_target(self, action, obj):
        """A target pose from the semantic-target model, turned to the nearest of the headings the
        dataset's poses have on this object (seated and standing: facing out of its front; lying:
        along it, either way), then set down on it again. The small VAE's headings scatter by tens
        of degrees, and a clip must start from where its target implies (``start_of``)."""
        r, q = sample_targets(self.targets, self.scene, action, obj.id, seed=int(self.rng.integers(2**31)))
        r, q = r[0], q[0]
        rel = float(heading(q[0])) - float(obj.yaw)
        snap = (np.pi / 2) * np.round(rel / (np.pi / 2)) if action == "lie" else 0.0
        if action == "lie" and abs(np.cos(snap)) > 0.5:            # lying across the bed is not a mode: pick along
            snap = snap + np.sign(rel - snap or 1.0) * np.pi / 2
        return self.placed(action, obj, (r, q), r[:2].numpy(), float(obj.yaw) + snap)

    @staticmethod
    def start_of(target, mode):
        """Where a clip that ends in ``target`` starts (``(xy, yaw)``, room frame), ``mode`` being
        ``(dx, dy, dyaw)``: the start in the frame of the final pose (``handover_offsets``)."""
        dx, dy, dyaw = mode
        yaw = float(heading(target[1][0]))
        return target[0][:2].numpy() + rotate_xy(np.array([dx, dy]), yaw), yaw + dyaw

    @staticmethod
    def end_of(xy, yaw, mode):
        """Inverse of ``start_of``: where a clip that starts at ``(xy, yaw)`` ends."""
        dx, dy, dyaw = mode
        end_yaw = yaw - dyaw
        return np.asarray(xy, float) - rotate_xy(np.array([dx, dy]), end_yaw), end_yaw

    def placed(self, action, obj, pose, xy, yaw):
        """``pose`` moved to ``xy`` / ``yaw`` and set down on ``obj`` (on the floor for stand_up)."""
        r, q = repose(pose[0], pose[1], xy, yaw)
        return place_on(self.scene, obj, action, r[None], q[None])[0], q

    def on_object(self, obj, pose) -> float:
        """How well a placed pose rests on ``obj``: mean distance of the body's points above the
        object's surface (points hanging beyond it are far) plus penetration of other furniture."""
        pts = body_surface_from_motion(pose[0][None, None], pose[1][None, None])[0, 0]
        d = self.scene.sdf(pts[None], [obj.id])[0].clamp_min(0).mean()
        return float(d) + float(self.scene.inside(pts).float().mean())

    def sit_plan(self, obj, target=None, tries=8):
        """A sit target on ``obj`` whose clip start (standing in front, back to the seat) is reachable."""
        modes = self.handover[("sit", obj.label)]
        for _ in range(tries if target is None else 1):
            tgt = target if target is not None else self.sample_target("sit", obj)
            xy, yaw = self.start_of(tgt, modes[0])
            if self.scene.contains_xy(xy, 0.2) and not bool(self.scene.inside(torch.tensor([[*xy, 0.5]])).any()):
                return tgt, xy, yaw
        return tgt, self.approach_spot(obj), float(obj.yaw)

    def stand_target(self, obj, seated):
        """A standing pose where the dataset's stand-up clips end, seen from the seated pose (they
        end facing out of the object's front, as its seated poses face)."""
        xy, yaw = self.end_of(seated[0][:2].numpy(), float(obj.yaw), self.handover[("stand_up", obj.label)][0])
        return self.placed("stand_up", obj, self.sample_target("stand_up", obj), xy, yaw)

    def fit_to_body(self, action, obj, motion, target, mode):
        """``target`` slid along the object (same heading) so that its clip starts where the body now
        is: walking and turning end a few cm off the planned start, and the dataset's clips of one
        action all start at the same offset from their end. Only along the seat or mattress, and only
        within the span where the dataset seats people (``data_synth.actions._seat_spot``): a chair
        has one spot, and a target pushed off the front edge would not rest on the object."""
        dx, dy, _ = mode
        yaw = float(heading(target[1][0]))
        want = motion.root[-1, :2].numpy() - rotate_xy(np.array([dx, dy]), yaw)
        centre, _, along, surf = obj.surface_world("seat" if obj.item.seat is not None else "bed")
        room = max(0.0, surf.width / 2 - 0.45)
        now = float(np.dot(target[0][:2].numpy() - centre[:2], along))
        shift = float(np.clip(now + np.dot(want - target[0][:2].numpy(), along), -room, room)) - now
        if abs(shift) < 0.01:
            return target
        return self.placed(action, obj, target, target[0][:2].numpy() + shift * along, yaw)

    def sit_down(self, motion, obj, cmd, target=None):
        """Walk to where the sit clip starts (standing in front of the target, back to the seat), turn, sit."""
        tgt, xy, yaw = self.sit_plan(obj, target)
        if np.linalg.norm(xy - motion.root[-1, :2].numpy()) > 0.05:
            self.walk_to(motion, xy, cmd, out_dir=rotate_xy(np.array([1.0, 0.0]), yaw))
        self.turn_to(motion, yaw, f"turn ({cmd})")
        tgt = self.fit_to_body("sit", obj, motion, tgt, self.handover[("sit", obj.label)][0])
        self.interact(motion, "sit", obj, cmd, target=tgt)

    def lie_down(self, motion, obj, cmd, seated_here: bool):
        """Lie clips start seated on the front edge, turned 90 degrees from the lying heading, the
        pelvis 0.5-0.9 m (couch, bed) in front of where it ends: take the seated pose (the current
        one, or a sampled seat to sit down on first), put the lying pose where that clip ends, with
        the head towards whichever end it fits better, and lie down."""
        seat = (motion.root[-1], motion.rot6d[-1]) if seated_here else self.sample_target("sit", obj)
        lie = self.sample_target("lie", obj)
        seat_xy, seat_yaw = seat[0][:2].numpy(), float(heading(seat[1][0]))
        options = []
        for mode in self.handover[("lie", obj.label)]:
            tgt = self.placed("lie", obj, lie, *self.end_of(seat_xy, seat_yaw, mode))
            options.append((self.on_object(obj, tgt), mode, tgt))
        _, mode, tgt = min(options, key=lambda o: o[0])
        if not seated_here:
            self.sit_down(motion, obj, f"sit ({cmd})", target=seat)
        tgt = self.fit_to_body("lie", obj, motion, tgt, mode)
        self.interact(motion, "lie", obj, cmd, target=tgt)

    def approach_spot(self, obj):
        """A free point in front of an object (where ``walk:OBJECT`` ends)."""
        fwd = np.array([np.cos(obj.yaw), np.sin(obj.yaw)])
        side = np.array([-fwd[1], fwd[0]])
        c = obj.surface_world("seat")[0] if obj.item.seat is not None else np.array([obj.x, obj.y])
        for d in (0.45, 0.6, 0.8, 1.0, 1.3):
            for lat in (0.0, 0.3, -0.3, 0.6, -0.6):
                p = c[:2] + fwd * (obj.item.footprint[0] + d) + side * lat
                if self.grid.is_free(p):
                    return p
        raise CommandError(f"no free spot in front of {obj.label} #{obj.id} to approach it from")


def generate_long_term(scene, commands, vq, loco, inter, targets, start=None, seed: int = 0,
                       temperature: float = 1.0, candidates: int = 8, handover: dict | None = None) -> LongMotion:
    """Carry out ``commands`` (``[(action, label)]``) in ``scene``; ``start`` is an initial
    motion ``(root (T0, 3), rot6d (T0, J, 6))`` of at least 2 frames in room coordinates.
    ``handover``: ``handover_offsets(ds)`` of the dataset the models were trained on
    (default: the values measured on the tiny preset)."""
    resolve(scene, commands)
    ch = Chainer(scene, vq, loco, inter, targets, seed=seed, temperature=temperature, candidates=candidates,
                 handover=handover)
    if start is None:
        raise ValueError("a start motion of at least 2 frames is needed (e.g. from data_synth.generate_clip)")
    motion = LongMotion(root=torch.as_tensor(start[0], dtype=torch.float32), rot6d=torch.as_tensor(start[1], dtype=torch.float32))
    if len(motion.root) < 2:
        raise ValueError("the start motion needs at least 2 frames")
    on, state = None, None                               # the object we sit / lie on, if any, and how
    for action, label in commands:
        cmd = f"{action}:{label}"
        here = motion.root[-1, :2].numpy()
        objs = scene.objects_with(label.split("#")[0])
        if "#" in label:
            objs = [o for o in objs if str(o.id) == label.split("#")[1]]
        obj = min(objs, key=lambda o: np.hypot(o.x - here[0], o.y - here[1]))
        if on is not None and on.id == obj.id and action == state:
            continue                                     # already doing it
        if on is not None and not (on.id == obj.id and state == "sit" and action == "lie"):
            ch.interact(motion, "stand_up", on, f"stand_up:{on.label}",
                        target=ch.stand_target(on, (motion.root[-1], motion.rot6d[-1])))
            on = state = None
        if action == "walk":
            spot = ch.approach_spot(obj)
            if np.linalg.norm(spot - here) > 0.4:
                ch.walk_to(motion, spot, cmd)
        elif action == "sit":
            ch.sit_down(motion, obj, cmd)
        else:                                            # lie: from sitting on the object, sitting down first if needed
            ch.lie_down(motion, obj, cmd, seated_here=on is not None)
        on, state = (obj, action) if action != "walk" else (None, None)
    return motion
