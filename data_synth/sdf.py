"""Exact signed distance to the furniture (negative inside), in torch.

Sign convention (fixed project-wide, see DESIGN.md pitfalls): **negative inside
furniture, positive outside**, like PSI; a body point with sdf > 0 does not
collide. Note that trimesh's ``proximity.signed_distance`` uses the opposite
sign (positive inside); the tests compare against ``-trimesh``.

Furniture is a union of yaw-rotated boxes. Outside all boxes the distance is
the min over boxes of the exact box distance. Inside, we return minus the
distance to the nearest box face, which is exactly what a distance-to-triangles
query on the item's box mesh gives (internal faces where parts touch count as
surface, as in trimesh).
"""
from __future__ import annotations

import torch


def box_sdf(points: torch.Tensor, centers: torch.Tensor, halves: torch.Tensor, yaws: torch.Tensor) -> torch.Tensor:
    """Signed distance of each point to each box.

    Args:
        points: ``(..., 3)``; centers, halves: ``(M, 3)``; yaws: ``(M,)`` rotation about z.
    Returns:
        ``(..., M)`` exact signed distances (negative inside).
    """
    c, s = torch.cos(yaws), torch.sin(yaws)              # (M,)
    # each axis on its own (no (..., M, 3) stack): the dataset build calls this thousands of times
    dx = points[..., 0, None] - centers[:, 0]           # (..., M)
    dy = points[..., 1, None] - centers[:, 1]
    # rotate into each box frame, R(-yaw) @ d, and fold onto the positive octant
    qx = (c * dx + s * dy).abs_() - halves[:, 0]
    qy = (c * dy - s * dx).abs_() - halves[:, 1]
    qz = (points[..., 2, None] - centers[:, 2]).abs_() - halves[:, 2]
    outside = (qx.clamp_min(0).square() + qy.clamp_min(0).square() + qz.clamp_min(0).square()).sqrt()
    inside = torch.maximum(torch.maximum(qx, qy), qz).clamp_max(0)
    return outside + inside


def union_sdf(per_box: torch.Tensor) -> torch.Tensor:
    """Combine ``(..., M)`` per-box distances into the furniture's ``(...)`` signed distance."""
    if per_box.shape[-1] == 0:
        return torch.full(per_box.shape[:-1], float("inf"), dtype=per_box.dtype, device=per_box.device)
    inside = (per_box < 0).any(dim=-1)
    nearest = per_box.abs().min(dim=-1).values
    return torch.where(inside, -nearest, per_box.min(dim=-1).values)
