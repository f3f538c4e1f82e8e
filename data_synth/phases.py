"""The phases that actions are made of, as per-frame pose targets.

Walking (from a gait), holding, blending between two poses, and the two
static interaction poses: seated on a seat and lying on a bed. The seated and
lying poses are *settled*: lowered or raised until the body surface is
``CONTACT_GAP`` above the target object, so ground truth touches without
penetrating.
"""
from __future__ import annotations

import numpy as np
import torch

from . import posing
from .body_surface import surface_points
from .locomotion import FPS, Feet, Gait, Style, minjerk, pelvis_from_feet
from .posing import PoseTargets, ry, rz
from .rotations import slerp
from .scene import Scene
from .skeleton import ANKLE_HEIGHT, JOINT_INDEX as JI, REST_OFFSETS, SHIN, THIGH

CONTACT_GAP = 0.004     # the body rests this far above a seat or mattress (m)
_OFF = REST_OFFSETS.double().numpy()


def _lying_heel_drop() -> float:
    """How far (m) a body lying on its back has its ankles below its hip joints, along the body's forward
    axis, so that the legs slope down onto the mattress and the heels rest level with the back (both in the
    rest pose's surface). Without it the legs lie in line with the hip joints, which sit ``HIP_FORWARD``
    in front of the pelvis joint, and float above the mattress: only the trunk touches it."""
    from .body_surface import CAPSULES, SURFACE_CAPSULE
    from .skeleton import rest_joints

    j = rest_joints().float()
    pts = surface_points(j, torch.eye(3).expand(len(j), 3, 3))
    names = [c.name for c in CAPSULES]
    of = lambda *caps: torch.isin(SURFACE_CAPSULE, torch.tensor([names.index(c) for c in caps]))
    back = float(pts[of("hips", "lower_back", "belly", "chest", "upper_chest"), 0].min())
    heel = float(pts[of("left_foot"), 0].min() - j[JI["left_ankle"], 0])       # the heel's back, from the ankle
    return float(j[JI["left_hip"], 0]) - (back - heel)


LIE_HEEL_DROP = _lying_heel_drop()


# ---------------------------------------------------------------------------------------------
# targets for each phase


def arm_walk(gait: Gait, yaw, style: Style):
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    lead = ((gait.ankles[:, 0, :2] - gait.ankles[:, 1, :2]) * fwd).sum(-1) / max(style.step_length, 1e-3)
    swing = style.arm_swing * np.clip(lead, -1.2, 1.2)
    return np.stack([-swing, swing], -1)   # left arm forward when the right foot leads


def walk_targets(gait: Gait, style: Style, rng) -> PoseTargets:
    pos, yaw = pelvis_from_feet(gait, style)
    T = len(gait)
    speed = np.r_[0, np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)] * FPS
    lean = style.lean * np.clip(speed / 1.2, 0, 1)
    fwd3 = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(T)], -1)
    arm_down = np.full((T, 2), rng.uniform(1.4, 1.5))
    return PoseTargets(
        root_pos=pos, root_rot=rz(yaw) @ ry(lean), ankles=gait.ankles.copy(),
        foot_rot=rz(gait.foot_yaw), knee_pole=np.repeat(fwd3[:, None], 2, 1),
        spine=np.stack([lean * 0.5, np.zeros(T), -0.5 * arm_walk(gait, yaw, style)[:, 0] * 0.3], -1),
        arm_swing=arm_walk(gait, yaw, style), arm_down=arm_down,
        elbow=np.full((T, 2), 0.25) + 0.3 * np.abs(arm_walk(gait, yaw, style)),
        head_pitch=np.zeros(T),
    )


def cat(parts) -> PoseTargets:
    return PoseTargets(*[np.concatenate([getattr(p, f) for p in parts], 0) for f in PoseTargets.__dataclass_fields__])


def take(t: PoseTargets, idx) -> PoseTargets:
    return PoseTargets(*[getattr(t, f)[idx] for f in PoseTargets.__dataclass_fields__])


def hold(t: PoseTargets, n: int, at: int = -1) -> PoseTargets:
    return take(t, np.full(n, at if at >= 0 else len(t.root_pos) + at))


