"""Benchmarks that print measured figures: ``python -m purposer_lite.bench vq --data DIR --json``."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import torch


def bench_vq(args) -> dict:
    from data_synth.dataset import load

    from .autoencoder import VQConfig
    from .train_vq import VQTrainConfig, evaluate_vq, pretrained_vq

    ds = load(args.data)
    train = VQTrainConfig() if args.steps is None else replace(VQTrainConfig(), steps=args.steps)
    train = replace(train, seed=args.seed)
    torch.manual_seed(args.seed)
    model, info = pretrained_vq(ds, VQConfig(), train, progress=not args.json, retrain=True)
    ev = evaluate_vq(model, ds.test)
    return dict(train_seconds=round(info["train_seconds"], 2), steps=info["steps"],
                test_mpjpe_cm=round(ev["mpjpe_cm"], 3), test_root_err_cm=round(ev["root_err_cm"], 3),
                perplexity_per_book=[round(p, 2) for p in ev["perplexity_per_book"]],
                codes_used_frac=[round(u, 3) for u in ev["codes_used_frac"]],
                dead_code_resets=info["dead_code_resets"], device=str(next(model.parameters()).device),
                threads=torch.get_num_threads(), checkpoint=info["path"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m purposer_lite.bench", description="purposer-lite benchmarks")
    sub = p.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("vq", help="train the motion auto-encoder with a fixed seed and budget, evaluate on test scenes")
    v.add_argument("--data", required=True, help="dataset directory (python -m data_synth build --out DIR)")
    v.add_argument("--steps", type=int, default=None, help="training steps (default: the VQTrainConfig budget)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    if getattr(a, "steps", None) is not None and a.steps < 1:
        p.error(f"--steps must be >= 1, got {a.steps}")
    from data_synth.dataset import DatasetError

    from .checkpoint import CheckpointError
    try:
        out = {"vq": bench_vq}[a.cmd](a)
    except (DatasetError, CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(out) if a.json else "\n".join(f"{k:>22}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
