"""Fig. 3, as pictures and as measurements.

``figure3_masks(T')`` returns, for the four ways of conditioning an auto-regressive model,
which inputs the prediction at each step is *allowed* to depend on. Rows: the T'
predicted steps; columns: ``[c_0 (prompt)] + [z_1 .. z_T'] + [c_1 .. c_T']``:

- (a) unconditional causal: step t sees tokens z_<t;
- (b) prompt: ... plus the sequence-wide prompt c_0 (Eq. 2);
- (c) feature-level: ... plus the per-step conditions c_<=t added to its tokens (Eq. 3);
- (d) future stream: ... plus *all* conditions c_1..c_T' (Eq. 4).

``dependency_map`` measures the same thing on a real model: the gradient norm of the
logits at step t with respect to the token embedding and to the stream input at step s.
"""
from __future__ import annotations

import torch

from .conditioning import Conditions
from .gpt import PurposerGPT

KINDS = ("causal", "prompt", "feature", "stream")


def figure3_mask(kind: str, steps: int) -> torch.Tensor:
    """``(T', 1 + 2 T')`` 0/1 matrix: columns c_0 | z_1..z_T' | c_1..c_T'."""
    if kind not in KINDS:
        raise ValueError(f"unknown mask kind {kind!r}; kinds are {KINDS}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    T = steps
    m = torch.zeros(T, 1 + 2 * T)
    tok = torch.tril(torch.ones(T, T), diagonal=-1)       # step t sees z_s for s < t
    m[:, 1:1 + T] = tok
    if kind in ("prompt", "feature", "stream"):
        m[:, 0] = 1
    if kind == "feature":
        m[:, 1 + T:] = torch.tril(torch.ones(T, T))       # c_s for s <= t
    if kind == "stream":
        m[:, 1 + T:] = 1                                   # every c_s
    return m


def figure3_masks(steps: int = 8) -> dict:
    return {k: figure3_mask(k, steps) for k in KINDS}


def attention_masks(model: PurposerGPT, steps: int) -> dict:
    """The attention masks the model's layers actually use: causal stack over
    ``P + T'`` positions (prompts first), and the stream's full mask over ``T'``."""
    P = len(model.cfg.prompts)
    n = P + steps
    out = {"causal stack": torch.tril(torch.ones(n, n))}
    if model.cfg.stream:
        out["future stream"] = torch.ones(steps, steps)
    return out


def dependency_map(model: PurposerGPT, idx: torch.Tensor, cond: Conditions | None = None, layer: int | None = None):
    """Measured dependencies of one sequence ``idx (1, T', G)``.

    Returns ``(tokens, conditions)``: ``(T', T')`` gradient norms of the logits at step t
    (rows) -- or of the features after causal layer ``layer`` -- with respect to the token
    embedding at step s, and with respect to the stream input (or, for feature-level
    conditioning, the path input) at step s; the second is None when the model has neither.
    """
    model.eval()
    T = idx.shape[1]
    cond = cond or Conditions()
    tok = model.embed_tokens(idx).detach().requires_grad_(True)
    g0 = None
    if model.cfg.stream:
        _, _, g0 = model.context(cond, T, 1, idx.device)
        g0 = g0.detach().requires_grad_(True)
    add_param = None
    if model.cfg.path == "feature":
        # measure through the per-step path feature: a zero perturbation added to the path input
        add_param = torch.zeros(1, T, 2, requires_grad=True)
        cond = Conditions(**{**cond.__dict__, "path": cond.path + add_param})
    out_all = model(idx, cond, tok_override=tok, g0_override=g0, layer=layer)   # (1, T', G, K) or (1, T', C)
    out_all = out_all.flatten(2)
    probe = torch.randn(out_all.shape[-1], generator=torch.Generator().manual_seed(0))  # a fixed linear read-out
    dep_tok = torch.zeros(T, T)
    dep_c = torch.zeros(T, T) if (g0 is not None or add_param is not None) else None
    for t in range(T):
        out = (out_all[0, t] * probe).sum()
        wrt = [tok] + ([g0] if g0 is not None else []) + ([add_param] if add_param is not None else [])
        grads = torch.autograd.grad(out, wrt, retain_graph=True, allow_unused=True)
        dep_tok[t] = grads[0][0].norm(dim=-1)
        if dep_c is not None and grads[1] is not None:
            dep_c[t] = grads[1][0].norm(dim=-1)
    return dep_tok, dep_c
