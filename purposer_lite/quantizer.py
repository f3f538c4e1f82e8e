"""Product quantization (PoseGPT, after van den Oord et al. [51]): G codebooks of K codes each.

The encoder output at each latent step, ``(C,)`` with ``C = G * D``, is cut into G
chunks of D numbers; chunk g is replaced by its nearest code in book g. K is counted
**per book** (PoseGPT's config counts all books together; we do not), so a step has
``K ** G`` possible values while each book stays small enough to be used fully.

Gradients pass the non-differentiable argmin with the straight-through estimator:
``z_q = z_e + sg(e - z_e)``. The loss has two terms (VQ-VAE [51], Eq. 3):
``||sg(z_e) - e||^2`` moves codes towards encoder outputs and
``beta * ||z_e - sg(e)||^2`` (the *commitment* term) keeps encoder outputs near their
codes; beta = 0.25 as in [51]. Codes that stop being chosen (dead codes, frequent
on small data) are reset to random recent encoder outputs.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ProductQuantizer(nn.Module):
    def __init__(self, groups: int, codes: int, dim: int, beta: float = 0.25, decay: float = 0.99):
        super().__init__()
        if groups < 1 or codes < 2 or dim < 1:
            raise ValueError(f"need groups >= 1, codes >= 2, dim >= 1; got {groups}, {codes}, {dim}")
        self.G, self.K, self.D, self.beta, self.decay = groups, codes, dim, beta, decay
        self.codebooks = nn.Parameter(torch.randn(groups, codes, dim) * 0.1)     # (G, K, D)
        self.register_buffer("usage", torch.zeros(groups, codes))                 # EMA of code frequencies

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """Indices of the nearest codes. ``z (..., G*D) -> (..., G)`` int64."""
        zg = z.unflatten(-1, (self.G, self.D))                                  # (..., G, D)
        flat = zg.reshape(-1, self.G, self.D).transpose(0, 1)                   # (G, M, D)
        d = (flat.pow(2).sum(-1, keepdim=True) - 2 * flat @ self.codebooks.transpose(1, 2)
             + self.codebooks.pow(2).sum(-1)[:, None, :])                       # (G, M, K)
        return d.argmin(-1).transpose(0, 1).reshape(*z.shape[:-1], self.G)

    def lookup(self, idx: torch.Tensor) -> torch.Tensor:
        """Codes of indices. ``(..., G) -> (..., G*D)``."""
        if idx.shape[-1] != self.G:
            raise ValueError(f"indices must end in G={self.G} codebooks, got shape {tuple(idx.shape)}")
        if idx.min() < 0 or idx.max() >= self.K:
            raise ValueError(f"indices must be in [0, {self.K}), got range [{int(idx.min())}, {int(idx.max())}]")
        codes = self.codebooks[torch.arange(self.G, device=idx.device), idx]    # book g, code idx[..., g]: (..., G, D)
        return codes.flatten(-2)

    def forward(self, z: torch.Tensor, mask: torch.Tensor | None = None):
        """Quantize ``z (B, T', G*D)``. Returns ``z_q`` (straight-through), indices ``(B, T', G)``, vq loss."""
        idx = self.nearest(z.detach())
        q = self.lookup(idx)
        w = torch.ones(z.shape[:-1], device=z.device) if mask is None else mask.float()
        denom = w.sum().clamp_min(1) * z.shape[-1]
        codebook_loss = (((z.detach() - q) ** 2).sum(-1) * w).sum() / denom
        commit_loss = (((z - q.detach()) ** 2).sum(-1) * w).sum() / denom
        loss = codebook_loss + self.beta * commit_loss
        if self.training:
            self._track(idx, w, z.detach())
        return z + (q - z).detach(), idx, loss

    @torch.no_grad()
    def _track(self, idx, w, z):
        onehot = F.one_hot(idx, self.K).float() * w[..., None, None]              # (B, T', G, K)
        freq = onehot.sum((0, 1)) / w.sum().clamp_min(1)                          # (G, K)
        self.usage.mul_(self.decay).add_(freq, alpha=1 - self.decay)
        self._recent = z[w > 0].reshape(-1, self.G, self.D)                     # encoder outputs to reset from

    @torch.no_grad()
    def reset_dead_codes(self, threshold: float | None = None, world=None) -> int:
        """Move codes used less than ``threshold`` (default: 1 / (10 K)) onto recent encoder outputs.

        ``world`` (several training processes, :mod:`purposer_lite.distributed`): the usage is averaged and
        the recent outputs gathered over the ranks first, so that every rank makes the same move, the one
        a single process makes on the whole batch."""
        threshold = 1.0 / (10 * self.K) if threshold is None else threshold
        recent = getattr(self, "_recent", None)
        if world is not None and world.active:
            world.mean_(self.usage)
            recent = world.gather(recent)
        if recent is None or len(recent) == 0:
            return 0
        n = 0
        for g in range(self.G):
            dead = (self.usage[g] < threshold).nonzero().flatten()
            if len(dead):
                pick = torch.randint(len(recent), (len(dead),), device=recent.device)
                self.codebooks.data[g, dead] = recent[pick, g] + 0.01 * torch.randn_like(recent[pick, g])
                self.usage[g, dead] = 1.0 / self.K
                n += len(dead)
        return n

    @staticmethod
    def perplexity(idx: torch.Tensor, K: int) -> torch.Tensor:
        """Per-book perplexity ``exp(H)`` of the code histogram. ``idx (..., G) -> (G,)``."""
        flat = idx.reshape(-1, idx.shape[-1])
        p = F.one_hot(flat, K).float().mean(0)                                   # (G, K)
        h = -(p * torch.log(p.clamp_min(1e-12))).sum(-1)
        return h.exp()

    @staticmethod
    def usage_fraction(idx: torch.Tensor, K: int) -> torch.Tensor:
        """Fraction of the K codes of each book used at least once. ``(..., G) -> (G,)``."""
        flat = idx.reshape(-1, idx.shape[-1])
        return (F.one_hot(flat, K).sum(0) > 0).float().mean(-1)
