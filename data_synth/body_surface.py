"""The body surface used for physics metrics: a capsule per bone, a fixed set
of surface points on the capsules, and a named marker subset.

Simplification: the paper measures collision and contact on the SMPL mesh and
APD on 61 mesh markers (Sec. 4.1). We have no SMPL, so the body is a union of
capsules fixed to the skeleton's joint frames; every point is a deterministic
function of the pose, so the metrics stay differentiable and reproducible.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .skeleton import JOINT_INDEX, REST_OFFSETS


@dataclass(frozen=True)
class Capsule:
    name: str
    joint: str            # the joint whose frame carries the capsule
    a: tuple              # segment start, in that joint's frame (metres)
    b: tuple              # segment end
    radius: float


def _bone(name, parent, child, radius):
    """A capsule along the bone parent->child, carried by the parent's frame."""
    return Capsule(name, parent, (0.0, 0.0, 0.0), tuple(REST_OFFSETS[JOINT_INDEX[child]].tolist()), radius)


CAPSULES: tuple[Capsule, ...] = (
    Capsule("hips", "pelvis", (0.0, 0.075, -0.07), (0.0, -0.075, -0.07), 0.105),
    _bone("lower_back", "pelvis", "spine1", 0.105),
    _bone("belly", "spine1", "spine2", 0.11),
    _bone("chest", "spine2", "spine3", 0.12),
    Capsule("upper_chest", "spine3", (0.0, 0.0, -0.07), (0.0, 0.0, -0.03), 0.11),   # up to the shoulders
    _bone("neck", "spine3", "neck", 0.05),                                          # up to the skull's base
    Capsule("head", "neck", (0.03, 0.0, 0.04), (0.03, 0.0, 0.05), 0.085),            # top 0.045 m above the crown
    _bone("left_thigh", "left_hip", "left_knee", 0.075),
    _bone("right_thigh", "right_hip", "right_knee", 0.075),
    _bone("left_shin", "left_knee", "left_ankle", 0.055),
    _bone("right_shin", "right_knee", "right_ankle", 0.055),
    Capsule("left_foot", "left_ankle", (-0.05, 0.0, -0.05), (0.15, 0.0, -0.05), 0.03),
    Capsule("right_foot", "right_ankle", (-0.05, 0.0, -0.05), (0.15, 0.0, -0.05), 0.03),
    _bone("left_clavicle", "left_collar", "left_shoulder", 0.05),
    _bone("right_clavicle", "right_collar", "right_shoulder", 0.05),
    _bone("left_upper_arm", "left_shoulder", "left_elbow", 0.05),
    _bone("right_upper_arm", "right_shoulder", "right_elbow", 0.05),
    _bone("left_forearm", "left_elbow", "left_wrist", 0.04),
    _bone("right_forearm", "right_elbow", "right_wrist", 0.04),
    Capsule("left_hand", "left_wrist", (0.0, 0.02, 0.0), (0.0, 0.09, 0.0), 0.035),
    Capsule("right_hand", "right_wrist", (0.0, -0.02, 0.0), (0.0, -0.09, 0.0), 0.035),
)

_RING_FRACTIONS = (0.0, 0.5, 1.0)
_RING_ANGLES = 8


def _perpendicular_basis(axis: torch.Tensor):
    helper = torch.tensor([1.0, 0.0, 0.0]) if abs(float(axis[0])) < 0.9 else torch.tensor([0.0, 1.0, 0.0])
    u = torch.linalg.cross(axis, helper)
    u = u / u.norm()
    v = torch.linalg.cross(axis, u)
    return u, v


def _build_surface():
    joint_ids, local_pts, names, owner = [], [], [], []
    for ci, cap in enumerate(CAPSULES):
        a, b = torch.tensor(cap.a), torch.tensor(cap.b)
        axis = b - a
        length = float(axis.norm())
        axis = axis / length if length > 1e-9 else torch.tensor([0.0, 0.0, 1.0])
        u, v = _perpendicular_basis(axis)
        pts = []
        for f in _RING_FRACTIONS:
            c = a + f * (b - a)
            for k in range(_RING_ANGLES):
                th = 2 * math.pi * k / _RING_ANGLES
                pts.append(c + cap.radius * (math.cos(th) * u + math.sin(th) * v))
        pts.append(a - cap.radius * axis)  # the two hemisphere tips
        pts.append(b + cap.radius * axis)
        for k, p in enumerate(pts):
            joint_ids.append(JOINT_INDEX[cap.joint])
            local_pts.append(p)
            owner.append(ci)
            names.append(f"{cap.name}_{k}")
    return torch.tensor(joint_ids), torch.stack(local_pts).float(), tuple(names), torch.tensor(owner)


SURFACE_JOINT, SURFACE_LOCAL, SURFACE_NAMES, SURFACE_CAPSULE = _build_surface()
NUM_SURFACE_POINTS = len(SURFACE_NAMES)

# The marker set (61 markers in the paper, after [21]; we use 3 per capsule:
# mid-ring points a third of a turn apart, plus the head top, 64 in all).
_POINTS_PER_CAPSULE = len(_RING_FRACTIONS) * _RING_ANGLES + 2


def _marker_ids():
    ids, names = [], []
    for ci, cap in enumerate(CAPSULES):
        base = ci * _POINTS_PER_CAPSULE + _RING_ANGLES  # the middle ring
        for k, tag in ((0, "a"), (3, "b"), (5, "c")):
            ids.append(base + k)
            names.append(f"{cap.name}_{tag}")
    head = [c.name for c in CAPSULES].index("head")
    ids.append(head * _POINTS_PER_CAPSULE + _POINTS_PER_CAPSULE - 1)
    names.append("head_top")
    return torch.tensor(ids), tuple(names)


MARKER_IDS, MARKER_NAMES = _marker_ids()
NUM_MARKERS = len(MARKER_NAMES)


def _place(local: torch.Tensor, joint_ids: torch.Tensor, joints: torch.Tensor, rotations: torch.Tensor):
    R = rotations[..., joint_ids, :, :]          # (..., P, 3, 3)
    p = joints[..., joint_ids, :]                # (..., P, 3)
    return p + (R @ local.to(joints).unsqueeze(-1)).squeeze(-1)


def surface_points(joints: torch.Tensor, global_rotations: torch.Tensor) -> torch.Tensor:
    """Body surface points from a posed skeleton.

    Args: joints ``(..., J, 3)`` and global rotations ``(..., J, 3, 3)``, as
    returned by :func:`~data_synth.skeleton.forward_kinematics`.
    Returns: ``(..., P, 3)`` with ``P = NUM_SURFACE_POINTS``.
    """
    return _place(SURFACE_LOCAL, SURFACE_JOINT, joints, global_rotations)


def markers(joints: torch.Tensor, global_rotations: torch.Tensor) -> torch.Tensor:
    """The named marker set, ``(..., NUM_MARKERS, 3)`` (names in :data:`MARKER_NAMES`)."""
    return _place(SURFACE_LOCAL[MARKER_IDS], SURFACE_JOINT[MARKER_IDS], joints, global_rotations)
