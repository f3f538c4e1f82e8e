"""Stage 1 (Sec. 3.1): the discrete motion auto-encoder, E -> Q -> D, trained without any context.

- The encoder is **causal**: latent step t depends only on frames up to the end of its
  window, ``p_1 .. p_{(t+1) f}`` with ``f = T / T'`` (the paper's "z_t is a function of
  p_1..p_{floor(t T / T')}"). Every convolution pads on the left only, and the
  downsampling convolution's window is exactly the f frames of its step. That is what
  lets Stage 2 condition on observed past motion (Eq. 5) by encoding it.
- Product quantization (``quantizer.py``) turns each step into G indices.
- The decoder sees the whole latent sequence (it need not be causal) and returns the
  motion features of ``features.py``.

Simplification: PoseGPT's encoder and decoder are transformers trained on BABEL; ours
are small 1D conv nets, so that a CPU trains one in a couple of minutes.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from data_synth.checks import check_motion, check_sizes

from .features import FEATURE_DIM, FRAMES_PER_STEP, Normalizer, features_to_motion, motion_to_features
from .quantizer import ProductQuantizer


@dataclass(frozen=True)
class VQConfig:
    width: int = 128         # C, channels of the conv nets
    blocks: int = 2          # residual blocks at each rate, in encoder and decoder
    groups: int = 8          # G codebooks
    codes: int = 128         # K codes *per book*
    code_dim: int = 8        # D numbers per book and step
    downsample: int = FRAMES_PER_STEP   # f = T / T' (the paper uses 2, Sec. 3.5)
    beta: float = 0.25       # weight of the commitment term (VQ-VAE's value)

    def __post_init__(self):
        check_sizes("VQConfig", 1, width=self.width, groups=self.groups, code_dim=self.code_dim, downsample=self.downsample)
        check_sizes("VQConfig", 0, blocks=self.blocks)
        check_sizes("VQConfig", 2, codes=self.codes)
        if not (isinstance(self.beta, (int, float)) and self.beta >= 0 and self.beta == self.beta):
            raise ValueError(f"VQConfig.beta must be a number >= 0, got {self.beta!r}")

    @classmethod
    def tiny(cls) -> "VQConfig":
        return cls()

    def to_dict(self):
        return asdict(self)


class CausalConv(nn.Conv1d):
    """Conv1d that pads on the left only: output t sees inputs <= t (times the stride)."""

    def __init__(self, c_in, c_out, kernel, stride=1, dilation=1):
        super().__init__(c_in, c_out, kernel, stride=stride, dilation=dilation)
        self.left = (kernel - 1) * dilation if stride == 1 else 0

    def forward(self, x):                       # (B, C, T)
        return super().forward(F.pad(x, (self.left, 0)))


class ResBlock(nn.Module):
    def __init__(self, c, dilation, causal: bool):
        super().__init__()
        conv = (lambda: CausalConv(c, c, 3, dilation=dilation)) if causal else \
            (lambda: nn.Conv1d(c, c, 3, padding=dilation, dilation=dilation))
        self.c1, self.c2 = conv(), nn.Conv1d(c, c, 1)

    def forward(self, x):
        return x + self.c2(F.gelu(self.c1(F.gelu(x))))


class CausalEncoder(nn.Module):
    def __init__(self, cfg: VQConfig):
        super().__init__()
        C = cfg.width
        self.inp = nn.Conv1d(FEATURE_DIM, C, 1)
        self.pre = nn.Sequential(*[ResBlock(C, 2 ** i, causal=True) for i in range(cfg.blocks)])
        # kernel == stride == f: latent step t reads exactly frames [t f, (t+1) f)
        self.down = CausalConv(C, C, cfg.downsample, stride=cfg.downsample)
        self.post = nn.Sequential(*[ResBlock(C, 2 ** i, causal=True) for i in range(cfg.blocks)])
        self.out = nn.Conv1d(C, cfg.groups * cfg.code_dim, 1)

    def forward(self, x):                       # x: (B, T, F) -> (B, T', G*D)
        h = self.pre(self.inp(x.transpose(1, 2)))
        h = self.post(self.down(h))
        return self.out(F.gelu(h)).transpose(1, 2)


class Decoder(nn.Module):
    def __init__(self, cfg: VQConfig):
        super().__init__()
        C = cfg.width
        self.inp = nn.Conv1d(cfg.groups * cfg.code_dim, C, 1)
        self.pre = nn.Sequential(*[ResBlock(C, 2 ** i, causal=False) for i in range(cfg.blocks)])
        self.up = nn.ConvTranspose1d(C, C, cfg.downsample, stride=cfg.downsample)
        self.post = nn.Sequential(*[ResBlock(C, 2 ** i, causal=False) for i in range(cfg.blocks + 1)])
        self.out = nn.Conv1d(C, FEATURE_DIM, 1)

    def forward(self, z):                       # z: (B, T', G*D) -> (B, T, F)
        h = self.pre(self.inp(z.transpose(1, 2)))
        h = self.post(self.up(h))
        return self.out(F.gelu(h)).transpose(1, 2)


class MotionVQ(nn.Module):
    """The auto-encoder. Works on motions ``root (B, T, 3)``, ``rot6d (B, T, J, 6)``."""

    def __init__(self, cfg: VQConfig = VQConfig()):
        super().__init__()
        self.cfg = cfg
        self.normalizer = Normalizer()
        self.encoder = CausalEncoder(cfg)
        self.quantizer = ProductQuantizer(cfg.groups, cfg.codes, cfg.code_dim, beta=cfg.beta)
        self.decoder = Decoder(cfg)

    # --- features ---------------------------------------------------------------------------
    def features(self, root, rot6d):
        """Normalised features ``(B, T, F)`` of a motion, with input checks."""
        root, rot6d = check_motion(root, rot6d, batched=True)
        dev = self.quantizer.codebooks.device               # inputs follow the model (CPU tensors, CUDA model)
        root, rot6d = root.to(dev), rot6d.to(dev)
        f = self.cfg.downsample
        if root.shape[1] < f or root.shape[1] % f:
            raise ValueError(f"clips must have a multiple of {f} frames (one latent step = {f} frames), "
                             f"got {root.shape[1]}")
        return self.normalizer(motion_to_features(root, rot6d))

    def _check_features(self, x):
        if x.dim() != 3 or x.shape[-1] != FEATURE_DIM:
            raise ValueError(f"features must be (B, T, {FEATURE_DIM}), got {tuple(x.shape)}")
        if not torch.isfinite(x).all():
            raise ValueError("features contain NaN or inf values")
        if x.shape[1] < self.cfg.downsample:
            raise ValueError(f"a clip of {x.shape[1]} frames is shorter than one latent step "
                             f"({self.cfg.downsample} frames)")

    # --- the three parts ----------------------------------------------------------------------
    def forward(self, x, mask=None):
        """``x (B, T, F)`` normalised -> reconstruction ``(B, T, F)``, indices ``(B, T', G)``, vq loss."""
        self._check_features(x)
        z = self.encoder(x)
        z_q, idx, vq_loss = self.quantizer(z, mask)
        return self.decoder(z_q), idx, vq_loss

    @torch.no_grad()
    def encode(self, root, rot6d) -> torch.Tensor:
        """Motion -> indices ``(B, T', G)``."""
        return self.quantizer.nearest(self.encoder(self.features(root, rot6d)))

    def decode_features(self, idx) -> torch.Tensor:
        """Indices ``(B, T', G)`` -> normalised features ``(B, T' f, F)``."""
        idx = torch.as_tensor(idx)
        if idx.dim() != 3 or idx.shape[-1] != self.cfg.groups or 0 in idx.shape:
            raise ValueError(f"indices must be (B, T', {self.cfg.groups}) with B, T' >= 1, got {tuple(idx.shape)}")
        if idx.is_floating_point() or idx.is_complex() or idx.dtype == torch.bool:
            raise ValueError(f"indices must be integers, got {idx.dtype}")
        idx = idx.to(self.quantizer.codebooks.device)
        return self.decoder(self.quantizer.lookup(idx))

    @torch.no_grad()
    def decode(self, idx):
        """Indices -> motion ``root (B, T, 3)``, ``rot6d (B, T, J, 6)``."""
        return features_to_motion(self.normalizer.inverse(self.decode_features(idx)))

    def factor(self, frames: int, steps: int) -> int:
        """Frames per latent step, derived from the shapes (and checked against the config)."""
        f = frames // steps
        if f * steps != frames or f != self.cfg.downsample:
            raise ValueError(f"{frames} frames and {steps} latent steps do not match downsample={self.cfg.downsample}")
        return f
