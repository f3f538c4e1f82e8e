"""Footstep-driven locomotion: walking along a path and turning in place.

The stance foot never moves: a walk is a list of footsteps, each foot swinging
from one planted spot to the next while the other stays put (that is why the
ground-truth foot skate is ~0). The pelvis follows the feet, smoothed, and its
height is the lower of a nominal height and what both legs can reach, which
also gives the natural pelvis bob (lowest in double support).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .frames import wrap
from .navigation import resample_path
from .skeleton import ANKLE_HEIGHT, HIP_DROP, HIP_FORWARD, HIP_HALF_WIDTH, LEG_LENGTH, STAND_PELVIS_HEIGHT

FPS = 30


def minjerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


@dataclass
class Style:
    """Seeded per-clip style parameters of a walker."""

    step_length: float = 0.65   # metres per step
    step_time: float = 0.38     # swing duration, seconds
    double_support: float = 0.10
    stance_width: float = 0.18  # lateral distance between the feet centres
    lift: float = 0.07          # swing foot clearance (m)
    bob: float = 0.03           # knee flex below straight legs (m)
    arm_swing: float = 0.35     # radians per full stride
    lean: float = 0.06          # forward lean while walking (rad)
    turn_step: float = np.deg2rad(90)  # max heading change per pair of turning steps

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Style":
        return cls(step_length=rng.uniform(0.52, 0.78), step_time=rng.uniform(0.33, 0.42),
                   double_support=rng.uniform(0.07, 0.12), stance_width=rng.uniform(0.15, 0.22),
                   lift=rng.uniform(0.05, 0.09), bob=rng.uniform(0.02, 0.05),
                   arm_swing=rng.uniform(0.2, 0.5), lean=rng.uniform(0.02, 0.1),
                   turn_step=np.deg2rad(rng.uniform(90, 125)))


@dataclass
class Feet:
    """Planted state of both feet: ankle xy (2, 2) and heading (2,)."""

    xy: np.ndarray
    yaw: np.ndarray

    @classmethod
    def standing(cls, center, yaw, width):
        left = np.array([-np.sin(yaw), np.cos(yaw)])
        return cls(np.stack([center + left * width / 2, center - left * width / 2]), np.array([yaw, yaw], float))

    def center(self):
        return self.xy.mean(0)

    def copy(self):
        return Feet(self.xy.copy(), self.yaw.copy())


@dataclass
class Gait:
    """Per-frame foot trajectories, contacts and derived pelvis path (T frames)."""

    ankles: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))   # (T, 2, 3)
    foot_yaw: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))    # (T, 2)
    contact: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), bool))

    def __len__(self):
        return len(self.ankles)


def turn_steps(cur: Feet, heading: float, target: float, style: Style, end: Feet | None = None) -> list:
    """Footsteps that turn in place from ``heading`` to ``target`` in pairs (the foot on the
    inside of the turn first), each foot turning at most ``style.turn_step`` per swing. With
    ``end`` (exact final spots) the centre drifts there pair by pair, and the last pair lands
    on it: a pivot towards a seat, not a turn followed by shuffling steps. Updates ``cur``."""
    steps = []
    delta = float(wrap(target - heading))
    c0 = cur.center()
    c1 = c0 if end is None else end.center()
    pairs = int(np.ceil(abs(delta) / style.turn_step - 1e-9))
    if end is not None:
        pairs = max(pairs, 1)
    first = 0 if delta > 0 else 1                           # turning left: the left foot leads
    for p in range(1, pairs + 1):
        h = heading + delta * p / pairs
        spot = Feet.standing(c0 + (c1 - c0) * p / pairs, h, style.stance_width)
        if p == pairs and end is not None:
            spot = end
        for f in (first, 1 - first):
            steps.append((f, spot.xy[f].copy(), float(spot.yaw[f])))
            cur.xy[f], cur.yaw[f] = spot.xy[f].copy(), float(spot.yaw[f])
    return steps


def plan_walk(feet: Feet, path: np.ndarray, style: Style, final_yaw: float | None = None,
              final_feet: Feet | None = None):
    """Footsteps ``[(foot, xy, yaw)]`` that walk along ``path`` (P, 2) then turn to ``final_yaw``.

    A walker facing more than 45 degrees away from the path first turns on the spot.
    ``final_feet`` (optional) are exact spots to finish on (e.g. in front of a seat): the walk
    ends in a pivot onto them (``turn_steps``).
    """
    steps = []
    cur = feet.copy()
    path = np.asarray(path, float)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0
    heading = float(np.arctan2(np.sin(cur.yaw).sum(), np.cos(cur.yaw).sum()))
    target = final_feet.yaw.mean() if final_feet is not None else final_yaw
    if length > 0.05:
        n = max(1, int(np.ceil(length / style.step_length)))
        pts = resample_path(path, 8 * n + 1)
        tang = np.gradient(pts, axis=0)
        yaws = np.arctan2(tang[:, 1], tang[:, 0])
        if abs(wrap(yaws[0] - heading)) > np.pi / 4:
            steps += turn_steps(cur, heading, float(yaws[0]), style)
        # the foot that is behind goes first
        fwd = np.array([np.cos(yaws[0]), np.sin(yaws[0])])
        foot = int(np.argmin(cur.xy @ fwd))
        # n strides along the path, then (unless a turn onto exact spots follows, whose first step
        # does it) a closing step that brings the trailing foot alongside
        ends = [8 * k for k in range(1, n + 1)] + ([] if final_feet is not None else [8 * n])
        # walking in onto exact spots, the body turns towards the final heading over the last two
        # strides (0.3 and 0.6 of the way), so the pivot that ends the walk is short
        lead = np.zeros(len(ends))
        if final_feet is not None and target is not None:
            lead[-2:] = [0.3, 0.6][-min(2, len(ends)):]
        for k, i in enumerate(ends):
            y = float(yaws[i] + lead[k] * wrap(target - yaws[i])) if lead[k] else float(yaws[i])
            side = 1.0 if foot == 0 else -1.0
            left = np.array([-np.sin(y), np.cos(y)])
            xy = pts[i] + side * left * style.stance_width / 2
            steps.append((foot, xy, y))
            cur.xy[foot], cur.yaw[foot] = xy, y
            foot = 1 - foot
        heading = float(steps[-1][2])
    if target is not None:
        steps += turn_steps(cur, heading, float(target), style, end=final_feet)
    if final_feet is not None:
        # end exactly on the requested spots (one small adjusting step per foot if needed)
        for f in (0, 1):
            if np.linalg.norm(cur.xy[f] - final_feet.xy[f]) > 1e-3 or abs(wrap(cur.yaw[f] - final_feet.yaw[f])) > 1e-3:
                steps.append((f, final_feet.xy[f].copy(), float(final_feet.yaw[f])))
                cur.xy[f], cur.yaw[f] = final_feet.xy[f].copy(), float(final_feet.yaw[f])
    return steps, cur


def execute_steps(feet: Feet, steps, style: Style) -> Gait:
    """Frame-by-frame foot trajectories for a footstep list (30 fps)."""
    swing_n = max(3, int(round(style.step_time * FPS)))
    ds_n = max(1, int(round(style.double_support * FPS)))
    T = ds_n + len(steps) * (swing_n + ds_n)
    ank = np.zeros((T, 2, 3))
    yaw = np.zeros((T, 2))
    contact = np.ones((T, 2), bool)
    cur = feet.copy()
    t = 0
    for f in (0, 1):
        ank[:, f, :2], ank[:, f, 2], yaw[:, f] = cur.xy[f], ANKLE_HEIGHT, cur.yaw[f]
    t = ds_n
    for f, xy, y in steps:
        a0, y0 = cur.xy[f].copy(), cur.yaw[f]
        dist = np.linalg.norm(xy - a0)
        pivot = abs(wrap(y - y0)) > 0.5
        n = swing_n if dist > 0.25 and not pivot else max(3, int(round(swing_n * 0.7)))  # short steps and pivots are quicker
        u = (np.arange(1, n + 1)) / n
        s = minjerk(u)[:, None]
        seg = slice(t, t + n)
        ank[seg, f, :2] = a0 + s * (xy - a0)
        ank[seg, f, 2] = ANKLE_HEIGHT + min(style.lift, 0.03 + dist * 0.2) * np.sin(np.pi * u)
        yaw[seg, f] = y0 + minjerk(u) * wrap(y - y0)
        contact[seg, f] = False
        contact[t + n - 1, f] = True       # the landing frame is planted
        cur.xy[f], cur.yaw[f] = np.asarray(xy, float), float(y)
        ank[t + n:, f, :2], ank[t + n:, f, 2], yaw[t + n:, f] = cur.xy[f], ANKLE_HEIGHT, cur.yaw[f]
        t += n + ds_n
    return Gait(ank[:t - ds_n + ds_n], yaw[:t], contact[:t])


def pelvis_from_feet(gait: Gait, style: Style):
    """Pelvis xy, height and yaw that follow the feet. Returns (pos (T,3), yaw (T,))."""
    mid = gait.ankles[:, :, :2].mean(1)
    sig = 0.12 * FPS
    xy = gaussian_filter1d(mid, sig, axis=0, mode="nearest")
    fy = gait.foot_yaw
    yaw = np.arctan2(np.sin(fy).sum(1), np.cos(fy).sum(1))
    yaw = np.unwrap(yaw)
    yaw = gaussian_filter1d(yaw, sig, mode="nearest")
    # height: nominal, but never more than both legs can reach (hip above each ankle)
    z_nom = STAND_PELVIS_HEIGHT - style.bob
    lat = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    zmax = np.full(len(xy), z_nom)
    for f, side in ((0, 1.0), (1, -1.0)):
        hip = xy + side * HIP_HALF_WIDTH * lat + HIP_FORWARD * fwd
        dh = np.linalg.norm(hip - gait.ankles[:, f, :2], axis=-1)
        reach = 0.985 * LEG_LENGTH
        zmax = np.minimum(zmax, gait.ankles[:, f, 2] + np.sqrt(np.clip(reach**2 - dh**2, 0.05, None)) + HIP_DROP)
    z = np.minimum(gaussian_filter1d(zmax, 2.0, mode="nearest"), zmax)
    return np.concatenate([xy, z[:, None]], -1), yaw
