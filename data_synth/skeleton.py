"""The 22-joint body: names in SMPL order, parents derived from named chains,
rest offsets in metres, and one batched forward-kinematics function.

Simplification (said plainly): this is not SMPL. It is an SMPL-*ordered* stick
figure with hand-set bone lengths, in our world frame (x forward, y left, z up;
the rest pose faces +x in a T-pose). Standing, the pelvis joint is 0.98 m above
the floor, the head joint (the crown) 1.48 m and the top of the body surface
1.52 m: a short, long-legged adult.

Proportions: the legs are hand-set; the trunk, neck, head, shoulders, arms and
the hip joints' place are those of the CMU motion-capture skeleton (subject 131
in ``../shared/mocap``; a second CMU subject has nearly the same lengths),
scaled so that its legs are as long as ours. Bone directions are kept when a
BVH is retargeted onto this body and bone lengths become ours
(``purposer_lite/mocap/retarget.py``), so a body shaped like the capture's
loses little in the move: far less than with our earlier, taller trunk
(shoulders 0.43 m above the pelvis against CMU's 0.31; ``bench mocap`` gives the
retarget error, docs/results). The body
surface used by the physics metrics is a set of capsules on these bones
(``body_surface.py``), standing in for the SMPL mesh of the paper.
"""
from __future__ import annotations

import torch

# SMPL's first 22 joints, in SMPL order.
JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee",
    "spine2", "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot",
    "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {n: i for i, n in enumerate(JOINT_NAMES)}

# Kinematic chains, each listed from its root outwards (the HumanML3D idea, with names).
CHAINS: tuple[tuple[str, ...], ...] = (
    ("pelvis", "spine1", "spine2", "spine3", "neck", "head"),
    ("pelvis", "left_hip", "left_knee", "left_ankle", "left_foot"),
    ("pelvis", "right_hip", "right_knee", "right_ankle", "right_foot"),
    ("spine3", "left_collar", "left_shoulder", "left_elbow", "left_wrist"),
    ("spine3", "right_collar", "right_shoulder", "right_elbow", "right_wrist"),
)


def _parents_from_chains() -> tuple[int, ...]:
    parents = [None] * NUM_JOINTS
    parents[0] = -1
    for chain in CHAINS:
        for a, b in zip(chain[:-1], chain[1:]):
            ib = JOINT_INDEX[b]
            if parents[ib] not in (None, JOINT_INDEX[a]):
                raise AssertionError(f"joint {b} has two parents in CHAINS")
            parents[ib] = JOINT_INDEX[a]
    missing = [JOINT_NAMES[i] for i, p in enumerate(parents) if p is None]
    if missing:
        raise AssertionError(f"joints not reached by CHAINS: {missing}")
    for i, p in enumerate(parents):
        if p >= i:  # SMPL order is topological; FK relies on it
            raise AssertionError(f"parent of {JOINT_NAMES[i]} comes after it")
    return tuple(parents)


PARENTS: tuple[int, ...] = _parents_from_chains()

# Body proportions (metres). Named so that motion code and tests can use them.
HIP_DROP = 0.093     # hip joints below the pelvis joint
HIP_HALF_WIDTH = 0.07
HIP_FORWARD = 0.04   # hip joints ahead of the pelvis joint (CMU's layout)
THIGH = 0.40         # hip -> knee
SHIN = 0.41          # knee -> ankle
ANKLE_HEIGHT = 0.08  # ankle joint above the sole
FOOT_FORWARD = 0.13  # ankle -> foot (toe base), forward
UPPER_ARM = 0.24
FOREARM = 0.19
LEG_LENGTH = THIGH + SHIN
STAND_PELVIS_HEIGHT = HIP_DROP + LEG_LENGTH + ANKLE_HEIGHT  # 0.983 m, legs straight

