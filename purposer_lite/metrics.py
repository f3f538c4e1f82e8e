"""The paper's evaluation metrics (Sec. 4.1), on our capsule body.

All functions take torch tensors, batch-first, and validate their input:

- ``apd``: average pairwise distance of K samples with the same inputs: per frame, the sum
  of pairwise L2 distances divided by K(K-1), averaged over frames (and cases);
- ``noncollision``: fraction of body-surface points outside furniture and walls, per frame [62];
- ``contact``: whether the minimum body-to-scene signed distance is below a threshold
  (0.02 m, HUMANISE; 0.01 m for PROX tables) [52];
- ``path_error``: XY distance between the root and the conditioning path at each latent step;
- ``target_error``: mean per-joint distance between the final frame and the target pose;
- ``nll``: negative log-likelihood of indices under per-book logits (nats per index);
- ``frechet_distance``: the Frechet distance between two feature sets (Gaussian fit, scipy's
  matrix square root) [20]; ``pose_prior.fd_static`` applies it to per-frame pose features
  from our VPoser stand-in (FD_static);
- ``foot_skate``: mean horizontal speed of foot joints near the floor (no contact labels
  needed, so it applies to generated motion); ``data_synth.stats.foot_skate`` is the
  labelled ground-truth version;
- ``motion_quality``: how a motion moves (foot speed at contact frames, jerk, pelvis turning speed,
  glitch frames), and ``beside_data``: those figures as ratios to the data's own on the same clips.
"""
from __future__ import annotations

import torch

from data_synth.locomotion import FPS

from .features import FRAMES_PER_STEP, step_ends


def _finite(name, x):
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf values")


def apd(samples) -> float:
    """Average pairwise distance (metres) of point sets: ``(K, T, P, 3)`` for one case, or
    ``(cases, K, T, P, 3)``, or a list of per-case ``(K, T, P, 3)`` tensors (same K each).
    Each pose is flattened to one vector of ``3 P`` numbers."""
    if isinstance(samples, (list, tuple)):
        if not samples:
            raise ValueError("APD of an empty list of cases")
        shapes = {tuple(s.shape) for s in samples}
        if len(shapes) > 1:
            raise ValueError(f"APD cases must have the same number of samples and shape, got {sorted(shapes)}")
        samples = torch.stack(list(samples))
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
    """Per-frame fraction of body points outside the scene's solids. ``points (T, P, 3) -> (T,)``.

    ``scene_sdf`` maps ``(..., 3)`` points to signed distances (negative inside), or is a
    ``Scene``: then furniture *and walls* count (``Scene.solid``: a point beyond the room's
    rectangle is in a wall), so a motion that walks out of the room collides.
    """
    _check_points(points)
    if hasattr(scene_sdf, "solid"):
        return (~scene_sdf.solid(points)).float().mean(-1)
    return (scene_sdf(points) > 0).float().mean(-1)


def min_distance(scene_sdf, points: torch.Tensor, object_ids=None) -> torch.Tensor:
    """Per-frame minimum body-to-scene signed distance. ``(T, P, 3) -> (T,)``; a room without furniture
    (or ``object_ids`` that name none) has no surface to be near: a clear error, not an infinite distance."""
    _check_points(points)
    if hasattr(scene_sdf, "objects") and not (scene_sdf.objects if object_ids is None else list(object_ids)):
        raise ValueError("min_distance needs a scene with at least one object (this one has none, or object_ids "
                         "is empty): the distance to furniture is not defined without furniture")
    sd = scene_sdf.sdf(points, object_ids) if hasattr(scene_sdf, "sdf") else scene_sdf(points)
    return sd.min(-1).values


def _check_points(points):
    if not isinstance(points, torch.Tensor) or points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"body points must be a tensor (T, P, 3), got {tuple(getattr(points, 'shape', ()))}")
    if points.shape[0] == 0 or points.shape[1] == 0:
        raise ValueError(f"body points must hold at least one frame and one point, got {tuple(points.shape)}")
    _finite("body points", points)


CONTACT_M = 0.02          # HUMANISE's contact threshold (Sec. 4.1 [52]); PROX tables use 0.01


