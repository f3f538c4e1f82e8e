"""Argument checks shared by the Python API and the command lines: a bad value gets a ValueError
naming the argument and what was wrong, before any work starts."""
from __future__ import annotations

import argparse
import numbers

import torch

from .skeleton import NUM_JOINTS

MAX_SEED = 2**32 - 1      # every generator we seed (numpy, torch) accepts 0..2^32-1


def check_seed(seed, name: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {seed!r} ({type(seed).__name__})")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ValueError(f"{name} must be between 0 and {MAX_SEED}, got {seed}")
    return int(seed)


def check_sizes(owner: str, minimum: int = 1, **values) -> None:
    """Every value an integer >= ``minimum``, or a ValueError naming ``owner.field``."""
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < minimum:
            raise ValueError(f"{owner}.{k} must be an integer >= {minimum}, got {v!r}")


def positive_int(text: str) -> int:
    """``type=`` for an argparse count (steps, workers, samples): an integer >= 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def seed_arg(text: str) -> int:
    """``type=`` for an argparse ``--seed``: the same range as :func:`check_seed`."""
    try:
        return check_seed(int(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).replace("seed must", "must")) from None


def check_motion(root, rot6d, what: str = "motion", batched: bool = False):
    """A motion of our body: root ``(T, 3)`` and rot6d ``(T, 22, 6)`` (``batched``: ``(B, T, 3)`` and
    ``(B, T, 22, 6)``), T >= 1, every value finite. Returned as float32 tensors."""
    try:
        root, rot6d = torch.as_tensor(root), torch.as_tensor(rot6d)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"{what}: root and rot6d must be arrays of numbers ({e})") from None
    if any(a.is_complex() or a.dtype == torch.bool for a in (root, rot6d)):
        raise ValueError(f"{what}: root and rot6d must hold real numbers, got {root.dtype} and {rot6d.dtype}")
    root, rot6d = root.float(), rot6d.float()
    J, lead = NUM_JOINTS, ("B, T" if batched else "T")
    nd = 3 if batched else 2
    if root.ndim != nd or root.shape[-1] != 3 or rot6d.ndim != nd + 1 or rot6d.shape[-2:] != (J, 6) \
            or rot6d.shape[:-2] != root.shape[:-1]:
        raise ValueError(f"{what}: expected root ({lead}, 3) and rot6d ({lead}, {J}, 6) of matching sizes, "
                         f"got {tuple(root.shape)} and {tuple(rot6d.shape)}")
    if root.shape[-2] == 0:
        raise ValueError(f"{what} is empty (0 frames)")
    for name, a in (("root", root), ("rot6d", rot6d)):
        if not torch.isfinite(a).all():
            bad = (~torch.isfinite(a)).flatten(nd - 1).any(-1)          # per frame (per clip and frame if batched)
            raise ValueError(f"{what}: {name} has NaN or inf values in {int(bad.sum())} frames")
    return root, rot6d