# Offset of each joint from its parent in the parent's frame, rest pose (T-pose, facing +x).
_OFFSETS = {
    "pelvis": (0.0, 0.0, 0.0),
    "left_hip": (HIP_FORWARD, HIP_HALF_WIDTH, -HIP_DROP),
    "right_hip": (HIP_FORWARD, -HIP_HALF_WIDTH, -HIP_DROP),
    "spine1": (-0.01, 0.0, 0.11),
    "left_knee": (0.0, 0.0, -THIGH),
    "right_knee": (0.0, 0.0, -THIGH),
    "spine2": (0.0, 0.0, 0.115),
    "left_ankle": (0.0, 0.0, -SHIN),
    "right_ankle": (0.0, 0.0, -SHIN),
    "spine3": (0.01, 0.0, 0.09),      # the base of the neck, at the shoulders' height
    "left_foot": (FOOT_FORWARD, 0.0, -0.05),
    "right_foot": (FOOT_FORWARD, 0.0, -0.05),
    "neck": (0.0, 0.0, 0.09),         # the base of the skull
    "left_collar": (0.0, 0.07, -0.005),
    "right_collar": (0.0, -0.07, -0.005),
    "head": (0.02, 0.0, 0.09),         # the crown
    "left_shoulder": (0.0, 0.10, -0.005),
    "right_shoulder": (0.0, -0.10, -0.005),
    "left_elbow": (0.0, UPPER_ARM, 0.0),
    "right_elbow": (0.0, -UPPER_ARM, 0.0),
    "left_wrist": (0.0, FOREARM, 0.0),
    "right_wrist": (0.0, -FOREARM, 0.0),
}
REST_OFFSETS = torch.tensor([_OFFSETS[n] for n in JOINT_NAMES], dtype=torch.float32)  # (J, 3)


def forward_kinematics(
    rotations: torch.Tensor, root_translation: torch.Tensor, offsets: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose the skeleton. A pure function: no hidden state.

    Args:
        rotations: ``(..., J, 3, 3)`` local joint rotations (joint 0: the global
            root orientation; joint j: relative to its parent's frame).
        root_translation: ``(..., 3)`` world position of the pelvis joint.
        offsets: ``(J, 3)`` rest offsets; defaults to :data:`REST_OFFSETS`.

    Returns:
        joints ``(..., J, 3)`` world positions and ``(..., J, 3, 3)`` global rotations.
    """
    if rotations.shape[-3:] != (NUM_JOINTS, 3, 3):
        raise ValueError(f"rotations must end in ({NUM_JOINTS}, 3, 3), got {tuple(rotations.shape)}")
    if root_translation.shape[-1:] != (3,) or root_translation.shape[:-1] != rotations.shape[:-3]:
        raise ValueError(
            f"root_translation must be {tuple(rotations.shape[:-3]) + (3,)}, got {tuple(root_translation.shape)}"
        )
    off = (REST_OFFSETS if offsets is None else offsets).to(rotations)
    glob_R = [rotations[..., 0, :, :]]
    glob_p = [root_translation]
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        Rp = glob_R[p]
        glob_p.append(glob_p[p] + (Rp @ off[j].unsqueeze(-1)).squeeze(-1))
        glob_R.append(Rp @ rotations[..., j, :, :])
    return torch.stack(glob_p, dim=-2), torch.stack(glob_R, dim=-3)


def motion_fk(root: torch.Tensor, rot6d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward kinematics of a motion as the data stores it: root ``(..., 3)`` and local rotations in 6D
    ``(..., J, 6)`` (projected to rotation matrices) -> joints ``(..., J, 3)`` and global rotations
    ``(..., J, 3, 3)``. The one place a 6D motion becomes joints."""
    from .rotations import rot6d_to_matrix

    return forward_kinematics(rot6d_to_matrix(rot6d), root)


def rest_joints() -> torch.Tensor:
    """Joint positions of the T-pose with the pelvis at the origin, ``(J, 3)``."""
    eye = torch.eye(3).expand(NUM_JOINTS, 3, 3)
    return forward_kinematics(eye, torch.zeros(3))[0]
