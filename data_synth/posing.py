"""Turn a few procedural targets into a full skeleton pose, per frame.

Motion synthesis (``locomotion.py``, ``actions.py``) decides *where* things go:
the pelvis position and orientation, the ankle positions and foot headings,
the spine lean and the arm swing. This module turns those into the 22 local
joint rotations with analytic two-bone leg IK, then runs forward kinematics.
All arrays are numpy, batch-first over frames T.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .skeleton import JOINT_INDEX as JI, NUM_JOINTS, REST_OFFSETS, SHIN, THIGH, forward_kinematics

_OFF = REST_OFFSETS.double().numpy()


def rz(a):
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1
    return R


def ry(a):
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2], R[..., 1, 1] = c, s, -s, c, 1
    return R


def rx(a):
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2], R[..., 0, 0] = c, -s, s, c, 1
    return R


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True).clip(1e-9)


def _frame_from_bone(bone_dir, normal):
    """Global rotation whose -z column is ``bone_dir`` and y column the leg-plane ``normal``."""
    z = -_unit(bone_dir)
    y = _unit(normal - (normal * z).sum(-1, keepdims=True) * z)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


@dataclass
class PoseTargets:
    """Per-frame targets, T frames.

    root_pos (T,3), root_rot (T,3,3): the pelvis joint.
    ankles (T,2,3): left/right ankle positions; foot_rot (T,2,3,3): global foot orientation.
    knee_pole (T,2,3): the direction the knees point to (usually forward).
    spine (T,3): pitch (lean forward +), roll, twist spread over the three spine joints.
    arm_swing (T,2): shoulder swing forward (radians), left/right; arm_down (T,2): abduction
    from the T-pose down (radians, ~1.4 = arms at the sides); elbow (T,2): elbow flexion.
    head_pitch (T,): extra neck/head pitch.
    """

    root_pos: np.ndarray
    root_rot: np.ndarray
    ankles: np.ndarray
    foot_rot: np.ndarray
    knee_pole: np.ndarray
    spine: np.ndarray
    arm_swing: np.ndarray
    arm_down: np.ndarray
    elbow: np.ndarray
    head_pitch: np.ndarray


def leg_ik(hip, ankle, pole):
    """Two-bone IK. hip, ankle, pole: (T, 3). Returns (thigh_rot, shin_rot, reach_error)."""
    d = ankle - hip
    dist = np.linalg.norm(d, axis=-1)
    reach = np.clip(dist, abs(THIGH - SHIN) + 1e-4, THIGH + SHIN - 1e-6)
    dh = _unit(d)
    cos_a = (THIGH**2 + reach**2 - SHIN**2) / (2 * THIGH * reach)
    alpha = np.arccos(np.clip(cos_a, -1, 1))[..., None]
    p = pole - (pole * dh).sum(-1, keepdims=True) * dh
    p = _unit(p)
    knee = hip + THIGH * (np.cos(alpha) * dh + np.sin(alpha) * p)
    ankle_reached = knee + SHIN * _unit(hip + reach[..., None] * dh - knee)
    normal = np.cross(p, dh)   # the leg plane's normal: the knee's hinge axis (points left)
    thigh = _frame_from_bone(knee - hip, normal)
    shin = _frame_from_bone(ankle_reached - knee, normal)
    return thigh, shin, dist - reach


def local_rotations(t: PoseTargets) -> tuple[np.ndarray, np.ndarray]:
    """Assemble local rotations ``(T, J, 3, 3)``; also returns the IK reach error ``(T, 2)``."""
    T = t.root_pos.shape[0]
    L = np.tile(np.eye(3), (T, NUM_JOINTS, 1, 1))
    L[:, 0] = t.root_rot
    errs = []
    for side, s in ((0, "left"), (1, "right")):
        hip = t.root_pos + np.einsum("tij,j->ti", t.root_rot, _OFF[JI[f"{s}_hip"]])
        thigh, shin, err = leg_ik(hip, t.ankles[:, side], t.knee_pole[:, side])
        errs.append(err)
        L[:, JI[f"{s}_hip"]] = np.swapaxes(t.root_rot, -1, -2) @ thigh
        L[:, JI[f"{s}_knee"]] = np.swapaxes(thigh, -1, -2) @ shin
        L[:, JI[f"{s}_ankle"]] = np.swapaxes(shin, -1, -2) @ t.foot_rot[:, side]
    pitch, roll, twist = t.spine[:, 0] / 3, t.spine[:, 1] / 3, t.spine[:, 2] / 3
    for j in ("spine1", "spine2", "spine3"):
        L[:, JI[j]] = rz(twist) @ ry(pitch) @ rx(roll)
    # keep the gaze roughly level: the neck joint (the skull's base) undoes most of the spine pitch;
    # the head joint is the crown, an end, so its rotation stays the identity
    L[:, JI["neck"]] = ry(-0.8 * t.spine[:, 0] + t.head_pitch)
    for side, s, sign in ((0, "left", 1.0), (1, "right", -1.0)):
        # arms: from the T-pose, down towards the sides, then swung forward/back
        L[:, JI[f"{s}_shoulder"]] = ry(-t.arm_swing[:, side]) @ rx(-sign * t.arm_down[:, side])
        L[:, JI[f"{s}_elbow"]] = rz(-sign * t.elbow[:, side])
    return L, np.stack(errs, -1)


def pose(t: PoseTargets):
    """Run IK + FK. Returns ``dict(rot (T,J,3,3) local, joints (T,J,3), grot (T,J,3,3), reach_err (T,2))``."""
    L, err = local_rotations(t)
    Lt = torch.tensor(L, dtype=torch.float32)
    joints, grot = forward_kinematics(Lt, torch.tensor(t.root_pos, dtype=torch.float32))
    return dict(rot=L, joints=joints, grot=grot, reach_err=err)