def contact(scene_sdf, points: torch.Tensor, threshold: float = CONTACT_M, object_ids=None) -> torch.Tensor:
    """Per-frame contact: minimum signed distance below ``threshold``. ``(T, P, 3) -> (T,) bool``."""
    return min_distance(scene_sdf, points, object_ids) < threshold


def path_error(root: torch.Tensor, path: torch.Tensor, factor: int = FRAMES_PER_STEP) -> torch.Tensor:
    """Mean XY distance (m) between the root at the end of each latent step and the path.

    ``root (B, T, 3)``, ``path (B, T', 2)`` -> ``(B,)``.
    """
    if root.shape[1] != path.shape[1] * factor:
        raise ValueError(f"{root.shape[1]} frames do not match a path of {path.shape[1]} steps x {factor}")
    if path.shape[1] == 0:
        raise ValueError("path_error needs at least one latent step, got a path of 0 steps (and 0 frames)")
    _finite("root", root), _finite("path", path)
    return (step_ends(root, factor)[..., :2] - path).norm(dim=-1).mean(-1)


def target_error(joints: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean per-joint distance (m) of the final frame to the target pose. ``(B, T, J, 3), (B, J, 3) -> (B,)``."""
    if target.shape != joints[:, -1].shape:
        raise ValueError(f"target pose must be {tuple(joints[:, -1].shape)}, got {tuple(target.shape)}")
    _finite("joints", joints), _finite("target", target)
    return (joints[:, -1] - target).norm(dim=-1).mean(-1)


def nll(logits: torch.Tensor, idx: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Mean negative log-likelihood (nats per index) of ``idx (B, T, G)`` under per-book
    ``logits (B, T, G, K)``; ``mask (B, T)`` keeps only some steps (e.g. after an observed past)."""
    if logits.dim() != 4 or logits.shape[:3] != idx.shape:
        raise ValueError(f"logits (B, T, G, K) must match indices (B, T, G): got {tuple(logits.shape)} "
                         f"and {tuple(idx.shape)}")
    _finite("logits", logits)
    K = logits.shape[-1]
    if idx.numel() and (idx.min() < 0 or idx.max() >= K):
        raise ValueError(f"indices must be in [0, {K}), got range [{int(idx.min())}, {int(idx.max())}]")
    ce = torch.nn.functional.cross_entropy(logits.flatten(0, 2).float(), idx.flatten(), reduction="none").view(idx.shape)
    if mask is not None:
        if mask.shape != idx.shape[:2]:
            raise ValueError(f"mask must be (B, T) = {tuple(idx.shape[:2])}, got {tuple(mask.shape)}")
        ce = ce[mask]
    if ce.numel() == 0:
        raise ValueError("NLL of an empty set of indices")
    return float(ce.mean())


def frechet_distance(a: torch.Tensor, b: torch.Tensor) -> float:
    """Frechet distance between Gaussians fitted to feature sets ``a (N, D)`` and ``b (M, D)``:
    ``|mu_a - mu_b|^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2))``, the FID formula [20]."""
    import numpy as np
    from scipy import linalg

    a, b = torch.as_tensor(a), torch.as_tensor(b)
    if a.dim() != 2 or b.dim() != 2:
        raise ValueError(f"feature sets must be (N, D), got {tuple(a.shape)} and {tuple(b.shape)}")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"feature sets have different widths: {a.shape[1]} and {b.shape[1]}")
    if len(a) < 2 or len(b) < 2:
        raise ValueError(f"a Frechet distance needs at least 2 samples per set, got {len(a)} and {len(b)}")
    _finite("features a", a), _finite("features b", b)
    x, y = a.double().numpy(), b.double().numpy()
    mu1, mu2 = x.mean(0), y.mean(0)
    s1, s2 = np.atleast_2d(np.cov(x, rowvar=False)), np.atleast_2d(np.cov(y, rowvar=False))
    covmean = linalg.sqrtm(s1 @ s2)
    if not np.isfinite(covmean).all():                       # singular product: regularise, as FID code does
        eps = 1e-6 * np.eye(len(s1))
        covmean = linalg.sqrtm((s1 + eps) @ (s2 + eps))
    covmean = np.real(covmean)
    return float(max(((mu1 - mu2) ** 2).sum() + np.trace(s1 + s2 - 2 * covmean), 0.0))


