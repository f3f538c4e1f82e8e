"""What every trainer shares: the device, the learning-rate schedule, and "train once, then load
from the cache" (:func:`train_or_load`), used by the auto-encoder, the GPTs, the pose prior and the
target-pose model alike; and the step budget the test suite shrinks (:func:`budget`)."""
from __future__ import annotations

import math
import os

import torch

from . import distributed
from .checkpoint import cache_dir, config_key, load_checkpoint, load_state, reproducible, save_checkpoint


BUDGET_ENV = "PURPOSER_LITE_BUDGET"


def budget_scale() -> float:
    """The share of their step budgets that the trainers' defaults run: ``$PURPOSER_LITE_BUDGET``, a
    number in (0, 1], or 1 when it is unset. The test suite sets it (``conftest.py``) so that the
    notebooks train smaller models under nbval; users leave it unset."""
    text = os.environ.get(BUDGET_ENV, "").strip()
    if not text:
        return 1.0
    try:
        scale = float(text)
    except ValueError:
        scale = float("nan")
    if not (math.isfinite(scale) and 0 < scale <= 1):
        raise ValueError(f"{BUDGET_ENV}={text!r}: it must be a number in (0, 1], the share of the default "
                         f"training steps to run (unset: 1)")
    return scale


def budget(steps: int) -> int:
    """``steps`` times :func:`budget_scale`, rounded, at least 1: the default step count of a trainer
    (``VQTrainConfig``, ``GPTTrainConfig``, ...) and of the notebooks' explicit budgets."""
    return max(1, round(steps * budget_scale()))


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def device_arg(text: str) -> torch.device:
    """``type=`` for a ``--device`` option: a torch device this machine has (cpu, cuda, cuda:1)."""
    import argparse

    try:
        d = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"not a torch device: {text!r} (cpu, cuda, cuda:1, ...)") from None
    if d.type not in ("cpu", "cuda"):
        raise argparse.ArgumentTypeError(f"device {text!r}: only cpu and cuda are supported")
    if d.type == "cuda" and not torch.cuda.is_available():
        raise argparse.ArgumentTypeError("cuda was asked for, but this machine has no CUDA device")
    if d.type == "cuda" and d.index is not None and d.index >= torch.cuda.device_count():
        raise argparse.ArgumentTypeError(f"{text}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return d


def one_cycle(opt, lr: float, steps: int, warmup: float):
    """A one-cycle learning-rate schedule over ``steps``, warming up for the fraction ``warmup``.

    torch's ``OneCycleLR`` divides by zero when the warm-up is exactly one step (20 steps at ``warmup=0.05``,
    10 at 0.1), so short runs warm up over at least 1.5 steps."""
    pct = min(max(warmup, 1.5 / steps), 0.9) if steps > 1 else warmup
    return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=pct)


def train_or_load(kind: str, config: dict, key_parts: tuple, make, fit, seed: int, retrain: bool = False,
                  meta: dict | None = None, device=None):
    """A model of ``kind`` from the cache, or trained now and cached.

    The cache file is ``<cache>/models/<kind>-<key>.pt`` with ``key = config_key(config, *key_parts)``
    (the config, the training settings, the data: whatever the weights depend on). ``make()`` builds
    an untrained model, ``fit(model)`` trains it and returns its info; both run inside
    ``reproducible(seed)``, so one key means one set of weights. Returns ``(model in eval mode, info)``
    with ``info["cached"]`` and ``info["path"]``.
    """
    path = cache_dir() / f"{kind}-{config_key(config, *key_parts)}.pt"
    device = device or default_device()
    if path.exists() and not retrain:
        blob = load_checkpoint(path, kind, config)
        model = load_state(make(), blob, path)
        return model.to(device).eval(), dict(blob["meta"], cached=True, path=str(path))
    with reproducible(seed):                  # the initial weights too depend on the seed only
        model = make()
        info = fit(model)
    world = distributed.world()
    if world.main:                            # under torchrun, rank 0 alone writes; the others wait for it
        save_checkpoint(path, kind, config, model, meta=dict(info, **(meta or {}), world_size=world.size))
    world.barrier()
    return model.to(device).eval(), dict(info, cached=False, path=str(path), world_size=world.size)
