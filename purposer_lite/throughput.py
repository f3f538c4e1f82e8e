"""How close training runs to the machine: FLOPs per training step, the machine's matmul peak, and
model FLOPs utilisation (MFU).

- ``model_flops_per_step`` is *counted*, not estimated: ``torch.utils.flop_counter.FlopCounterMode``
  runs one training step (forward and backward, a batch of ``batch_size`` clips) and adds the FLOPs of
  every matrix multiplication, convolution and attention it sees (2 per multiply-add); element-wise
  work (activations, norms, the optimiser) is left out, as in the usual MFU definitions;
- ``matmul_peak_gflops``: a float32 1024 x 1024 matrix product timed in the same process with the same
  threads (median of 10), i.e. what this CPU or GPU does at best on dense work;
- ``mfu`` = ``model_flops_per_step`` x steps per second / the peak.
"""
from __future__ import annotations

import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode


def _sync(device):
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def matmul_peak_gflops(n: int = 1024, repeats: int = 10, device="cpu") -> float:
    """GFLOP/s of a float32 ``n x n`` matrix product (median of ``repeats`` after a warm-up)."""
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    for _ in range(3):
        a @ b
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        _sync(device)
        times.append(time.perf_counter() - t0)
    return 2 * n ** 3 / statistics.median(times) / 1e9


def count_flops(step) -> int:
    """FLOPs of calling ``step()`` once (forward and backward inside it)."""
    with FlopCounterMode(display=False) as fc:
        step()
    return int(fc.get_total_flops())


def efficiency(flops_per_step: int, steps: int, seconds: float, peak_gflops: float) -> dict:
    achieved = flops_per_step * steps / max(seconds, 1e-9) / 1e9
    return dict(model_flops_per_step=int(flops_per_step), achieved_gflops=round(achieved, 3),
                matmul_peak_gflops=round(peak_gflops, 2), mfu=round(achieved / peak_gflops, 4))


def vq_step(model, split: dict, batch_size: int, weights: dict | None = None):
    """One training step of the auto-encoder on the first ``batch_size`` clips (no optimiser): a callable."""
    from .train_vq import VQTrainConfig, split_contact, vq_losses

    dev = next(model.parameters()).device
    x = model.normalizer(model.raw_features(split["root"][:batch_size], split["rot6d"][:batch_size]).to(dev))
    root, joints = split["root"][:batch_size].to(dev), split["joints"][:batch_size].to(dev)
    contact = split_contact({k: v[:batch_size] for k, v in split.items() if k in ("foot_contact", "joints")}).to(dev)
    weights = VQTrainConfig().weights if weights is None else weights

    def step():
        losses, _ = vq_losses(model, x, root, joints, contact=contact, **weights)
        losses["loss"].backward()
    return step


def gpt_step(model, idx: torch.Tensor, split: dict, batch_size: int, vq=None):
    """One training step of a GPT on the first ``batch_size`` clips (no optimiser): a callable."""
    from .conditioning import conditions_from_split

    dev = next(model.parameters()).device
    rows = slice(0, batch_size)
    cond = conditions_from_split(split, idx.shape[1], idx=rows, vq=vq if model.cfg.target_code else None).to(dev)
    tokens = idx[rows].to(dev)

    def step():
        model.nll(tokens, cond, inputs=tokens).backward()
    return step


def top_operators(step, n: int = 8) -> list:
    """The ``n`` operators that take the most CPU time in one ``step()`` (torch.profiler), as
    ``[name, share of the step's operator time]``."""
    from torch.profiler import ProfilerActivity, profile

    step()                                            # warm-up outside the profile
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    ev = [e for e in prof.key_averages() if not e.key.startswith(("ProfilerStep", "[memory]"))]
    total = sum(e.self_cpu_time_total for e in ev) or 1
    ev.sort(key=lambda e: -e.self_cpu_time_total)
    return [[e.key, round(e.self_cpu_time_total / total, 3)] for e in ev[:n]]