FOOT_HEIGHTS = (0.09, 0.04)     # ankle, toe (m): 1 cm above their height when standing; lower counts as planted


def foot_skate(joints: torch.Tensor, fps: int = FPS, heights=FOOT_HEIGHTS) -> float:
    """Mean horizontal speed (m/s) of the ankle and toe joints over consecutive frames in which
    the joint stays low (ankle below ``heights[0]``, toe below ``heights[1]`` m: a centimetre
    above their heights when standing, 0.08 and 0.03 m). A planted foot should not slide. ``joints (B, T, J, 3)``;
    returns 0 when no foot is ever that low."""
    from data_synth.stats import FOOT_JOINTS

    if joints.dim() != 4 or joints.shape[-1] != 3 or joints.shape[1] < 2:
        raise ValueError(f"joints must be (B, T >= 2, J, 3), got {tuple(joints.shape)}")
    _finite("joints", joints)
    ids = [j for pair in FOOT_JOINTS for j in pair]             # ankle, toe, ankle, toe
    limit = torch.tensor([heights[0], heights[1]] * 2)
    f = joints[:, :, ids]                                        # (B, T, 4, 3)
    low = (f[:, 1:, :, 2] < limit) & (f[:, :-1, :, 2] < limit)
    v = (f[:, 1:, :, :2] - f[:, :-1, :, :2]).norm(dim=-1) * fps
    return float(v[low].mean()) if low.any() else 0.0


def jerk(joints: torch.Tensor) -> float:
    """Mean size (m / frame^3) of the third difference of joint positions over time, ``joints (B, T >= 4, J, 3)``:
    how far a motion is from moving at constant acceleration, frame by frame (jitter shows here first)."""
    if joints.dim() != 4 or joints.shape[-1] != 3 or joints.shape[1] < 4:
        raise ValueError(f"jerk needs joints (B, T >= 4, J, 3), got {tuple(joints.shape)}")
    d3 = joints[:, 3:] - 3 * joints[:, 2:-1] + 3 * joints[:, 1:-2] - joints[:, :-3]
    return float(d3.norm(dim=-1).mean())


def heading_changes_deg(rot6d_root: torch.Tensor) -> torch.Tensor:
    """Per-frame change (degrees, >= 0) of the pelvis heading, ``(B, T, 6) -> (B, T-1)``; the heading is read
    from the pelvis' left axis (``data_synth.frames.heading``), defined standing, seated and lying alike."""
    import math

    from data_synth.frames import heading

    h = heading(rot6d_root)
    d = h[:, 1:] - h[:, :-1]
    return torch.rad2deg(torch.remainder(d + math.pi, 2 * math.pi) - math.pi).abs()


def contact_foot_speed(joints: torch.Tensor, foot_contact: torch.Tensor, fps: int = FPS) -> float:
    """Mean horizontal speed (m/s) of each foot's ankle and toe over consecutive frames in which that foot is
    labelled planted (``foot_contact (B, T, 2)`` bool, left / right). 0 when no foot is ever planted."""
    from data_synth.stats import foot_skate as labelled

    if foot_contact.shape != (*joints.shape[:2], 2):
        raise ValueError(f"foot_contact must be (B, T, 2) = {(*joints.shape[:2], 2)}, got {tuple(foot_contact.shape)}")
    return labelled(joints, foot_contact.bool(), fps)[0]


def foot_speeds(joints: torch.Tensor, fps: int = FPS) -> torch.Tensor:
    """Each ankle's horizontal speed (m/s) from one frame to the next, ``(B, T, J, 3) -> (B, T-1, 2)`` (left,
    right): the trace a plot of foot plants draws."""
    from data_synth.stats import FOOT_JOINTS

    a = joints[..., [FOOT_JOINTS[0][0], FOOT_JOINTS[1][0]], :2]
    return (a[:, 1:] - a[:, :-1]).norm(dim=-1) * fps


