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

from .features import FEATURE_DIMS, FRAMES_PER_STEP, ROOTS, Normalizer, features_to_motion, motion_to_features
from .quantizer import ProductQuantizer


EDGES = ("replicate", "zeros")
MAX_ROOT_M = 1e4         # beyond 10 km, float32 positions step by about a millimetre: velocities lose their digits
UPSAMPLES = ("transposed", "repeat_conv")


@dataclass(frozen=True)
class VQConfig:
    width: int = 128         # C, channels of the conv nets
    blocks: int = 2          # residual blocks at each rate, in encoder and decoder
    groups: int = 8          # G codebooks
    codes: int = 128         # K codes *per book*
    code_dim: int = 8        # D numbers per book and step
    downsample: int = FRAMES_PER_STEP   # f = T / T' (the paper uses 2, Sec. 3.5)
    beta: float = 0.25       # weight of the commitment term (VQ-VAE's value)
    # what the convolutions read beyond a clip's ends: "replicate" (its first / last frame again) or "zeros".
    # A sit / lie clip ends holding still, and zeros there stand for the mean pose: replicated edges rebuild the
    # held final poses closer (docs/results/notes.md). Checkpoints from before this field decode with "zeros"
    edge: str = "replicate"
    # how the decoder turns each latent step into f frames: "transposed" (a transposed convolution, kernel ==
    # stride == f: each of the f frames from its own weights, so neighbouring frames of one step can differ in
    # ways neighbouring steps cannot, a period-f ripple) or "repeat_conv" (the step repeated f times, then a
    # 3-tap convolution over frames: the usual remedy for such checkerboard artefacts, Odena et al. 2016).
    # Checkpoints from before this field decode with "transposed"
    upsample: str = "repeat_conv"
    # the root's features (features.py): "heading" (the pelvis' heading and its lean apart) or "world" (the
    # pelvis' rotation in the clip frame, as 6D). Checkpoints from before this field decode with "world"
    root: str = "heading"

    def __post_init__(self):
        check_sizes("VQConfig", 1, width=self.width, groups=self.groups, code_dim=self.code_dim, downsample=self.downsample)
        check_sizes("VQConfig", 0, blocks=self.blocks)
        check_sizes("VQConfig", 2, codes=self.codes)
        if not (isinstance(self.beta, (int, float)) and self.beta >= 0 and self.beta == self.beta):
            raise ValueError(f"VQConfig.beta must be a number >= 0, got {self.beta!r}")
        if self.edge not in EDGES:
            raise ValueError(f"VQConfig.edge must be one of {', '.join(EDGES)}, got {self.edge!r}")
        if self.root not in ROOTS:
            raise ValueError(f"VQConfig.root must be one of {', '.join(ROOTS)}, got {self.root!r}")
        if self.upsample not in UPSAMPLES:
            raise ValueError(f"VQConfig.upsample must be one of {', '.join(UPSAMPLES)}, got {self.upsample!r}")

    @classmethod
    def tiny(cls) -> "VQConfig":
        return cls()

    def to_dict(self):
        return asdict(self)


