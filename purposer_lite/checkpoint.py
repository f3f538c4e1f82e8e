"""Checkpoints that carry their config, written atomically, read with ``weights_only=True``.

A checkpoint is a plain dict of tensors and primitive types::

    {"kind": "vq", "format": 1, "config": {...}, "state_dict": {...}, "meta": {...}}

so ``torch.load(path, weights_only=True)`` reads it without unpickling code, and the
model is rebuilt from ``config`` alone (nanoGPT's ``model_args`` habit).
"""
from __future__ import annotations

import hashlib
import json
from contextlib import contextmanager
from pathlib import Path

import torch

from data_synth.files import atomic_write

FORMAT = 1
# Part of every cache key: raise it when a change to the training code changes the weights that the
# same configs give, so that caches made before it are not read as if they held today's models.
WEIGHTS_VERSION = 3


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, corrupt, of another kind, or from another config."""


def _non_finite(state: dict) -> list:
    """The names of the floating-point tensors of ``state`` that hold NaN or inf."""
    return [k for k, v in state.items() if isinstance(v, torch.Tensor) and v.is_floating_point()
            and not torch.isfinite(v).all()]


def save_checkpoint(path, kind: str, config: dict, model: torch.nn.Module, meta: dict | None = None) -> Path:
    """Write ``model`` with its config, atomically; a model whose weights hold NaN or inf (a training run that
    diverged) is refused, so that no cache ever hands it on."""
    path = Path(path)
    blob = {"kind": kind, "format": FORMAT, "config": dict(config),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}, "meta": dict(meta or {})}
    bad = _non_finite(blob["state_dict"])
    if bad:
        raise CheckpointError(f"not writing {path}: the {kind} model's weights hold NaN or inf values "
                              f"({', '.join(bad[:3])}{', ...' if len(bad) > 3 else ''}); its training diverged")
    return atomic_write(path, lambda p: torch.save(blob, p))  # a reader sees the old file or the new one


def load_checkpoint(path, kind: str, config: dict | None = None, defaults: dict | None = None) -> dict:
    """Read and check a checkpoint. ``config``, if given, must equal the stored one. ``defaults``: the values of
    config fields that a checkpoint written before they existed was trained with; the stored config gets them
    before it is compared and returned."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a damaged zip raises many different types
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or "kind" not in blob or "state_dict" not in blob:
        raise CheckpointError(f"{path} is not a purposer-lite checkpoint")
    if blob["kind"] != kind:
        raise CheckpointError(f"{path} holds a {blob['kind']!r} model, expected {kind!r}")
    if blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} has format {blob.get('format')}, this code reads format {FORMAT}")
    bad = _non_finite(blob["state_dict"]) if isinstance(blob["state_dict"], dict) else []
    if bad:
        raise CheckpointError(f"{path} holds NaN or inf weights ({', '.join(bad[:3])}{', ...' if len(bad) > 3 else ''}): "
                              f"delete it and train again")
    if defaults:
        blob["config"] = {**defaults, **blob["config"]}
    if config is not None and dict(blob["config"]) != dict(config):
        diff = {k: (blob["config"].get(k), config.get(k)) for k in set(blob["config"]) | set(config)
                if blob["config"].get(k) != config.get(k)}
        raise CheckpointError(f"{path} was trained with another config; differences (stored, wanted): {diff}")
    return blob


def load_state(model: torch.nn.Module, blob: dict, path="checkpoint") -> torch.nn.Module:
    try:
        model.load_state_dict(blob["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path} does not fit this model: {str(e).splitlines()[0]}") from None
    return model


def config_key(*parts) -> str:
    """A short stable hash of JSON-able parts (configs, data hashes, training settings) and
    ``WEIGHTS_VERSION``."""
    return hashlib.sha256(json.dumps([WEIGHTS_VERSION, *parts], sort_keys=True, default=str).encode()).hexdigest()[:16]


def model_digest(model: torch.nn.Module) -> str:
    """A short SHA-256 of a model's weights (names, shapes, dtypes and values): a key for what was
    trained on top of it, the same wherever its file lies and different for any other weights."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        v = v.detach().cpu().contiguous()
        h.update(f"{k}:{tuple(v.shape)}:{v.dtype};".encode())
        h.update(v.view(torch.uint8).numpy().tobytes() if v.numel() else b"")
    return h.hexdigest()[:16]


@contextmanager
def reproducible(seed: int):
    """Train inside this and the weights depend on ``seed`` alone, not on what ran before.

    The global RNG is seeded for the block and restored after it, and torch uses its deterministic
    kernels: without them two CPU runs of 30 auto-encoder steps already differed by 3e-5, and a
    full run by whole units. The cache relies on it: one key, one set of weights, whoever trains
    them and whatever ran before in the process.
    """
    was, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    with torch.random.fork_rng(devices=list(range(torch.cuda.device_count())) if torch.cuda.is_available() else []):
        torch.manual_seed(seed)
        torch.use_deterministic_algorithms(True, warn_only=True)
        try:
            yield
        finally:
            torch.use_deterministic_algorithms(was, warn_only=warn_only)


def cache_dir() -> Path:
    from data_synth.dataset import default_cache_dir

    return default_cache_dir() / "models"
