"""Long-term generation in a scene (Sec. 3.5, the paper's Figure 1).

A list of ``(action, object)`` commands becomes one continuous motion by chaining short
clips, each conditioned on the **last 2 frames** of the one before (one latent step, the
minimum, since T / T' = 2):

- the interaction configuration (target pose + action) drives the body to a target pose
  sampled by the semantic-target model (``targets.py``);
- each interaction clip starts where the dataset's clips of that action start, seen from
  their final pose (``handover_offsets``): a sit clip starts standing 0.58 m in front of
  the seated pose, back to the seat; a lie clip starts standing 0.12 m in front of the
  bed's front edge, back to it, level with where the pelvis will lie, and sits and lies
  down in one go; a stand-up clip ends 0.94 m in front of the seat. The planner therefore
  first samples the target, then derives the start from it: a body chained into a clip
  from a state the clips never start from lands far from its target;
- to reach that start, an A* path from the current position, walked by the *locomotion*
  configuration (path + target XY) in legs of at most 1.4 m, each one clip from a
  standstill to a standstill (the dataset's walks all start from one), then a turn on the
  spot (an idle clip of the interaction configuration towards a standing pose, turned);
- leaving a seat or bed, one first stands up (also to lie down on the couch one sits on);
- every clip is the best of several samples (closest to its target or path end), drawn
  again while the best one misses by more than a tolerance, and on while it is still
  outside the stage-2 bound of its kind (or, sitting or lying, does not touch its object);
  each new draw aims off by the mean miss, and since the interaction model follows its
  start far more than its target, a target may move a few cm on its object to where the
  samples land (``refit_on``, ``refit_standing``).

Each clip is generated in its own canonical frame (the first observed frame at the
origin, facing +x), decoded, mapped back to the room, and appended without its 2 observed
frames; the decoded clip is translated so its last observed frame meets the motion so far
(the decoder reproduces the observed frames only up to its reconstruction error).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch

from data_synth.actions import ACTIONS, generate_clip
from data_synth.dataset import clip_to_world, rotate_xy, world_to_clip
from data_synth.furniture import AFFORDANCES, LABELS
from data_synth.locomotion import wrap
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
    ("lie", "couch", "edge"): 0.12, ("lie", "bed", "edge"): 0.12,
    ("lie", "couch", "spot"): (0.08, 0.17, 0.0), ("lie", "bed", "spot"): (0.08, 0.17, 0.0),
}


# The stage-2 bounds (issue 4, ``bench gpt``): path error of a locomotion clip, target error of an
# interaction clip (m). A clip whose best sample is above its bound is drawn again.
STAGE2_BOUNDS = {"locomotion": 0.10, "interaction": 0.08}
# how far below standing height the pelvis may go while walking (m): the dataset's walks stay
# within 9 cm of it (their lowest pelvis, 1st percentile: 84.8 cm against 93.5 standing)
WALK_SINK = 0.09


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
    the turn when clips turn by more than 45 degrees, e.g. lying down to the left or right).
    Lie clips start standing at the front edge, whatever the bed's depth: ``("lie", label, "edge")``
    is how far in front of the edge (m), the median; ``("lie", label, "spot")`` is where their
    pelvis lies, ``(lo, hi, depth)``: along the mattress towards the head end from its centre,
    p5 to p95, and in depth from its centre line towards the front, the median (m)."""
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
            if a == "lie":          # how far in front of the front edge lie clips start, where the pelvis lies
                ahead, spot = [], []
                for i in torch.nonzero(m)[:, 0].tolist():
                    obj = ds.scene(int(split["scene_id"][i])).object(int(split["object_id"][i]))
                    centre, fwd, along, surf = obj.surface_world("bed")       # the front edge: depth / 2 ahead
                    start, end = clip_to_world(split["root"][i, [0, -1]].numpy(), split["frame"][i].tolist())[:, :2]
                    ahead.append(float(np.dot(start - centre[:2], fwd) - surf.depth / 2))
                    spot.append(((surf.head_dir or 1) * float(np.dot(end - centre[:2], along)),   # towards the head
                                 float(np.dot(end - centre[:2], fwd))))
                out[(a, label, "edge")] = float(np.median(ahead))
                spot = np.array(spot)
                lo, hi = np.percentile(spot[:, 0], [5, 95])
                out[(a, label, "spot")] = (float(lo), float(hi), float(np.median(spot[:, 1])))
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
                 handover=None, rounds=3, tolerance=0.05, max_rounds=12, bounds=None):
        self.scene, self.vq, self.loco, self.inter, self.targets = scene, vq, loco, inter, targets
        self.handover = {**DEFAULT_HANDOVER, **(handover or {})}
        self.grid = OccupancyGrid(scene)
        self.steps, self.f = loco.cfg.steps, vq.cfg.downsample
        self.frames = self.steps * self.f
        pts, labs = scene.point_cloud(points, seed=seed)
        self.pts, self.labs = pts.numpy().astype(np.float64), labs
        self.rng = np.random.default_rng(seed)
        self.seed, self.temperature, self.candidates = seed, temperature, candidates
        self.rounds, self.tolerance = max(1, int(rounds)), float(tolerance)
        self.max_rounds = max(self.rounds, int(max_rounds))
        self.bounds = {**STAGE2_BOUNDS, **(bounds or {})}
        # a neutral standing pose (feet side by side): the first frame of an idle clip of this room
        idle = generate_clip(scene, self.grid, "idle", np.random.default_rng(seed), frames=8)
        self.standing = (torch.as_tensor(idle.root[0], dtype=torch.float32), torch.as_tensor(idle.rot6d[0], dtype=torch.float32))
        self.draws = 0                                     # sampling calls so far (rounds of all clips)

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
    def clip(self, motion: LongMotion, model, action: str, centre_xy, path_w=None, target_w=None, candidates=None,
             refit=None, refits: int = 2, touch=None):
        """Generate one clip after ``motion``; returns its new frames in room coordinates.

        ``refit(target, xy, yaw)``: where on its object the target may move, given where the
        samples land (room frame); called at most ``refits`` times, when the best sample of a draw
        misses by more than the bound. The target the clip was made for is ``self.clip_target``,
        whether its best sample is still outside its bound ``self.clip_outside``.
        ``touch``: an object id the final frame must touch (within 2 cm, the contact metric's
        threshold), or else the sample counts as outside its bound."""
        last_r, last_q = motion.root[-self.f:], motion.rot6d[-self.f:]
        frame = self.frame_of(last_r, last_q)
        obs_r, obs_q = self.to_clip(last_r, last_q, frame)
        observed = self.vq.encode(obs_r[None], obs_q[None])                       # (1, 1, G)
        points, labels = self.points_near(centre_xy, frame)
        base = Conditions(points=points, point_labels=labels, action=torch.tensor([ACTIONS.index(action)]))
        path = tr = tq = None
        if path_w is not None:
            path = torch.tensor(world_to_clip(path_w, frame), dtype=torch.float32)[None]      # (1, T', 2)
        if target_w is not None:
            tr, tq = self.to_clip(target_w[0][None], target_w[1][None], frame)
            goal = motion_joints(tr[None], tq[None])[0, 0]                                   # (J, 3)

        def conditions(aim):
            """The conditions with the path / target moved by ``-aim`` (clip frame)."""
            cond = replace(base)
            if path is not None:
                cond.path = path - aim
                cond.goal = cond.path[:, -1]
            if tr is not None:
                ar = tr.clone()
                ar[:, :2] -= aim
                cond.target = torch.zeros(1, self.steps, TARGET_DIM)
                cond.target[:, -1] = motion_joints(ar[None], tq[None])[0, 0].flatten()
                cond.target_mask = torch.zeros(1, self.steps, dtype=torch.bool)
                cond.target_mask[:, -1] = True
                cond = with_target_codes(cond, self.vq, ar, tq)
            return cond

        # best of `candidates` samples, scored after the shift that meets the motion so far (the
        # decoder reproduces the observed frames only up to a few cm, and that shift moves the whole
        # clip); a sample outside the stage-2 bound of its kind (`self.bounds`) scores 1 m worse.
        # While the best misses by more than `tolerance` (m), draw again (`rounds` draws), and on
        # while it is outside its bound (`max_rounds` draws). Each new draw aims off by the mean
        # miss so far (the model's bias from this start), and `refit` may move the target
        bound = self.bounds["interaction" if tr is not None else "locomotion"]
        best_r = best_q = best_t = None
        best_s, best_out = float("inf"), True
        aim = torch.zeros(path.shape[1], 2) if path is not None else torch.zeros(2)
        for n in range(self.max_rounds):
            idx = sample(model, conditions(aim), k=candidates or self.candidates, observed=observed,
                         seed=int(self.rng.integers(2**31)), temperature=self.temperature)
            r, q = self.vq.decode(idx)
            r = r + (obs_r[-1] - r[:, self.f - 1])[:, None]        # as appended below
            if tr is not None:
                # joints, and the heading (m per radian): a lie clip must start facing exactly away
                # from the bed, and a turn is made for its heading
                err = metrics.target_error(motion_joints(r[:, -1:], q[:, -1:]), goal.expand(len(r), -1, -1))
                turn = heading(q[:, -1, 0]) - heading(tq[0, 0])
                score = err + (0.5 if action == "idle" else 0.2) * torch.atan2(torch.sin(turn), torch.cos(turn)).abs()
                miss = (r[:, -1, :2] - tr[0, :2]).mean(0)                            # (2,)
                outside = err > bound
            else:
                score, outside = self.walk_score(r, path, bound)
                better = torch.argsort(score)[:max(1, len(score) // 2)]            # the better half
                miss = (r[better, self.f - 1::self.f, :2] - path).mean(0)          # (T', 2)
            if touch is not None:
                outside = outside | (self.final_distance(r[:, -1], q[:, -1], frame, touch) >= 0.02)
            score = score + outside.float()
            k = int(score.argmin())
            if float(score[k]) < best_s:
                best_s, best_out, best_r, best_q, best_t = float(score[k]), bool(outside[k]), r[k], q[k], target_w
            self.draws += 1
            if best_s <= self.tolerance or (n + 1 >= self.rounds and not best_out):
                break
            if refit is not None and refits > 0 and best_out and n + 1 < self.max_rounds:
                # the interaction model follows its start more than its target (a target moved by
                # 10 cm moved its samples' mean end by under 1 mm (lie) to 6 mm (sit) on test clips):
                # put the target where the better half of the samples lands, as far as the object
                # allows, and draw again
                top = torch.argsort(score)[:max(1, len(score) // 2)]
                xy = clip_to_world(r[top, -1, :2].mean(0, keepdim=True).numpy(), frame)[0, :2]
                h = heading(q[top, -1, 0])
                yaw = float(torch.atan2(torch.sin(h).mean(), torch.cos(h).mean())) + frame[2]
                target_w = refit(target_w, xy, yaw)
                tr, tq = self.to_clip(target_w[0][None], target_w[1][None], frame)
                goal = motion_joints(tr[None], tq[None])[0, 0]
                aim = torch.zeros_like(aim)        # (the best so far stays, with the target it was made for)
                refits -= 1
                continue
            # aim off by 0.7 of the mean miss (all of it overshot on walks), at most 0.3 m: a model
            # that misses by more cannot reach the target from here
            aim = aim + 0.7 * miss
            aim = aim * torch.clamp(0.3 / aim.norm(dim=-1, keepdim=True).clamp_min(1e-9), max=1.0)
        self.clip_target, self.clip_outside = best_t, best_out
        r, q = self.to_world(best_r, best_q, frame)
        r = r + (motion.root[-1] - r[self.f - 1])          # meet the motion so far exactly (float round-off)
        return r[self.f:], q[self.f:]

    def walk_score(self, r, path, bound):
        """Scores of walk samples ``r (K, T, 3)`` along ``path (1, T', 2)`` (clip frame), and which
        are outside ``bound``: follow the path, and above all end where it ends (the next clip
        starts there), both within the bound; and stay upright all the way (the pelvis at most
        ``WALK_SINK`` below standing height): the next clip follows its start, and a walk that
        sank to a seat's height (62 cm, seen) handed it a crouch it did not get out of."""
        err = metrics.path_error(r, path.expand(len(r), -1, -1), self.f)
        end = (r[:, -1, :2] - path[:, -1]).norm(dim=-1)
        sink = (self.standing[0][2] - WALK_SINK - r[:, self.f:, 2].min(1).values).clamp_min(0)
        return err + 2 * end + 2 * sink, (torch.maximum(err, end) > bound) | (sink > 0)

    def final_distance(self, root, rot6d, frame, object_id) -> torch.Tensor:
        """Distance from the bodies ``root (K, 3)``, ``rot6d (K, J, 6)`` (clip frame) to an object, ``(K,)``."""
        r, q = self.to_world(root, rot6d, frame)
        return metrics.min_distance(self.scene, body_surface_from_motion(r, q), [object_id])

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

    @staticmethod
    def walk_profile(length: float, speed: float = 1.1, ramp: float = 0.5, stop: float = 0.6, fps: float = 30.0):
        """Distance walked at each frame, ``(n,)``, from a standstill to a standstill ``length`` m
        away: speeding up over ``ramp`` s, slowing down over the last ``stop`` s (a trapezoid, or a
        triangle when the walk is short), as the dataset's walks start and stop."""
        def covered(total):                        # distance walked by each frame of a profile lasting `total` s
            tt = np.arange(0, total + 1 / fps, 1 / fps)
            v = speed * np.clip(np.minimum(tt / ramp, (total - tt) / stop), 0, 1)
            return np.r_[0, np.cumsum((v[1:] + v[:-1]) / 2 / fps)]
        lo, hi = 0.0, length / speed + ramp + stop + 1.0
        for _ in range(40):                        # the duration whose profile covers `length`
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if covered(mid)[-1] < length else (lo, mid)
        d = covered(hi)
        return np.minimum(d * length / max(d[-1], 1e-9), length)

    def walk_to(self, motion, goal_xy, command, out_dir=None, ramp=0.5, leg=1.4, splits: int = 1):
        """Walk (locomotion clips along an A* path) from a standstill to a standstill at ``goal_xy``.

        Every walk clip of the dataset starts from a standstill, so a clip chained mid-stride is
        out of distribution (an arriving piece handed over at full speed ended 25-75 cm from its
        goal). The route is therefore cut into equal legs of at most ``leg`` m, each walked by one
        clip from a standstill to a standstill (``walk_profile``, the speed set so that the leg ends
        0.2 s before its clip does; walking at the dataset's pace and standing still for the rest of
        the clip ended twice as far off: the dataset has no walks shorter than 1.3 m); a leg too
        long for one clip continues in pieces. A piece still outside its bound after its draws
        sends the rest of the route to be walked in legs half as long (``splits`` times at most)."""
        start = motion.root[-1, :2].numpy().astype(float)
        dense = resample_path(self.route(start, goal_xy, out_dir), 400)
        arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
        per = (self.steps - 1) * self.f                                          # new frames per clip
        n_legs = max(1, int(np.ceil(arc[-1] / leg - 1e-9)))
        for k in range(n_legs):
            a0, a1 = arc[-1] * k / n_legs, arc[-1] * (k + 1) / n_legs
            if a1 - a0 < 0.03:
                break
            here = motion.root[-1, :2].numpy()
            if a1 - a0 > 0.25:                             # face the way first (walk clips start facing it)
                ahead = dense[min(len(dense) - 1, int(np.searchsorted(arc, a0 + 0.5)))] - here
                self.turn_to(motion, float(np.arctan2(ahead[1], ahead[0])), f"turn ({command})")
            v = min(1.8, (a1 - a0) / max(per / 30.0 - 0.2 - (ramp + 0.6) / 2, 0.5))
            dist = a0 + self.walk_profile(float(a1 - a0), v, ramp)
            pieces = 0
            while pieces * per < len(dist) - 1 and pieces < 12:
                at = pieces * per + np.arange(1, self.steps) * self.f          # frames of this piece's steps
                s = dist[np.minimum(at, len(dist) - 1)]
                pts = np.stack([np.interp(s, arc, dense[:, 0]), np.interp(s, arc, dense[:, 1])], -1)
                path = np.concatenate([motion.root[-1:, :2].numpy(), pts])        # (T', 2)
                # the piece that arrives: where it stops, the next clip starts (8x the samples: with 4x,
                # 12 lists of bench long ended their legs 14.1 cm from the goal on average, with 8x 10.1 cm)
                last = at[-1] >= len(dist) - 1
                best = None
                for _ in range(2):                # a piece outside its bound is drawn once more, afresh
                    r, q = self.clip(motion, self.loco, "walk", pts.mean(0), path_w=path,
                                     candidates=8 * self.candidates if last else None)
                    seg = Segment(command, "locomotion", "walk", 0, 0, path=path)
                    full_r = torch.cat([motion.root[-self.f:], r])
                    seg.path_err_cm = 100 * float(metrics.path_error(full_r[None], torch.tensor(path, dtype=torch.float32)[None], self.f)[0])
                    if best is None or (self.clip_outside, seg.path_err_cm) < best[0]:
                        best = ((self.clip_outside, seg.path_err_cm), r, q, seg)
                    if not self.clip_outside:
                        break
                if best[0][0] and splits > 0 and a1 - a0 > 2 * 0.25:
                    # still outside: walk the rest of the route again, in legs half as long
                    return self.walk_to(motion, goal_xy, command, out_dir, ramp, leg=(a1 - a0) / 2, splits=splits - 1)
                self.append(motion, *best[1:])
                pieces += 1

    def turn_to(self, motion, yaw, command, max_turn=np.deg2rad(110), min_turn=np.deg2rad(30), tries=3):
        """Turn on the spot (idle clips of the interaction model towards a standing pose, turned);
        a turn wider than ``max_turn`` is taken in two halves, each a common idle clip. A turn that
        ends ``min_turn`` or more off is turned again (``tries`` turns at most): the clip after it
        starts from this heading (a lie clip begun 30 degrees askew missed its target by 36 cm)."""
        for _ in range(tries):
            delta = float(wrap(yaw - float(heading(motion.rot6d[-1, 0]))))
            if abs(delta) < min_turn:
                return
            parts = 2 if abs(delta) > max_turn else 1
            for _ in range(parts):
                self.turn_once(motion, float(heading(motion.rot6d[-1, 0])) + delta / parts, command)

    def turn_once(self, motion, yaw, command, splits: int = 1):
        """One idle clip that turns to ``yaw``. Its target: standing where the body is, turned,
        feet side by side (the current pose turned kept a walk's last stride: its feet were
        30-57 cm from the turn's). A clip still outside its bound after all its draws is undone
        and the turn taken in two halves (``splits`` times at most)."""
        r0 = motion.root[-1]
        now = float(heading(motion.rot6d[-1, 0]))
        target = repose(self.standing[0], self.standing[1], r0[:2].numpy(), yaw)
        self.interact(motion, "idle", None, command, target=target, candidates=4 * self.candidates,
                      refit=self.refit_standing())
        if splits > 0 and motion.segments[-1].target_err_cm > 100 * self.bounds["interaction"]:
            self.undo(motion)
            half = now + float(wrap(yaw - now)) / 2
            self.turn_once(motion, half, command, splits - 1)
            self.turn_once(motion, yaw, command, splits - 1)

    @staticmethod
    def undo(motion):
        """Remove the last clip from ``motion``."""
        seg = motion.segments.pop()
        motion.seams.pop()
        motion.root, motion.rot6d = motion.root[:seg.start], motion.rot6d[:seg.start]

    def interact(self, motion, action, obj, command, target=None, candidates=None, refit=None):
        if target is None:
            target = sample_targets(self.targets, self.scene, action, obj.id, seed=int(self.rng.integers(2**31)))
            target = (target[0][0], target[1][0])
        r, q = self.clip(motion, self.inter, action, target[0][:2].numpy(), target_w=target, candidates=candidates,
                         refit=refit, touch=obj.id if action in ("sit", "lie") else None)
        target = self.clip_target
        seg = Segment(command, "interaction", action, 0, 0, object_id=obj.id if obj is not None else -1, target=target)
        tj = motion_joints(target[0][None, None], target[1][None, None])[0, 0]
        seg.target_err_cm = 100 * float(metrics.target_error(motion_joints(r[None, -1:], q[None, -1:]), tj[None])[0])
        self.append(motion, r, q, seg)

    def get_up(self, motion, obj, command):
        """Stand up from lying. The dataset has no clips that get up from lying (its stand-up clips
        all start seated, and one chained from lying flails: joint jumps of 9-16 times the dataset's
        99th percentile), so: a fresh lie-down clip from where the last one started (standing at
        the edge) towards the pose we lie in now, played backwards, its first frame moved onto the
        current one (a lie-down played backwards is how people get up)."""
        lie = next(s for s in reversed(motion.segments) if s.action == "lie")
        before = LongMotion(motion.root[:lie.start], motion.rot6d[:lie.start])
        now = (motion.root[-1].clone(), motion.rot6d[-1].clone())
        r, q = self.clip(before, self.inter, "lie", now[0][:2].numpy(), target_w=now)
        r, q = torch.flip(r, [0]), torch.flip(q, [0])
        shift = motion.root[-1] - r[0]
        r = r + shift
        stand = (before.root[-1] + shift, before.rot6d[-1])          # where it ends: that start, moved alike
        seg = Segment(command, "interaction", "stand_up", 0, 0, object_id=obj.id, target=stand)
        tj = motion_joints(stand[0][None, None], stand[1][None, None])[0, 0]
        seg.target_err_cm = 100 * float(metrics.target_error(motion_joints(r[None, -1:], q[None, -1:]), tj[None])[0])
        self.append(motion, r[1:], q[1:], seg)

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

    def fit_to_body(self, action, obj, motion, target, mode, depth=(-0.03, 0.08), turn=0.0):
        """``target`` moved on the object so that its clip starts where the body now is: walking
        and turning end some cm and degrees off the planned start, and the dataset's clips of one
        action all start at the same offset from their end (``mode``). The move is bounded as in
        ``move_on``; ``turn``: turn the target by at most that (rad) to the body's heading (a lie
        clip ends 0.9 m across a bed from where it starts, so a start 10 degrees askew ends 16 cm
        along the bed)."""
        dx, dy, dyaw = mode
        yaw = float(heading(target[1][0]))
        want_yaw = float(heading(motion.rot6d[-1, 0])) - dyaw            # the heading the clip will end in
        rot = float(np.clip(wrap(want_yaw - yaw), -turn, turn))
        want = motion.root[-1, :2].numpy() - rotate_xy(np.array([dx, dy]), yaw + rot)
        return self.move_on(action, obj, target, want, yaw + rot, depth)

    def move_on(self, action, obj, target, xy, yaw, depth=(-0.03, 0.08)):
        """``target`` moved towards ``xy`` / turned to ``yaw`` on its object and set down on it again:
        along the seat or mattress only within the span where the dataset seats people
        (``data_synth.actions._seat_spot``; a chair: a few cm either side), in depth only ``depth`` m
        (towards the front, positive: sitting further forward is fine, further back is the
        backrest); a move that pushes the body into furniture is halved until it does not."""
        yaw0 = float(heading(target[1][0]))
        rot = float(wrap(yaw - yaw0))
        centre, fwd, along, surf = obj.surface_world("seat" if obj.item.seat is not None else "bed")
        room = max(0.06, surf.width / 2 - 0.45)
        now = float(np.dot(target[0][:2].numpy() - centre[:2], along))
        move = np.asarray(xy, float) - target[0][:2].numpy()
        shift = (float(np.clip(now + np.dot(move, along), -room, room)) - now) * along + \
            float(np.clip(np.dot(move, fwd), *depth)) * fwd
        if np.linalg.norm(shift) < 0.01 and abs(rot) < np.deg2rad(1):
            return target
        base = self.penetration(target)
        z = float(self.placed(action, obj, target, target[0][:2].numpy(), yaw0)[0][2])   # set down where it is
        for _ in range(4):
            moved = self.placed(action, obj, target, target[0][:2].numpy() + shift, yaw0 + rot)
            # into furniture, or lifted onto it (set down on a backrest, an armrest): halve the move
            if self.penetration(moved) <= base + 0.005 and float(moved[0][2]) - z <= 0.03:
                return moved
            shift, rot = shift / 2, rot / 2
        return target

    @staticmethod
    def toward(target, xy, yaw, radius, turn):
        """Where a refit moves ``target``: towards ``xy`` by at most ``radius`` m, towards ``yaw`` by
        at most ``turn`` rad; ``(xy, yaw)``."""
        now = target[0][:2].numpy()
        move = np.asarray(xy, float) - now
        move = move * min(1.0, radius / max(float(np.linalg.norm(move)), 1e-9))
        yaw0 = float(heading(target[1][0]))
        return now + move, yaw0 + float(np.clip(wrap(yaw - yaw0), -turn, turn))

    def refit_on(self, action, obj, radius=0.15, depth=0.1, turn=np.deg2rad(10)):
        """A ``clip`` refit: the target moved on its object towards where the samples land, by at
        most ``radius`` m (``depth`` m of it across the object) and ``turn`` rad, along it within
        ``move_on``'s span."""
        def refit(target, xy, yaw):
            return self.move_on(action, obj, target, *self.toward(target, xy, yaw, radius, turn), depth=(-depth, depth))
        return refit

    def refit_standing(self, radius=0.1, turn=0.0):
        """A ``clip`` refit for a standing target (a turn on the spot, the end of a stand-up): moved
        towards where the samples land by at most ``radius`` m and ``turn`` rad, kept where it
        stays clear of furniture (people shuffle a little while they turn or get up; where
        exactly they stand is the planner's choice)."""
        def refit(target, xy, yaw):
            xy, yaw = self.toward(target, xy, yaw, radius, turn)
            now, yaw0 = target[0][:2].numpy(), float(heading(target[1][0]))
            base = self.penetration(target)
            for k in range(4):                         # halved while it would touch furniture
                moved = repose(target[0], target[1], now + (xy - now) / 2 ** k, float(yaw0 + wrap(yaw - yaw0) / 2 ** k))
                if self.penetration(moved) <= base + 0.005:
                    return moved
            return target
        return refit

    def penetration(self, pose) -> float:
        """Share of a pose's body points inside furniture (the backrest, an armrest, a table)."""
        pts = body_surface_from_motion(pose[0][None, None], pose[1][None, None])[0, 0]
        return float(self.scene.inside(pts).float().mean())

    def sit_down(self, motion, obj, cmd, target=None):
        """Walk to where the sit clip starts (standing in front of the target, back to the seat), turn, sit."""
        tgt, xy, yaw = self.sit_plan(obj, target)
        if np.linalg.norm(xy - motion.root[-1, :2].numpy()) > 0.05:
            self.walk_to(motion, xy, cmd, out_dir=rotate_xy(np.array([1.0, 0.0]), yaw))
        self.turn_to(motion, yaw, f"turn ({cmd})", min_turn=np.deg2rad(10))
        tgt = self.fit_to_body("sit", obj, motion, tgt, self.handover[("sit", obj.label)][0])
        self.interact(motion, "sit", obj, cmd, target=tgt, refit=self.refit_on("sit", obj))

    def lie_down(self, motion, obj, cmd):
        """Lie clips start *standing* at the front edge (``edge`` m in front of it, the median over
        the dataset), back to the bed, level with where the pelvis will lie, and lie down in one go
        (sitting down on the way). The target model knows which end the head goes to; where the
        pelvis lies is first set into the dataset's ``spot`` (on the centre line, a hand's width
        from the middle towards the head end). Walk to where the clip starts and turn; then the
        target moves to where the dataset's lie clips end seen from their start (level with it,
        0.44-0.51 m across a couch, 0.84-0.96 m across a bed, p10-p90): the lie model follows its
        start and barely its target (a target moved by 10 cm moved its ends by under 1 mm on test clips)."""
        lie = self.sample_target("lie", obj)
        centre, fwd, along, surf = obj.surface_world("bed")
        head = surf.head_dir or 1
        lo, hi, depth = self.handover[("lie", obj.label, "spot")]
        at = head * float(np.clip(head * self.along_of(obj, lie), lo, hi))
        lie = self.placed("lie", obj, lie, centre[:2] + at * along + depth * fwd, float(heading(lie[1][0])))
        edge = self.handover[("lie", obj.label, "edge")]
        xy = centre[:2] + at * along + (surf.depth / 2 + edge) * fwd          # the front edge + edge
        yaw = float(obj.yaw)
        if np.linalg.norm(xy - motion.root[-1, :2].numpy()) > 0.05:
            self.walk_to(motion, xy, cmd, out_dir=fwd)
        self.turn_to(motion, yaw, f"turn ({cmd})", min_turn=np.deg2rad(10))   # lie clips start square to the bed
        lie_yaw = float(heading(lie[1][0]))
        mode = min(self.handover[("lie", obj.label)],                          # lying down to this side
                   key=lambda m: abs(float(wrap(m[2] - (yaw - lie_yaw)))))
        tgt = self.fit_to_body("lie", obj, motion, lie, mode, depth=(-0.2, 0.2), turn=np.deg2rad(15))
        self.interact(motion, "lie", obj, cmd, target=tgt, candidates=4 * self.candidates,
                      refit=self.refit_on("lie", obj))

    @staticmethod
    def along_of(obj, pose) -> float:
        """Where a pose's pelvis is along the object's seat or mattress (m from its centre)."""
        centre, _, along, _ = obj.surface_world("seat")
        return float(np.dot(pose[0][:2].numpy() - centre[:2], along))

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
                       temperature: float = 1.0, candidates: int = 8, handover: dict | None = None,
                       rounds: int = 3, tolerance: float = 0.05, max_rounds: int = 12) -> LongMotion:
    """Carry out ``commands`` (``[(action, label)]``) in ``scene``; ``start`` is an initial
    motion ``(root (T0, 3), rot6d (T0, J, 6))`` of at least 2 frames in room coordinates.
    ``handover``: ``handover_offsets(ds)`` of the dataset the models were trained on
    (default: the values measured on the tiny preset). Each clip is the best of ``candidates``
    samples, drawn again while the best misses its target or path end by more than ``tolerance``
    metres (``rounds`` draws), and on while its error is above the stage-2 bound of its kind
    (``STAGE2_BOUNDS``: path 10 cm, target 8 cm) or a sit / lie sample does not touch its object,
    ``max_rounds`` draws at most."""
    resolve(scene, commands)
    ch = Chainer(scene, vq, loco, inter, targets, seed=seed, temperature=temperature, candidates=candidates,
                 handover=handover, rounds=rounds, tolerance=tolerance, max_rounds=max_rounds)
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
        if on is not None:                              # stand up first (also to lie down where we sit:
                                                        # the dataset's lie clips start standing)
            if state == "lie":
                ch.get_up(motion, on, f"stand_up:{on.label}")
            else:
                ch.interact(motion, "stand_up", on, f"stand_up:{on.label}",
                            target=ch.stand_target(on, (motion.root[-1], motion.rot6d[-1])),
                            refit=ch.refit_standing(turn=np.deg2rad(10)))
            on = state = None
        if action == "walk":
            spot = ch.approach_spot(obj)
            if np.linalg.norm(spot - motion.root[-1, :2].numpy()) > 0.4:
                ch.walk_to(motion, spot, cmd)
        elif action == "sit":
            ch.sit_down(motion, obj, cmd)
        else:
            ch.lie_down(motion, obj, cmd)
        on, state = (obj, action) if action != "walk" else (None, None)
    return motion