class TimeConv(nn.Conv1d):
    """A convolution over time on features laid out ``(B, T, C)``, computed as one matrix product.

    The weights and their initialisation are ``nn.Conv1d``'s (so are checkpoints); the product reads the
    ``kernel`` taps side by side, ``(B, T, kernel C) @ (kernel C, C_out)``. On 2 CPU cores that is faster than
    torch's convolution kernels at these sizes (``docs/results/notes.md``). ``pad``:
    ``"causal"`` (on the left only: output t sees inputs <= t), ``"same"`` (both sides) or ``"none"``; ``edge``:
    what the padding holds, ``"zeros"`` (as ``nn.Conv1d``) or ``"replicate"`` (the first / last frame again)."""

    def __init__(self, c_in, c_out, kernel, stride=1, dilation=1, pad="none", edge="zeros"):
        super().__init__(c_in, c_out, kernel, stride=stride, dilation=dilation)
        if stride != 1 and (stride != kernel or pad != "none"):
            raise ValueError("a strided TimeConv reads disjoint windows: stride == kernel, pad='none'")
        if edge not in EDGES:
            raise ValueError(f"TimeConv edge must be one of {', '.join(EDGES)}, got {edge!r}")
        self.edge = edge
        span = (kernel - 1) * dilation
        self.pads = {"causal": (span, 0), "same": (span // 2, span - span // 2), "none": (0, 0)}[pad]

    def forward(self, x):                       # (B, T, C) -> (B, T_out, C_out)
        k, d = self.kernel_size[0], self.dilation[0]
        w = self.weight.permute(0, 2, 1).reshape(self.out_channels, k * self.in_channels)   # tap-major columns
        if k == 1:
            return F.linear(x, w, self.bias)
        B, T, C = x.shape
        if self.stride[0] == k:                 # disjoint windows of k frames: a reshape
            return F.linear(x[:, : T // k * k].reshape(B, T // k, k * C), w, self.bias)
        left, right = self.pads
        if self.edge == "zeros":
            x = F.pad(x, (0, 0, left, right))
        else:
            x = torch.cat([x[:, :1].expand(-1, left, -1), x, x[:, -1:].expand(-1, right, -1)], 1)
        n = x.shape[1] - (k - 1) * d
        return F.linear(torch.cat([x[:, j * d: j * d + n] for j in range(k)], -1), w, self.bias)


class TimeUpsample(nn.ConvTranspose1d):
    """The transposed convolution with kernel == stride == f on ``(B, T', C)``: each step becomes f frames,
    as one matrix product (``nn.ConvTranspose1d``'s weights and initialisation)."""

    def __init__(self, c_in, c_out, factor):
        super().__init__(c_in, c_out, factor, stride=factor)

    def forward(self, x):                       # (B, T', C) -> (B, T' f, C_out)
        f, B, Tp = self.kernel_size[0], x.shape[0], x.shape[1]
        w = self.weight.permute(0, 2, 1).reshape(self.in_channels, f * self.out_channels)
        return (x @ w).reshape(B, Tp * f, self.out_channels) + self.bias


class RepeatConvUpsample(nn.Module):
    """Each step repeated ``factor`` times along time, then a 3-tap convolution over the frames, ``(B, T', C)
    -> (B, T' f, C_out)``: every output frame is made by the same weights from its neighbourhood."""

    def __init__(self, c_in, c_out, factor, edge: str = "replicate"):
        super().__init__()
        self.factor = factor
        self.conv = TimeConv(c_in, c_out, 3, pad="same", edge=edge)

    def forward(self, x):
        return self.conv(torch.repeat_interleave(x, self.factor, dim=1))


class ResBlock(nn.Module):
    def __init__(self, c, dilation, causal: bool, edge: str = "zeros"):
        super().__init__()
        self.c1 = TimeConv(c, c, 3, dilation=dilation, pad="causal" if causal else "same", edge=edge)
        self.c2 = TimeConv(c, c, 1)

    def forward(self, x):
        return x + self.c2(F.gelu(self.c1(F.gelu(x))))


class CausalEncoder(nn.Module):
    def __init__(self, cfg: VQConfig):
        super().__init__()
        C = cfg.width
        self.inp = TimeConv(FEATURE_DIMS[cfg.root], C, 1)
        self.pre = nn.Sequential(*[ResBlock(C, 2 ** i, causal=True, edge=cfg.edge) for i in range(cfg.blocks)])
        # kernel == stride == f: latent step t reads exactly frames [t f, (t+1) f)
        self.down = TimeConv(C, C, cfg.downsample, stride=cfg.downsample)
        self.post = nn.Sequential(*[ResBlock(C, 2 ** i, causal=True, edge=cfg.edge) for i in range(cfg.blocks)])
        self.out = TimeConv(C, cfg.groups * cfg.code_dim, 1)

    def forward(self, x):                       # x: (B, T, F) -> (B, T', G*D)
        h = self.post(self.down(self.pre(self.inp(x))))
        return self.out(F.gelu(h))


class Decoder(nn.Module):
    def __init__(self, cfg: VQConfig):
        super().__init__()
        C = cfg.width
        self.inp = TimeConv(cfg.groups * cfg.code_dim, C, 1)
        self.pre = nn.Sequential(*[ResBlock(C, 2 ** i, causal=False, edge=cfg.edge) for i in range(cfg.blocks)])
        self.up = (TimeUpsample(C, C, cfg.downsample) if cfg.upsample == "transposed"
                   else RepeatConvUpsample(C, C, cfg.downsample, cfg.edge))
        self.post = nn.Sequential(*[ResBlock(C, 2 ** i, causal=False, edge=cfg.edge) for i in range(cfg.blocks + 1)])
        self.out = TimeConv(C, FEATURE_DIMS[cfg.root], 1)

    def forward(self, z):                       # z: (B, T', G*D) -> (B, T, F)
        h = self.post(self.up(self.pre(self.inp(z))))
        return self.out(F.gelu(h))


class MotionVQ(nn.Module):
    """The auto-encoder. Works on motions ``root (B, T, 3)``, ``rot6d (B, T, J, 6)``."""

    def __init__(self, cfg: VQConfig = VQConfig()):
        super().__init__()
        self.cfg = cfg
        self.normalizer = Normalizer(FEATURE_DIMS[cfg.root])
        self.encoder = CausalEncoder(cfg)
        self.quantizer = ProductQuantizer(cfg.groups, cfg.codes, cfg.code_dim, beta=cfg.beta)
        self.decoder = Decoder(cfg)

    # --- features ---------------------------------------------------------------------------
    @property
    def feature_dim(self) -> int:
        return FEATURE_DIMS[self.cfg.root]

    def raw_features(self, root, rot6d):
        """Unnormalised features ``(B, T, F)`` of a motion, in this model's layout (``VQConfig.root``)."""
        return motion_to_features(root, rot6d, self.cfg.root)

    def to_motion(self, x):
        """Normalised features ``(B, T, F)`` -> motion ``root (B, T, 3)``, ``rot6d (B, T, J, 6)``."""
        return features_to_motion(self.normalizer.inverse(x), root_rep=self.cfg.root)

    def features(self, root, rot6d):
        """Normalised features ``(B, T, F)`` of a motion, with input checks."""
        root, rot6d = check_motion(root, rot6d, batched=True)
        far = float(root.abs().max())
        if far > MAX_ROOT_M:
            raise ValueError(f"root positions must lie within {MAX_ROOT_M:g} m of the origin (float32 steps grow "
                             f"with the distance, and a frame's velocity rounds to nothing), got {far:g} m")
        dev = self.quantizer.codebooks.device               # inputs follow the model (CPU tensors, CUDA model)
        root, rot6d = root.to(dev), rot6d.to(dev)
        f = self.cfg.downsample
        if root.shape[1] < f or root.shape[1] % f:
            raise ValueError(f"clips must have a multiple of {f} frames (one latent step = {f} frames), "
                             f"got {root.shape[1]}")
        return self.normalizer(self.raw_features(root, rot6d))

    def _check_features(self, x):
        if x.dim() != 3 or x.shape[-1] != self.feature_dim:
            raise ValueError(f"features must be (B, T, {self.feature_dim}), got {tuple(x.shape)}")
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
        return self.to_motion(self.decode_features(idx))

    def factor(self, frames: int, steps: int) -> int:
        """Frames per latent step, derived from the shapes (and checked against the config)."""
        f = frames // steps
        if f * steps != frames or f != self.cfg.downsample:
            raise ValueError(f"{frames} frames and {steps} latent steps do not match downsample={self.cfg.downsample}")
        return f