def blend(a: PoseTargets, b: PoseTargets, n: int, curves=None) -> PoseTargets:
    """n frames from single-frame targets a to b (min-jerk), ``curves`` overriding per field."""
    u = minjerk(np.arange(1, n + 1) / n)
    curves = curves or {}
    out = {}
    for f in PoseTargets.__dataclass_fields__:
        x0, x1 = getattr(a, f)[-1], getattr(b, f)[0]
        w = curves.get(f, u).reshape((n,) + (1,) * np.ndim(x0))
        out[f] = x0 + w * (x1 - x0)
    # rotations: interpolate properly (yaw-pitch blend through slerp)
    for f in ("root_rot", "foot_rot"):
        out[f] = _slerp(getattr(a, f)[-1], getattr(b, f)[0], curves.get(f, u))
    return PoseTargets(**out)


def _slerp(R0, R1, w):
    """Slerp between rotation matrices (…,3,3) for weights w (n,), numpy in and out."""
    R0t = torch.tensor(R0)
    return slerp(R0t, torch.tensor(R1), torch.tensor(w).reshape((-1,) + (1,) * (R0t.dim() - 2))).numpy()


# ---------------------------------------------------------------------------------------------
# seated and lying poses


def seated(scene: Scene, obj, along: float, rng, lean=None, vary: bool = True) -> tuple[PoseTargets, bool]:
    """Single-frame seated targets on ``obj`` at offset ``along`` (m) across the seat width.

    ``vary``: draw the sitter's way of sitting (how deep on the seat, a turn of up to 10 degrees
    on it, each knee's splay, each foot's turn): the feet before sitting land where these put them,
    so foot placement differs clip to clip. A draw that would put a foot into the item (a bed's
    or couch's base reaches the floor) is drawn again smaller, and at last not varied."""
    lean = rng.uniform(-0.02, 0.12) if lean is None else lean
    for scale in ((1.0, 0.5, 0.0) if vary else (0.0,)):
        depth, turn = rng.uniform(-0.02, 0.05) * scale, rng.uniform(-0.17, 0.17) * scale
        splay = rng.uniform(0.0, 0.14, 2) * scale if scale else np.full(2, rng.uniform(0.0, 0.06))
        toe = rng.uniform(-0.3, 0.3, 2) * scale
        t, on_floor = _seated(scene, obj, along, lean, depth, turn, splay, toe)
        if scale == 0.0 or min_sdf(scene, t, [obj.id]) > 0.0:
            return t, on_floor


def _seated(scene, obj, along, lean, depth, turn, splay, toe):
    c, fwd, side, surf = obj.surface_world("seat")
    front = surf.cx + surf.depth / 2
    back = surf.cx - surf.depth / 2
    x_local = max(back + 0.17, front + 0.11 - THIGH)
    x_local = min(x_local + depth, front - 0.12) if depth else x_local
    p = obj.to_world(np.array([x_local, surf.cy + along, 0.0]))
    yaw = obj.yaw + turn
    root_rot = rz(yaw) @ ry(lean)
    z = surf.top + 0.2
    for it in range(4):
        pos = np.array([p[0], p[1], z])
        ankles, poles = [], []
        feet_on_floor = True
        for k, (s, sign) in enumerate((("left", 1), ("right", -1))):
            hip = pos + root_rot @ _OFF[JI[f"{s}_hip"]]
            kd = rz(yaw + sign * splay[k]) @ np.array([1.0, 0, 0])
            knee = hip + THIGH * kd
            h = knee[2] - ANKLE_HEIGHT
            if h < SHIN:
                phi = np.arccos(h / SHIN)
                ankle = knee + SHIN * np.array([np.sin(phi) * kd[0], np.sin(phi) * kd[1], -np.cos(phi)])
            else:
                ankle, feet_on_floor = knee - np.array([0, 0, SHIN]), False
            ankles.append(ankle)
            poles.append(kd)
        t = PoseTargets(
            root_pos=pos[None], root_rot=root_rot[None], ankles=np.array(ankles)[None],
            foot_rot=rz(yaw + np.array([splay[0], -splay[1]]) + toe)[None], knee_pole=np.array(poles)[None],
            spine=np.array([[0.05, 0.0, 0.0]]), arm_swing=np.array([[0.55, 0.55]]),
            arm_down=np.array([[1.2, 1.2]]), elbow=np.array([[1.0, 1.0]]), head_pitch=np.array([0.0]),
        )
        dz = CONTACT_GAP - min_sdf(scene, t, [obj.id]) if it < 3 else 0.0
        if abs(dz) < 2e-4:
            break
        z += dz
    return t, feet_on_floor


