"""Motion features for the auto-encoder, their normalisation, and the way back to joints.

A motion is what ``data_synth`` stores: root translation ``(B, T, 3)`` and local joint
rotations in 6D ``(B, T, J, 6)`` (joint 0 is the global root orientation). The
auto-encoder sees, per frame, ``F = 3 + 6 J = 135`` numbers:

- the root's horizontal *velocity* (metres per frame; zero at frame 0) and its height.
  Velocities instead of positions keep the features translation-invariant; positions
  come back by a cumulative sum, and the loss is taken on those integrated positions,
  so drift is what training fights;
- the 22 rotations in 6D.

Features are standardised with per-dimension mean and std from the training set
(``Normalizer``); dimensions that never vary get std 1 instead of 0.
"""
from __future__ import annotations

import torch
from torch import nn

from data_synth.checks import check_motion
from data_synth.rotations import rot6d_to_matrix
from data_synth.skeleton import NUM_JOINTS, forward_kinematics

FEATURE_DIM = 3 + 6 * NUM_JOINTS

FRAMES_PER_STEP = 2     # f = T / T': frames per latent step (the paper uses 2, Sec. 3.5); VQConfig.downsample's default


def motion_to_features(root: torch.Tensor, rot6d: torch.Tensor) -> torch.Tensor:
    """``(B, T, 3), (B, T, J, 6) -> (B, T, F)`` raw (unnormalised) features."""
    root, rot6d = check_motion(root, rot6d, batched=True)
    vel = torch.zeros_like(root[..., :2])
    vel[:, 1:] = root[:, 1:, :2] - root[:, :-1, :2]                 # (B, T, 2)
    return torch.cat([vel, root[..., 2:], rot6d.flatten(-2)], dim=-1)


def features_to_motion(feat: torch.Tensor, start_xy: torch.Tensor | None = None):
    """Inverse of :func:`motion_to_features`: ``(B, T, F) -> root (B, T, 3), rot6d (B, T, J, 6)``.

    The horizontal root position is the cumulative sum of the velocities, from
    ``start_xy`` ``(B, 2)`` (default: the origin, as in canonical clips).
    """
    if feat.shape[-1] != FEATURE_DIM:
        raise ValueError(f"features must have {FEATURE_DIM} channels, got {feat.shape[-1]}")
    xy = torch.cumsum(feat[..., :2], dim=-2)
    if start_xy is not None:
        xy = xy + start_xy[:, None]
    root = torch.cat([xy, feat[..., 2:3]], dim=-1)
    rot6d = feat[..., 3:].unflatten(-1, (NUM_JOINTS, 6))
    return root, rot6d


def motion_joints(root: torch.Tensor, rot6d: torch.Tensor) -> torch.Tensor:
    """Joint positions ``(B, T, J, 3)`` by forward kinematics (6D is projected to rotations)."""
    return forward_kinematics(rot6d_to_matrix(rot6d), root)[0]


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
