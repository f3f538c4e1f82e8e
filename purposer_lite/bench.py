"""Benchmarks that print measured figures as one JSON object::

    python -m purposer_lite.bench vq --data DIR --json       # stage 1: train + reconstruct
    python -m purposer_lite.bench gpt --data DIR --json      # stage 2: both configurations, sampled metrics
    python -m purposer_lite.bench sample --json              # KV-cache speed
"""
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


def bench_gpt(args) -> dict:
    import time

    from data_synth.dataset import load

    from .evaluate import evaluate_gpt
    from .gpt import GPTConfig
    from .train_gpt import GPTTrainConfig, encode_split, pretrained_gpt
    from .train_vq import pretrained_vq

    ds = load(args.data)
    vq, vinfo = pretrained_vq(ds, progress=not args.json)             # cached by `bench vq` or a notebook
    train = GPTTrainConfig(seed=args.seed) if args.steps is None else GPTTrainConfig(steps=args.steps, seed=args.seed)
    idx = encode_split(vq, ds.train)
    test_idx = encode_split(vq, ds.test)
    res, seconds = {}, 0.0
    for name in ("locomotion", "interaction"):
        gpt, info = pretrained_gpt(ds, vq, vinfo["path"], getattr(GPTConfig, name)(), train, idx=idx,
                                   progress=not args.json, retrain=True, desc=name)
        seconds += info["train_seconds"]
        t0 = time.perf_counter()
        res[name] = dict(evaluate_gpt(gpt, vq, ds, idx=test_idx, seed=args.seed), train_seconds=info["train_seconds"],
                         eval_seconds=time.perf_counter() - t0)
    loco, inter = res["locomotion"], res["interaction"]
    r = lambda v: round(v, 4) if isinstance(v, float) else v
    return dict(train_seconds=round(seconds, 2),
                test_nll=round((loco["nll"] + inter["nll"]) / 2, 4),
                path_err_cm=r(loco["path_err_cm"]),
                target_err_cm=r(inter["target_err_cm_interactions"]),
                target_err_cm_all_clips=r(inter["target_err_cm"]),
                noncollision=r((loco["noncollision"] + inter["noncollision"]) / 2),
                contact_002=r(inter["contact_002"]),
                apd=r(inter["apd"]),
                locomotion={k: r(v) for k, v in loco.items()}, interaction={k: r(v) for k, v in inter.items()},
                steps=train.steps, test_clips=len(test_idx), vq_checkpoint=vinfo["path"])


def bench_sample(args) -> dict:
    import statistics
    import time

    from .autoencoder import MotionVQ, VQConfig
    from .conditioning import TARGET_DIM, Conditions
    from .gpt import GPTConfig, PurposerGPT
    from .sampling import sample

    torch.manual_seed(args.seed)
    vq_cfg = VQConfig()
    frames = 64
    cfg = GPTConfig.interaction(groups=vq_cfg.groups, codes=vq_cfg.codes, steps=frames // vq_cfg.downsample)
    gpt, vq = PurposerGPT(cfg).eval(), MotionVQ(vq_cfg).eval()      # timing does not depend on the weights
    T = cfg.steps
    mask = torch.zeros(1, T, dtype=torch.bool)
    mask[:, -1] = True
    cond = Conditions(points=torch.randn(1, 512, 3), point_labels=torch.randint(0, 8, (1, 512)),
                      action=torch.tensor([1]), target=torch.randn(1, T, TARGET_DIM) * mask[..., None],
                      target_mask=mask)
    first = torch.randint(0, cfg.codes, (1, 1, cfg.groups))

    def run(cache):
        t0 = time.perf_counter()
        idx = sample(gpt, cond, k=args.k, observed=first, use_cache=cache, seed=0)
        root, rot = vq.decode(idx)
        assert root.shape == (args.k, frames, 3)
        return time.perf_counter() - t0

    run(True), run(False)                                          # warm-up
    cached = statistics.median(run(True) for _ in range(args.repeats))
    nocache = statistics.median(run(False) for _ in range(args.repeats))
    return dict(sample_seconds_cached=round(cached, 4), sample_seconds_nocache=round(nocache, 4),
                speedup=round(nocache / cached, 2), k=args.k, frames=frames, repeats=args.repeats,
                threads=torch.get_num_threads(), includes="sampling 32 latent steps + decoding to 64 frames")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m purposer_lite.bench", description="purposer-lite benchmarks")
    sub = p.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("vq", help="train the motion auto-encoder with a fixed seed and budget, evaluate on test scenes")
    v.add_argument("--data", required=True, help="dataset directory (python -m data_synth build --out DIR)")
    v.add_argument("--steps", type=int, default=None, help="training steps (default: the VQTrainConfig budget)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--json", action="store_true", help="print one JSON object")
    gp = sub.add_parser("gpt", help="train the locomotion and interaction GPTs (fixed seed and budget), evaluate on test scenes")
    gp.add_argument("--data", required=True, help="dataset directory")
    gp.add_argument("--steps", type=int, default=None, help="training steps per configuration")
    gp.add_argument("--seed", type=int, default=0)
    gp.add_argument("--json", action="store_true")
    sp = sub.add_parser("sample", help="time K samples of 64 frames with and without the KV cache")
    sp.add_argument("--k", type=int, default=20)
    sp.add_argument("--repeats", type=int, default=5)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    if a.cmd == "sample" and (a.k < 1 or a.repeats < 1):
        p.error("--k and --repeats must be >= 1")
    if getattr(a, "steps", None) is not None and a.steps < 1:
        p.error(f"--steps must be >= 1, got {a.steps}")
    from data_synth.dataset import DatasetError

    from .checkpoint import CheckpointError
    try:
        out = {"vq": bench_vq, "gpt": bench_gpt, "sample": bench_sample}[a.cmd](a)
    except (DatasetError, CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(out) if a.json else "\n".join(f"{k:>22}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
