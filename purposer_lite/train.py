"""Train one stage from the command line, on one process or many::

    python -m purposer_lite.train vq --data DIR [--steps N] [--device cpu|cuda]
    python -m purposer_lite.train gpt --data DIR --config locomotion|interaction
    python -m purposer_lite.train targets --data DIR
    torchrun --nproc_per_node 2 -m purposer_lite.train vq --data DIR      # the same, on 2 processes

The model goes to the cache (``$PURPOSER_LITE_CACHE``) under the same key whatever the number of
processes (see :mod:`purposer_lite.distributed`); ``--retrain`` trains even when it is there. The GPT
reads the auto-encoder given by ``--vq CHECKPOINT``, or the dataset's default one from the cache (trained
now if missing).
Rank 0 prints one JSON object: the checkpoint, the training time, test figures, and ``max_rank_gap``
(the largest difference between any rank's parameters and rank 0's after training).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import torch

from data_synth.checks import positive_int, seed_arg

from .training import device_arg


def run(a) -> dict:
    from data_synth.dataset import load

    from .distributed import setup

    world, device = setup(a.device)
    ds = load(a.data)
    t0 = time.perf_counter()
    if a.stage == "vq":
        from .autoencoder import VQConfig
        from .train_vq import VQTrainConfig, evaluate_vq, pretrained_vq

        train = replace(VQTrainConfig(seed=a.seed), **({"steps": a.steps} if a.steps else {}))
        model, info = pretrained_vq(ds, VQConfig(), train, device=device, progress=world.main, retrain=a.retrain)
        test = {k: round(v, 3) for k, v in evaluate_vq(model, ds.test).items() if k in ("mpjpe_cm", "root_err_cm")}
    elif a.stage == "gpt":
        from .gpt import GPTConfig
        from .train_gpt import GPTTrainConfig, encode_split, pretrained_gpt
        from .train_vq import pretrained_vq

        if a.vq:
            from .train_vq import load_vq
            vq, vq_path = load_vq(a.vq).to(device).eval(), a.vq
        else:
            vq, vinfo = pretrained_vq(ds, device=device, progress=world.main)
            vq_path = vinfo["path"]
        train = replace(GPTTrainConfig.named(a.config, seed=a.seed), **({"steps": a.steps} if a.steps else {}))
        model, info = pretrained_gpt(ds, vq, vq_path, getattr(GPTConfig, a.config)(), train, device=device,
                                     progress=world.main, retrain=a.retrain, desc=a.config)
        with torch.no_grad():
            test_idx = encode_split(vq, ds.test)
            from .conditioning import conditions_from_split
            cond = conditions_from_split(ds.test, test_idx.shape[1], vq=vq if model.cfg.target_code else None)
            from .sampling import odometry_displacements
            disp = odometry_displacements(model, vq, test_idx)
            test = dict(nll=round(float(model.nll(test_idx.to(device), cond.to(device),
                                                  displacement=None if disp is None else disp.to(device))), 4))
    else:
        from .targets import TargetConfig, pretrained_targets, target_training_set

        cfg = replace(TargetConfig(seed=a.seed), **({"steps": a.steps} if a.steps else {}))
        model, info = pretrained_targets(ds, cfg, progress=world.main, retrain=a.retrain)
        x, c = target_training_set(ds, "test")
        with torch.no_grad():
            xh, _, _ = model(x, c, torch.zeros(len(x), cfg.latent))      # the posterior mean: a reconstruction
        test = dict(recon_rmse=round(float(((xh - x) / model.std).pow(2).mean().sqrt()), 4))
    gap = world.max_param_gap(model)
    return dict(stage=a.stage, world_size=world.size, device=str(device), threads=torch.get_num_threads(),
                cached=info["cached"], train_seconds=round(info.get("train_seconds", 0.0), 2),
                wall_seconds=round(time.perf_counter() - t0, 2), steps=info.get("steps"), checkpoint=info["path"],
                batch_per_rank=info.get("batch_per_rank"),
                test=test, max_rank_gap=gap)


def main(argv=None, prog: str = "python -m purposer_lite.train") -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("stage", choices=("vq", "gpt", "targets"))
    p.add_argument("--data", required=True, help="dataset directory (python -m data_synth build --out DIR)")
    p.add_argument("--config", default="locomotion", choices=("locomotion", "interaction"), help="GPT configuration")
    p.add_argument("--vq", default=None, help="the GPT's auto-encoder checkpoint (default: the dataset's, from the "
                                             "cache, trained with its default budget if missing)")
    p.add_argument("--steps", type=positive_int, default=None, help="training steps (default: the stage's budget)")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--device", type=device_arg, default=None, help="cpu or cuda (default: cuda when present)")
    p.add_argument("--retrain", action="store_true", help="train even if the cache has this model")
    a = p.parse_args(argv)
    from data_synth.dataset import DatasetError

    from .checkpoint import CheckpointError
    from .distributed import teardown, world
    try:
        from .training import budget_scale
        budget_scale()                        # a bad $PURPOSER_LITE_BUDGET stops here, before any work
        out = run(a)
    except (DatasetError, CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        teardown(clean=False)
        return 1
    if world().main:
        print(json.dumps(out))
    teardown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
