"""Sampling index sequences from the GPT: temperature, top-k, K samples in one batch,
past-motion conditioning (Eq. 5), with or without the KV cache.
"""
from __future__ import annotations

import math

import torch

from data_synth.checks import check_seed

from .conditioning import Conditions
from .gpt import PurposerGPT


def _pick(logits, temperature: float, top_k: int | None, generator=None):
    """logits ``(B, G, K)`` -> indices ``(B, G)``."""
    if temperature < 1e-6:          # 0 is greedy; below float32's reach the limit of sampling is greedy too
        return logits.argmax(-1)
    # shifted so the largest is 0 before dividing: a tiny temperature sends the others to -inf, never to nan
    logits = (logits - logits.amax(-1, keepdim=True)) / temperature
    if top_k is not None and top_k < logits.shape[-1]:
        kth = logits.topk(top_k, dim=-1).values[..., -1:]
        logits = logits.masked_fill(logits < kth, float("-inf"))
    probs = torch.softmax(logits, -1)
    B, G, K = probs.shape
    return torch.multinomial(probs.view(B * G, K), 1, generator=generator).view(B, G)


@torch.no_grad()
def sample(model: PurposerGPT, cond: Conditions | None = None, k: int = 1, steps: int | None = None,
           observed: torch.Tensor | None = None, temperature: float = 1.0, top_k: int | None = None,
           use_cache: bool = True, seed: int | None = None, batch: int | None = None) -> torch.Tensor:
    """Sample ``k`` index sequences per condition.

    Args:
        cond: context for B clips (``None`` for an unconditional model; then ``batch`` gives B).
        k: samples per condition (same inputs); output rows are grouped per condition.
        steps: latent steps to produce (default: the model's ``steps``), observed ones included.
        observed: ``(B, t0, G)`` indices of an observed past (e.g. the first pose, t0 = 1):
            sampling continues after them (Eq. 5) and they are returned unchanged.
    Returns: ``(B * k, steps, G)`` indices.
    """
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"the number of samples k must be a positive integer, got {k!r}")
    if not isinstance(temperature, (int, float)) or not math.isfinite(temperature) or temperature < 0:
        raise ValueError(f"temperature must be a finite number >= 0, got {temperature!r}")
    if top_k is not None and (isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1):
        raise ValueError(f"top_k must be an integer >= 1, got {top_k!r}")
    if seed is not None:
        seed = check_seed(seed)
    steps = model.cfg.steps if steps is None else steps
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= model.cfg.steps:
        raise ValueError(f"steps must be an integer in [1, {model.cfg.steps}] (the model's positional table), got {steps!r}")
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int) or batch < 1):
        raise ValueError(f"batch must be a positive integer, got {batch!r}")
    model.eval()
    device = next(model.parameters()).device
    cond = cond or Conditions()
    cond.check_types()
    B = cond.batch_size() or (observed.shape[0] if observed is not None else batch or 1)
    if observed is not None:
        if observed.is_floating_point() or observed.dtype == torch.bool:
            raise ValueError(f"observed must hold integer indices, got {observed.dtype}")
        if observed.dim() != 3 or observed.shape[0] != B or observed.shape[2] != model.cfg.groups:
            raise ValueError(f"observed indices must be ({B}, t0, {model.cfg.groups}), got {tuple(observed.shape)}")
        if observed.shape[1] >= steps:
            raise ValueError(f"{observed.shape[1]} observed steps leave nothing to sample in {steps} steps")
    condk = cond.repeat(k).to(device)
    obs = observed.repeat_interleave(k, 0).to(device) if observed is not None else None
    g = torch.Generator(device="cpu").manual_seed(seed) if seed is not None else None
    n = B * k
    t0 = 0 if obs is None else obs.shape[1]
    out = torch.zeros(n, steps, model.cfg.groups, dtype=torch.long, device=device)
    if obs is not None:
        out[:, :t0] = obs
    if use_cache:
        state, logits = model.prefill(condk, n, steps, device, obs)
        for t in range(t0, steps):
            out[:, t] = _pick(logits.cpu(), temperature, top_k, g).to(device)
            if t + 1 < steps:
                logits = model.step(state, out[:, t])
    else:
        for t in range(t0, steps):
            # full recomputation: the whole prefix, every step (the baseline the cache is measured against)
            logits = model(out[:, : t + 1], condk if condk.batch_size() else None, steps=steps)[:, t]
            out[:, t] = _pick(logits.cpu(), temperature, top_k, g).to(device)
    return out
