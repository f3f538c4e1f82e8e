"""Rotation helpers, batched over any leading dimensions, in torch.

Conventions (used everywhere in the project):
- rotation matrices act on column vectors: ``v_world = R @ v_local``;
- axis-angle is a 3-vector whose direction is the axis and whose norm is the
  angle in radians;
- the 6D representation (Zhou et al., "On the Continuity of Rotation
  Representations", CVPR 2019) is the first two *columns* of the matrix,
  concatenated: ``(R[:, 0], R[:, 1])``. Gram-Schmidt recovers the matrix.
"""
from __future__ import annotations

import torch

__all__ = [
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "matrix_to_rot6d",
    "rot6d_to_matrix",
    "rot_x",
    "rot_y",
    "rot_z",
    "slerp",
]


def _check_last(x: torch.Tensor, shape: tuple, name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[x.dim() - len(shape):]) != shape or x.dim() < len(shape):
        raise ValueError(f"{name} must have trailing shape {shape}, got {tuple(x.shape)}")


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. ``(..., 3) -> (..., 3, 3)``."""
    _check_last(aa, (3,), "axis-angle")
    angle = aa.norm(dim=-1, keepdim=True)  # (..., 1)
    # small-angle safe: use the Taylor series of sin(x)/x and (1-cos x)/x^2
    small = angle < 1e-6
    safe = torch.where(small, torch.ones_like(angle), angle)
    a = torch.where(small, 1 - angle**2 / 6, torch.sin(safe) / safe)[..., None]
    b = torch.where(small, 0.5 - angle**2 / 24, (1 - torch.cos(safe)) / safe**2)[..., None]
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*aa.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(K.shape)
    return eye + a * K + b * (K @ K)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`axis_angle_to_matrix` (angles in [0, pi]). ``(..., 3, 3) -> (..., 3)``."""
    _check_last(R, (3, 3), "rotation matrix")
    # go through the quaternion: numerically stable for every angle, including pi
    q = _matrix_to_quat(R)  # (..., 4) as (w, x, y, z), w >= 0
    w, v = q[..., :1], q[..., 1:]
    sin_half = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, w)
    small = sin_half < 1e-8
    scale = torch.where(small, 2.0 / w.clamp_min(1e-8), angle / sin_half.clamp_min(1e-12))
    return v * scale


def _matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    m = R
    t = torch.stack(
        [
            1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        dim=-1,
    )  # 4 * (w^2, x^2, y^2, z^2)
    # candidate quaternions, each computed from the largest component (Shepperd's method)
    cands = torch.stack(
        [
            torch.stack([t[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], t[..., 1], m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], t[..., 2], m[..., 2, 1] + m[..., 1, 2]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2], t[..., 3]], -1),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4)
    best = t.argmax(dim=-1)  # (...)
    q = torch.gather(cands, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """First two columns of R. ``(..., 3, 3) -> (..., 6)``."""
    _check_last(R, (3, 3), "rotation matrix")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Gram-Schmidt on the two stored columns. ``(..., 6) -> (..., 3, 3)``.

    Any 6-vector with two non-parallel halves maps to a valid rotation, which is
    why networks can regress it freely.
    """
    _check_last(d6, (6,), "6D rotation")
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 * torch.rsqrt((a1 * a1).sum(-1, keepdim=True).clamp_min(1e-12))
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 * torch.rsqrt((a2 * a2).sum(-1, keepdim=True).clamp_min(1e-12))
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def _elementary(angle: torch.Tensor, i: int, j: int) -> torch.Tensor:
    angle = torch.as_tensor(angle, dtype=torch.get_default_dtype()) if not isinstance(angle, torch.Tensor) else angle
    c, s = torch.cos(angle), torch.sin(angle)
    R = torch.zeros(*angle.shape, 3, 3, dtype=angle.dtype, device=angle.device)
    k = 3 - i - j
    R[..., k, k] = 1
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def rot_x(angle) -> torch.Tensor:
    """Rotation about +x by ``angle`` (radians), batched: ``(...) -> (..., 3, 3)``."""
    return _elementary(angle, 1, 2)


def rot_y(angle) -> torch.Tensor:
    """Rotation about +y by ``angle`` (radians)."""
    return _elementary(angle, 2, 0)


def rot_z(angle) -> torch.Tensor:
    """Rotation about +z (yaw, the world's up axis) by ``angle`` (radians)."""
    return _elementary(angle, 0, 1)


def slerp(R0: torch.Tensor, R1: torch.Tensor, w) -> torch.Tensor:
    """Rotations along the shortest arc from ``R0`` to ``R1`` (``(..., 3, 3)`` each) at fractions ``w``:
    ``R0 exp(w log(R0^T R1))``. ``w`` is a number or a tensor that broadcasts against ``R0``'s leading
    dimensions. Unlike an average of matrices or 6D vectors, every result is a rotation on the way, even
    between rotations half a turn apart."""
    _check_last(R0, (3, 3), "R0"), _check_last(R1, (3, 3), "R1")
    rel = matrix_to_axis_angle(R0.transpose(-1, -2) @ R1)                       # (..., 3)
    w = torch.as_tensor(w, dtype=rel.dtype, device=rel.device)
    return R0 @ axis_angle_to_matrix(w[..., None] * rel)
