"""Sampling index sequences from the GPT: temperature, top-k, K samples in one batch,
past-motion conditioning (Eq. 5), with or without the KV cache, and the odometry of a model
that reads where the auto-encoder's decoding of the steps so far puts the body
(``GPTConfig.odometry_sample="decoder"``, :func:`decoded_position`).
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
def decoded_position(model: PurposerGPT, vq, idx: torch.Tensor) -> torch.Tensor:
    """The odometry of a model with ``GPTConfig.odometry_sample="decoder"``: where the body is after the
    last of the steps ``idx (B, t+1, G)`` sampled so far, ``(B, 2)`` (m, clip frame). The auto-encoder
    ``vq`` decodes the steps and its root is read at the end of step t-1; the newest step t adds the
    model's table displacement (the decoder has seen no step after t yet, and those still move its
    decoding of step t: read there, the position is further from the final decoding's)."""
    last = model.step_displacement(idx[:, -1:])[:, 0]
    t = idx.shape[1] - 1
    if t == 0:
        return last
    root, _ = vq.decode(idx)
    return root[:, vq.cfg.downsample * t - 1, :2].to(last.device) + last


@torch.no_grad()
def decoded_displacements(model: PurposerGPT, vq, idx: torch.Tensor) -> torch.Tensor:
    """How far each step of ``idx (B, T', G)`` moved the body, ``(B, T', 2)``, as a decoder-odometry model
    reads it while sampling them one by one (:func:`decoded_position` of every prefix): what its likelihood
    of given indices is measured with (``PurposerGPT.nll(..., displacement=)``)."""
    track = torch.stack([decoded_position(model, vq, idx[:, : t + 1]) for t in range(idx.shape[1])], 1)
    return torch.diff(track, dim=1, prepend=torch.zeros_like(track[:, :1]))


def odometry_displacements(model: PurposerGPT, vq, idx: torch.Tensor):
    """The ``displacement`` a model reads for given indices ``idx``: :func:`decoded_displacements` for a
    decoder-odometry model, None (the table's estimate, computed by the model) for the others."""
    return decoded_displacements(model, vq, idx) if _check_odometer(model, vq) is not None else None


def _check_odometer(model: PurposerGPT, vq):
    """The auto-encoder a decoder-odometry model needs, checked against the model (None when it needs none)."""
    if not (model.cfg.odometry and model.cfg.odometry_sample == "decoder"):
        return None
    if vq is None:
        raise ValueError("this GPT reads its odometry from the auto-encoder's decoding of the steps sampled so far "
                         "(GPTConfig.odometry_sample='decoder'): pass the auto-encoder, sample(..., vq=vq)")
    if (vq.cfg.groups, vq.cfg.codes) != (model.cfg.groups, model.cfg.codes):
        raise ValueError(f"the auto-encoder has {vq.cfg.groups} books of {vq.cfg.codes} codes, the GPT "
                         f"{model.cfg.groups} of {model.cfg.codes}: they were not trained together")
    vq.eval()
    return vq


@torch.no_grad()
def sample(model: PurposerGPT, cond: Conditions | None = None, k: int = 1, steps: int | None = None,
           observed: torch.Tensor | None = None, temperature: float = 1.0, top_k: int | None = None,
           use_cache: bool = True, seed: int | None = None, batch: int | None = None, vq=None) -> torch.Tensor:
    """Sample ``k`` index sequences per condition.

    Args:
        cond: context for B clips (``None`` for an unconditional model; then ``batch`` gives B).
        k: samples per condition (same inputs); output rows are grouped per condition.
        steps: latent steps to produce (default: the model's ``steps``), observed ones included.
        observed: ``(B, t0, G)`` indices of an observed past (e.g. the first pose, t0 = 1):
            sampling continues after them (Eq. 5) and they are returned unchanged.
        vq: the auto-encoder of the indices; needed by a model that reads its odometry from their decoding
            (``GPTConfig.odometry_sample="decoder"``, the interaction configuration), unused otherwise.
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
    odometer = _check_odometer(model, vq)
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
    # decoder odometry: track[:, s] is where step s left the body; the model reads it as displacements
    track = torch.zeros(n, steps, 2, device=device) if odometer is not None else None

    def where(t):               # after step t
        return decoded_position(model, odometer, out[:, : t + 1]).to(device)

    def moved(upto):            # the displacements of steps 0 .. upto-1
        return torch.diff(track[:, :upto], dim=1, prepend=torch.zeros_like(track[:, :1]))

    for s in range(t0 if track is not None else 0):
        track[:, s] = where(s)
    if use_cache:
        state, logits = model.prefill(condk, n, steps, device, obs,
                                      displacement=moved(t0) if track is not None and t0 else None)
        for t in range(t0, steps):
            out[:, t] = _pick(logits.cpu(), temperature, top_k, g).to(device)
            if t + 1 < steps:
                logits = model.step(state, out[:, t], pos=where(t) if track is not None else None)
    else:
        for t in range(t0, steps):
            # full recomputation: the whole prefix, every step (the baseline the cache is measured against);
            # the odometry of step t reads the steps before it only, so the unknown track[:, t] is never read
            disp = moved(t + 1) if track is not None else None
            logits = model(out[:, : t + 1], condk if condk.batch_size() else None, steps=steps, displacement=disp)[:, t]
            out[:, t] = _pick(logits.cpu(), temperature, top_k, g).to(device)
            if track is not None and t + 1 < steps:
                track[:, t] = where(t)
    return out