def lying(scene: Scene, obj, along: float, head: int, rng, depth: float = 0.0, turn: float = 0.0) -> PoseTargets:
    """Single-frame targets lying on the back on ``obj``'s bed surface, the pelvis ``along`` (m)
    from its centre towards +y of the item and ``depth`` (m) towards its front, the body turned
    ``turn`` (rad) about the vertical from the bed's long axis, the head towards ``head`` (+1: +y)."""
    c, fwd, side, surf = obj.surface_world("bed")
    p = obj.to_world(np.array([surf.cx + depth, surf.cy + along, 0.0]))
    a = rz(turn)[:2, :2] @ (head * side)                # unit 2D, towards the head end
    R = np.zeros((3, 3))
    R[:, 0] = (0, 0, 1)                                 # body forward -> up (lying on the back)
    R[:, 2] = (a[0], a[1], 0)                           # body up -> towards the head end
    R[:, 1] = np.cross(R[:, 2], R[:, 0])
    z = surf.top + 0.2
    arm = 1.5 + rng.uniform(-0.03, 0.03)
    for it in range(6):
        pos = np.array([p[0], p[1], z])
        ankles = []
        leg = R @ np.array([-LIE_HEEL_DROP, 0, -np.sqrt(((THIGH + SHIN) * 0.995) ** 2 - LIE_HEEL_DROP**2)])
        for s in ("left", "right"):
            ankles.append(pos + R @ _OFF[JI[f"{s}_hip"]] + leg)
        t = PoseTargets(
            root_pos=pos[None], root_rot=R[None], ankles=np.array(ankles)[None],
            foot_rot=np.stack([R, R])[None], knee_pole=np.stack([R[:, 0], R[:, 0]])[None],
            spine=np.array([[0.0, 0.0, 0.0]]), arm_swing=np.array([[0.0, 0.0]]),
            arm_down=np.array([[arm, arm]]), elbow=np.array([[0.1, 0.1]]),
            head_pitch=np.array([0.2]),
        )
        dz = CONTACT_GAP - min_sdf(scene, t, [obj.id]) if it < 5 else 0.0
        if abs(dz) < 2e-4:
            break
        z += dz
    return t


def min_sdf(scene: Scene, t: PoseTargets, ids=None) -> float:
    posed = posing.pose(t)
    return float(scene.sdf(surface_points(posed["joints"], posed["grot"]), ids).min())


def feet_of(t: PoseTargets) -> Feet:
    yaw = np.arctan2(t.foot_rot[-1, :, 1, 0], t.foot_rot[-1, :, 0, 0])
    return Feet(t.ankles[-1, :, :2].copy(), yaw)


def lift_clear(scene: Scene, t: PoseTargets, ids=None, gap: float = CONTACT_GAP) -> PoseTargets:
    """Raise frames rigidly (root and ankles) where a body point would come closer than ``gap``
    to the furniture ``ids`` (default: all)."""
    posed = posing.pose(t)
    d = scene.sdf(surface_points(posed["joints"], posed["grot"]), ids).min(dim=-1).values.numpy()
    lift = np.clip(gap - d, 0, None)
    for _ in range(3):
        if lift.max() <= 1e-4:
            break
        t.root_pos = t.root_pos.copy()
        t.root_pos[:, 2] += lift
        t.ankles = t.ankles.copy()
        t.ankles[:, :, 2] += lift[:, None]
        posed = posing.pose(t)
        d = scene.sdf(surface_points(posed["joints"], posed["grot"]), ids).min(dim=-1).values.numpy()
        lift = np.clip(gap - d, 0, None)
    return t
