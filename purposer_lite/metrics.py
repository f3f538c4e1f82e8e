"""The paper's evaluation metrics (Sec. 4.1), on our capsule body.

All functions take torch tensors, batch-first, and validate their input:

- ``apd``: average pairwise distance of K samples with the same inputs: per frame, the sum
  of pairwise L2 distances divided by K(K-1), averaged over frames (and cases);
- ``noncollision``: fraction of body-surface points with signed distance > 0, per frame [62];
- ``contact``: whether the minimum body-to-scene signed distance is below a threshold
  (0.02 m, HUMANISE; 0.01 m for PROX tables) [52];
- ``path_error``: XY distance between the root and the conditioning path at each latent step;
- ``target_error``: mean per-joint distance between the final frame and the target pose;
- ``foot_skate``: in ``data_synth.stats``.
"""
from __future__ import annotations

import torch


def _finite(name, x):
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf values")


def apd(samples: torch.Tensor) -> float:
    """Average pairwise distance (metres) of point sets: ``(K, T, P, 3)`` for one case, or
    ``(cases, K, T, P, 3)``. Each pose is flattened to one vector of ``3 P`` numbers."""
    if samples.dim() == 4:
        samples = samples[None]
    if samples.dim() != 5 or samples.shape[-1] != 3:
        raise ValueError(f"samples must be (K, T, P, 3) or (cases, K, T, P, 3), got {tuple(samples.shape)}")
    cases, K, T, P, _ = samples.shape
    if K < 2:
        raise ValueError(f"APD needs at least K=2 samples per case, got K={K}")
    if cases == 0 or T == 0 or P == 0:
        raise ValueError(f"APD of an empty set (shape {tuple(samples.shape)})")
    _finite("samples", samples)
    x = samples.flatten(3).permute(0, 2, 1, 3)                   # (cases, T, K, 3P)
    d = torch.cdist(x, x)                                        # (cases, T, K, K); the diagonal is 0
    return float((d.sum((-1, -2)) / (K * (K - 1))).mean())


def noncollision(scene_sdf, points: torch.Tensor) -> torch.Tensor:
    """Per-frame fraction of body points outside the furniture. ``points (T, P, 3) -> (T,)``.

    ``scene_sdf`` maps ``(..., 3)`` points to signed distances (negative inside), or is a
    ``Scene`` (its fast ``inside`` test is used).
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"body points must be (T, P, 3), got {tuple(points.shape)}")
    _finite("body points", points)
    if hasattr(scene_sdf, "inside"):
        return (~scene_sdf.inside(points)).float().mean(-1)
    return (scene_sdf(points) > 0).float().mean(-1)


def min_distance(scene_sdf, points: torch.Tensor, object_ids=None) -> torch.Tensor:
    """Per-frame minimum body-to-scene signed distance. ``(T, P, 3) -> (T,)``."""
    _finite("body points", points)
    sd = scene_sdf.sdf(points, object_ids) if hasattr(scene_sdf, "sdf") else scene_sdf(points)
    return sd.min(-1).values


def contact(scene_sdf, points: torch.Tensor, threshold: float = 0.02, object_ids=None) -> torch.Tensor:
    """Per-frame contact: minimum signed distance below ``threshold``. ``(T, P, 3) -> (T,) bool``."""
    return min_distance(scene_sdf, points, object_ids) < threshold


def path_error(root: torch.Tensor, path: torch.Tensor, factor: int = 2) -> torch.Tensor:
    """Mean XY distance (m) between the root at the end of each latent step and the path.

    ``root (B, T, 3)``, ``path (B, T', 2)`` -> ``(B,)``.
    """
    if root.shape[1] != path.shape[1] * factor:
        raise ValueError(f"{root.shape[1]} frames do not match a path of {path.shape[1]} steps x {factor}")
    _finite("root", root), _finite("path", path)
    return (root[:, factor - 1::factor, :2] - path).norm(dim=-1).mean(-1)


def target_error(joints: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean per-joint distance (m) of the final frame to the target pose. ``(B, T, J, 3), (B, J, 3) -> (B,)``."""
    if target.shape != joints[:, -1].shape:
        raise ValueError(f"target pose must be {tuple(joints[:, -1].shape)}, got {tuple(target.shape)}")
    _finite("joints", joints), _finite("target", target)
    return (joints[:, -1] - target).norm(dim=-1).mean(-1)
