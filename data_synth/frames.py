"""Frames and angles, in one place: rotation about z, headings, angle wrapping, and the room <-> clip
frame maps of the data contract (DESIGN.md).

A clip's canonical frame is ``(x0, y0, yaw0)``: its first-frame pelvis is above the origin and faces +x.
``world_to_clip`` takes room coordinates into it, ``clip_to_world`` back; ``motion_to_clip`` does the
same for a whole motion (root positions and the pelvis rotation).
"""
from __future__ import annotations

import numpy as np
import torch

from .rotations import matrix_to_rot6d, rot6d_to_matrix, rot_z


def wrap(a):
    """Angles into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def rotate_xy(xy: np.ndarray, yaw) -> np.ndarray:
    """Rotate 2D vectors ``(..., 2)`` about z by ``yaw`` (a number, or one angle per vector)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def forward_yaw(rot6d_root) -> float:
    """Yaw of the pelvis' forward (+x) axis: the 6D vector starts with the first column of R."""
    return float(np.arctan2(float(rot6d_root[1]), float(rot6d_root[0])))


def heading(rot6d_root: torch.Tensor) -> torch.Tensor:
    """Yaw of a body from its pelvis' left axis, ``(..., 6) -> (...)``: well defined standing,
    seated and lying on the back alike (the forward axis points up when lying)."""
    left = rot6d_to_matrix(rot6d_root)[..., :, 1]
    return torch.atan2(-left[..., 0], left[..., 1])


def world_to_clip(p: np.ndarray, frame) -> np.ndarray:
    """Points ``(..., 2 or 3)`` from the room into a clip's canonical frame ``(x0, y0, yaw0)``."""
    p = np.array(p, dtype=np.float64, copy=True)
    p[..., :2] = rotate_xy(p[..., :2] - np.asarray(frame[:2]), -float(frame[2]))
    return p


def clip_to_world(p, frame):
    """Inverse of :func:`world_to_clip`; accepts numpy or torch ``(..., 2 or 3)``."""
    is_t = isinstance(p, torch.Tensor)
    a = p.detach().cpu().double().numpy() if is_t else np.array(p, dtype=np.float64, copy=True)
    a[..., :2] = rotate_xy(a[..., :2], float(frame[2])) + np.asarray(frame[:2], float)
    return torch.tensor(a, dtype=p.dtype) if is_t else a


def frame_of(root: torch.Tensor, rot6d: torch.Tensor) -> tuple:
    """The canonical frame ``(x0, y0, yaw0)`` of a clip starting with these frames (its first one)."""
    return float(root[0, 0]), float(root[0, 1]), forward_yaw(rot6d[0, 0])


def motion_to_clip(root, rot6d, frame, inverse: bool = False):
    """Motion ``root (..., 3)``, ``rot6d (..., J, 6)`` from the room into a clip frame (``inverse``: back)."""
    r = (clip_to_world if inverse else world_to_clip)(root.numpy(), frame)
    q = rot6d.clone()
    turn = rot_z(torch.tensor(frame[2] if inverse else -frame[2], dtype=torch.float32))
    q[..., 0, :] = matrix_to_rot6d(turn @ rot6d_to_matrix(q[..., 0, :]))
    return torch.tensor(r, dtype=torch.float32), q


def boxes_to_clip(centers: torch.Tensor, yaws: torch.Tensor, frame):
    """Box centres ``(M, 3)`` and yaws ``(M,)`` from the room into a clip frame (torch, differentiable)."""
    x0, y0, yaw0 = (float(v) for v in frame)
    cs, sn = torch.cos(torch.tensor(-yaw0)), torch.sin(torch.tensor(-yaw0))
    dx, dy = centers[:, 0] - x0, centers[:, 1] - y0
    return torch.stack([cs * dx - sn * dy, sn * dx + cs * dy, centers[:, 2]], -1), yaws - yaw0