def frame_jumps(joints: torch.Tensor) -> torch.Tensor:
    """Every frame's largest joint displacement from the frame before (m), ``(B, T, J, 3) -> (B, T-1)``."""
    return (joints[:, 1:] - joints[:, :-1]).norm(dim=-1).max(-1).values


GLITCH_FACTOR = 3.0     # a frame whose largest joint jump is over this many times the data's p99 jump is a glitch


def motion_quality(root, rot6d, foot_contact=None, jump_p99: float | None = None, fps: int = FPS) -> dict:
    """How a motion moves: ``root (B, T, 3)`` and ``rot6d (B, T, J, 6)`` (or one motion, ``(T, 3)``,
    ``(T, J, 6)``), T >= 4.

    - ``foot_skate``: mean horizontal speed (m/s) of the feet while low (the height rule of
      :func:`foot_skate`: no labels needed);
    - ``foot_skate_at_contacts``: the same speed at the frames ``foot_contact (B, T, 2)`` labels planted
      (only when labels are given: for a reconstruction or a sample, the data's own labels);
    - ``jerk``: :func:`jerk`;
    - ``heading_p99_deg``: the 99th percentile of the pelvis' heading change per frame (degrees);
    - ``frame_jump_max_m`` and, given the data's 99th-percentile frame jump ``jump_p99`` (m),
      ``glitch_frames``: frames whose largest joint jump exceeds ``GLITCH_FACTOR * jump_p99``, and
      ``frame_jump_ratio_max``: the largest jump over ``jump_p99``.
    """
    from data_synth.checks import check_motion

    one = torch.as_tensor(root).dim() == 2
    if one:
        root, rot6d = torch.as_tensor(root)[None], torch.as_tensor(rot6d)[None]
        if foot_contact is not None:
            foot_contact = torch.as_tensor(foot_contact)[None]
    root, rot6d = check_motion(root, rot6d, batched=True)
    if root.shape[1] < 4:
        raise ValueError(f"motion_quality needs at least 4 frames (jerk is a third difference), got {root.shape[1]}")
    if jump_p99 is not None and not (isinstance(jump_p99, (int, float)) and 0 < jump_p99 < float("inf")):
        raise ValueError(f"jump_p99 must be a positive number of metres, got {jump_p99!r}")
    from .features import motion_joints

    joints = motion_joints(root, rot6d)
    out = dict(foot_skate=foot_skate(joints, fps))
    if foot_contact is not None:
        out["foot_skate_at_contacts"] = contact_foot_speed(joints, torch.as_tensor(foot_contact), fps)
    out["jerk"] = jerk(joints)
    out["heading_p99_deg"] = float(torch.quantile(heading_changes_deg(rot6d[:, :, 0]).flatten().double(), 0.99))
    jumps = frame_jumps(joints)
    out["frame_jump_max_m"] = float(jumps.max())
    if jump_p99 is not None:
        out["glitch_frames"] = int((jumps > GLITCH_FACTOR * jump_p99).sum())
        out["frame_jump_ratio_max"] = float(jumps.max()) / jump_p99
    return out


def data_jump_p99(joints: torch.Tensor, every: int = 7) -> float:
    """The 99th percentile (m) of per-joint frame-to-frame jumps in ``joints (B, T, J, 3)`` (every
    ``every``-th value, for speed): the scale against which glitches are counted."""
    return float(torch.quantile((joints[:, 1:] - joints[:, :-1]).norm(dim=-1).flatten()[::every].double(), 0.99))


def beside_data(model: dict, data: dict, floor: float = 1e-3) -> dict:
    """``model``'s :func:`motion_quality` figures with the data's on the same clips (``data_*``) and, for
    jerk and heading (whose data values are not ~0), their ratios (``jerk_ratio``, ``heading_ratio``: 1 moves
    as the data does). The foot speeds are not divided: the data's planted feet do not move at all."""
    out = dict(model)
    for k, v in data.items():
        out[f"data_{k}"] = v
    for k, name in (("jerk", "jerk_ratio"), ("heading_p99_deg", "heading_ratio")):
        if k in model and k in data and data[k] > floor:
            out[name] = model[k] / data[k]
    return out
