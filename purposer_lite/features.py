"""Motion features for the auto-encoder, their normalisation, and the way back to joints.

A motion is what ``data_synth`` stores: root translation ``(B, T, 3)`` and local joint
rotations in 6D ``(B, T, J, 6)`` (joint 0 is the global root orientation). The
auto-encoder sees, per frame, one of two layouts (``VQConfig.root``):

``"heading"`` (the default), ``F = 5 + 6 J = 137`` numbers:

- the root's horizontal *velocity* (metres per frame; zero at frame 0) and its height.
  Velocities instead of positions keep the features translation-invariant; positions
  come back by a cumulative sum, and the loss is taken on those integrated positions,
  so drift is what training fights;
- the pelvis' heading as its cosine and sine, read from the pelvis' left axis
  (:func:`data_synth.frames.heading`, defined standing, seated and lying alike);
- the pelvis' rotation with that heading taken out (its lean, tilt, and lying back), in 6D;
- the other 21 local rotations in 6D.

``"world"`` (checkpoints from before this choice), ``F = 3 + 6 J = 135``: the same root
velocity and height, and the 22 rotations in 6D, the pelvis' in the clip frame.

Why the heading apart: a decoder that is unsure whether a body turns left or right (it is
regressed, and a GPT samples its codebooks independently) averages the two. Averaged as
6D vectors in the clip frame, two forward axes half a turn apart cancel, and what is left
points anywhere, up included: the pelvis flips for a frame. Averaged apart, the heading
can only come out wrong about z, and the lean stays near upright whatever is averaged.

Features are standardised with per-dimension mean and std from the training set
(``Normalizer``); dimensions that never vary get std 1 instead of 0.
"""
from __future__ import annotations

import torch
from torch import nn

from data_synth.checks import check_motion
from data_synth.frames import heading
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix, rot_z
from data_synth.skeleton import NUM_JOINTS, motion_fk

ROOTS = ("heading", "world")
FEATURE_DIMS = {"heading": 5 + 6 * NUM_JOINTS, "world": 3 + 6 * NUM_JOINTS}
FEATURE_DIM = FEATURE_DIMS["heading"]

FRAMES_PER_STEP = 2     # f = T / T': frames per latent step (the paper uses 2, Sec. 3.5); VQConfig.downsample's default


def step_ends(x: torch.Tensor, factor: int = FRAMES_PER_STEP) -> torch.Tensor:
    """The last frame of each latent step, ``(B, T, ...) -> (B, T / factor, ...)``: where a step's body is, for
    the path, the odometry and the targets alike (the causal encoder's step t has read up to that frame)."""
    return x[:, factor - 1::factor]


def _check_root(root_rep: str):
    if root_rep not in ROOTS:
        raise ValueError(f"the root's features must be one of {', '.join(ROOTS)}, got {root_rep!r}")


def motion_to_features(root: torch.Tensor, rot6d: torch.Tensor, root_rep: str = "heading") -> torch.Tensor:
    """``(B, T, 3), (B, T, J, 6) -> (B, T, F)`` raw (unnormalised) features (module docstring)."""
    _check_root(root_rep)
    root, rot6d = check_motion(root, rot6d, batched=True)
    vel = torch.zeros_like(root[..., :2])
    vel[:, 1:] = root[:, 1:, :2] - root[:, :-1, :2]                 # (B, T, 2)
    if root_rep == "world":
        return torch.cat([vel, root[..., 2:], rot6d.flatten(-2)], dim=-1)
    h = heading(rot6d[:, :, 0])                                       # (B, T)
    lean = matrix_to_rot6d(rot_z(-h) @ rot6d_to_matrix(rot6d[:, :, 0]))
    return torch.cat([vel, root[..., 2:], torch.cos(h)[..., None], torch.sin(h)[..., None], lean,
                      rot6d[:, :, 1:].flatten(-2)], dim=-1)


def features_to_motion(feat: torch.Tensor, start_xy: torch.Tensor | None = None, root_rep: str = "heading"):
    """Inverse of :func:`motion_to_features`: ``(B, T, F) -> root (B, T, 3), rot6d (B, T, J, 6)``.

    The horizontal root position is the cumulative sum of the velocities, from
    ``start_xy`` ``(B, 2)`` (default: the origin, as in canonical clips); the heading
    (``"heading"``) the angle of its cosine and sine (their length does not matter).
    """
    _check_root(root_rep)
    if feat.shape[-1] != FEATURE_DIMS[root_rep]:
        raise ValueError(f"features must have {FEATURE_DIMS[root_rep]} channels ({root_rep!r} root), got {feat.shape[-1]}")
    xy = torch.cumsum(feat[..., :2], dim=-2)
    if start_xy is not None:
        xy = xy + start_xy[:, None]
    root = torch.cat([xy, feat[..., 2:3]], dim=-1)
    if root_rep == "world":
        return root, feat[..., 3:].unflatten(-1, (NUM_JOINTS, 6))
    h = torch.atan2(feat[..., 4], feat[..., 3])
    pelvis = matrix_to_rot6d(rot_z(h) @ rot6d_to_matrix(feat[..., 5:11]))
    return root, torch.cat([pelvis[..., None, :], feat[..., 11:].unflatten(-1, (NUM_JOINTS - 1, 6))], dim=-2)


def motion_joints(root: torch.Tensor, rot6d: torch.Tensor) -> torch.Tensor:
    """Joint positions ``(B, T, J, 3)`` by forward kinematics (6D is projected to rotations)."""
    return motion_fk(root, rot6d)[0]


class Normalizer(nn.Module):
    """Per-dimension standardisation, stored as buffers so it travels in checkpoints."""

    def __init__(self, dim: int = FEATURE_DIM):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, feats: torch.Tensor) -> "Normalizer":
        flat = feats.reshape(-1, feats.shape[-1])
        self.mean.copy_(flat.mean(0))
        std = flat.std(0)
        self.std.copy_(torch.where(std < 1e-4, torch.ones_like(std), std))
        return self

    def forward(self, x):
        return (x - self.mean) / self.std

    def inverse(self, x):
        return x * self.std + self.mean
