"""Benchmarks that print measured figures as one JSON object::

    python -m purposer_lite.bench vq --data DIR --json       # stage 1: train + reconstruct
    python -m purposer_lite.bench gpt --data DIR --json      # stage 2: both configurations, sampled metrics
    python -m purposer_lite.bench sample --json              # KV-cache speed
    python -m purposer_lite.bench long --json                # long-term chains: per-segment errors
    python -m purposer_lite.bench mocap --bvh FILE --json    # real motion: retargeting, the auto-encoder on it
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import torch

from data_synth.checks import positive_int, seed_arg

from .training import device_arg


def speeds_arg(text: str) -> tuple:
    """``type=`` for ``--speeds``: comma-separated positive numbers, or 'none'."""
    if text.strip().lower() in ("none", ""):
        return ()
    try:
        out = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"speeds must be comma-separated numbers such as 0.8,1.25 (or none), got {text!r}") from None
    if not all(0 < v < float("inf") for v in out):
        raise argparse.ArgumentTypeError(f"speeds must be positive, got {text!r}")
    return out


def decay_arg(text: str) -> float:
    """``type=`` for ``--finetune-weight-decay``: a number >= 0."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0 <= v < float("inf"):
        raise argparse.ArgumentTypeError(f"weight decay must be a number >= 0, got {text!r}")
    return v


def seeds_arg(text: str) -> tuple:
    """``type=`` for ``--pretrain-seeds``: comma-separated seeds, each once."""
    try:
        out = tuple(seed_arg(v) for v in text.split(","))
    except argparse.ArgumentTypeError as e:
        raise argparse.ArgumentTypeError(f"seeds must be comma-separated seeds such as 1,2, got {text!r} ({e})") from None
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"seeds must differ, got {text!r}")
    return out


# the per-segment bounds a long-term motion is held to (issue 16): walk path error and target error, cm
LONG_BOUNDS_CM = dict(path=10.0, target=8.0)


def _train_efficiency(kind: str, model, ds, batch_size: int, info: dict, idx=None, vq=None) -> dict:
    """Throughput of a finished training run and its model FLOPs utilisation (see purposer_lite.throughput)."""
    import copy

    from .throughput import count_flops, efficiency, gpt_step, matmul_peak_gflops, top_operators, vq_step

    probe = copy.deepcopy(model).train()            # counting runs a backward pass: not on the trained model
    step = vq_step(probe, ds.train, batch_size) if kind == "vq" else gpt_step(probe, idx, ds.train, batch_size, vq=vq)
    steps, seconds = info["steps"], info["train_seconds"]
    out = dict(train_clips_per_s=round(steps * batch_size / seconds, 1))
    if kind != "vq":
        out["train_tokens_per_s"] = round(steps * batch_size * idx.shape[1] / seconds, 1)
    out.update(efficiency(count_flops(step), steps, seconds, matmul_peak_gflops(device=next(model.parameters()).device)))
    out["top_ops"] = top_operators(step, 6)
    return out


def bench_vq(args) -> dict:
    from data_synth.dataset import load

    from .autoencoder import VQConfig
    from .evaluate import reconstruction_at_interactions, reconstruction_quality
    from .train_vq import VQTrainConfig, evaluate_vq, pretrained_vq

    ds = load(args.data)
    train = VQTrainConfig() if args.steps is None else replace(VQTrainConfig(), steps=args.steps)
    train = replace(train, seed=args.seed)
    torch.manual_seed(args.seed)
    model, info = pretrained_vq(ds, VQConfig(), train, progress=not args.json, retrain=True, device=args.device)
    ev = evaluate_vq(model, ds.test)
    speed = _train_efficiency("vq", model, ds, train.batch_size, info)
    return dict(train_seconds=round(info["train_seconds"], 2), steps=info["steps"], **speed,
                test_mpjpe_cm=round(ev["mpjpe_cm"], 3), test_root_err_cm=round(ev["root_err_cm"], 3),
                perplexity_per_book=[round(p, 2) for p in ev["perplexity_per_book"]],
                codes_used_frac=[round(u, 3) for u in ev["codes_used_frac"]],
                dead_code_resets=info["dead_code_resets"], device=str(next(model.parameters()).device),
                batch_size=train.batch_size, interaction_weight=train.interaction_weight,
                # the test sit / lie clips rebuilt: the ceiling under the GPTs' target error and contact
                test_interactions=reconstruction_at_interactions(model, ds),
                # how the reconstructions of the test clips move, beside the clips themselves
                recon_quality=reconstruction_quality(model, ds),
                loss_weights=train.weights,
                threads=torch.get_num_threads(), checkpoint=info["path"])


def bench_mocap(args) -> dict:
    """Import a BVH take, measure the retargeting, and the tiny auto-encoder (trained on synthetic motion)
    reconstructing its windows, before and after a short fine-tune on the take's train windows."""
    import time

    from data_synth.dataset import load_or_build

    from .metrics import foot_skate
    from .mocap.dataset import SPEEDS, WindowConfig, pose_novelty, take_splits, windows
    from .mocap.retarget import import_bvh, retarget_error
    from .train_vq import FINETUNE_WEIGHT_DECAY, evaluate_vq, finetune_vq, pretrained_vq

    t0 = time.perf_counter()
    wd = FINETUNE_WEIGHT_DECAY if args.finetune_weight_decay is None else args.finetune_weight_decay
    motion = import_bvh(args.bvh, joint_map=args.map)
    import_s = time.perf_counter() - t0
    rt = retarget_error(motion)
    speeds = SPEEDS if args.speeds is None else args.speeds
    splits = take_splits(motion, WindowConfig(), seed=args.seed, speeds=speeds, mirror=args.mirror)
    own = len(windows(motion.frames, WindowConfig())["train"])     # the take's own train windows come first
    ds = load_or_build("tiny", progress=not args.json)
    vq, vinfo = pretrained_vq(ds, progress=not args.json, device=args.device)
    every = {k: torch.cat([splits["train"][k][:own], splits["test"][k]]) for k in ("root", "rot6d", "joints")}
    before_all, before_test = evaluate_vq(vq, every), evaluate_vq(vq, splits["test"])
    t1 = time.perf_counter()
    tuned, info = finetune_vq(vq, splits["train"], steps=args.finetune_steps, seed=args.seed, progress=not args.json,
                              weight_decay=wd)
    finetune_s = time.perf_counter() - t1
    after_test = evaluate_vq(tuned, splits["test"])
    after_train = evaluate_vq(tuned, {k: v[:own] for k, v in splits["train"].items()})
    extra = {}
    if speeds or args.mirror:   # the same fine-tune on the take's own windows only: what the copies add
        alone, _ = finetune_vq(vq, {k: v[:own] for k, v in splits["train"].items()}, steps=args.finetune_steps,
                               seed=args.seed, progress=not args.json, weight_decay=wd)
        extra.update(mpjpe_cm_finetuned_own_windows_only=round(evaluate_vq(alone, splits["test"])["mpjpe_cm"], 3))
    if args.pretrain_seeds:     # the same fine-tune from auto-encoders pretrained with other seeds: the spread
        extra.update(pretraining_seeds=_over_pretraining(args, ds, splits, wd, after_test["mpjpe_cm"]))
    return dict(file=str(args.bvh), joint_map=motion.info["joint_map"], source_fps=motion.info["source_fps"],
                frames=motion.frames, seconds=motion.info["seconds"], import_seconds=round(import_s, 3),
                retarget_err_cm=round(rt["retarget_err_cm"], 3), bone_dir_err_deg=round(rt["bone_dir_err_deg"], 4),
                proportions_err_cm=round(rt["proportions_err_cm"], 3),
                retarget_per_joint_cm=rt["per_joint_cm"], foot_skate=round(foot_skate(motion.joints[None]), 4),
                windows=dict(train=own, test=len(splits["test"]["root"]), frames=WindowConfig().frames,
                             train_copies=len(splits["train"]["root"]) - own, speeds=list(speeds),
                             mirrored=args.mirror),
                mpjpe_cm=round(before_all["mpjpe_cm"], 3), mpjpe_cm_test_windows=round(before_test["mpjpe_cm"], 3),
                mpjpe_cm_finetuned=round(after_test["mpjpe_cm"], 3),
                mpjpe_cm_finetuned_train_windows=round(after_train["mpjpe_cm"], 3),
                **extra,
                mpjpe_cm_finetuned_per_joint={k: round(v, 2) for k, v in after_test["per_joint_cm"].items()},
                test_pose_novelty_deg=pose_novelty(motion, WindowConfig(), mirror=args.mirror),
                finetune=dict(steps=info["steps"], batch_size=info["config"]["batch_size"], lr=info["config"]["lr"],
                              weight_decay=info["weight_decay"],
                              normaliser="refitted to the take" if info["refit_normalizer"] else "kept",
                              seconds=round(finetune_s, 2),
                              on="the take's train windows (its first 75% of frames)"
                                 + (f" and those of the same frames played at speeds {', '.join(map(str, speeds))}"
                                    if speeds else "")
                                 + (", and the mirror images of all of these" if args.mirror else ""),
                              measured_on="its test windows (the last 25%)"),
                vq_checkpoint=vinfo["path"], threads=torch.get_num_threads())


def _over_pretraining(args, ds, splits, wd: float, default_err: float) -> dict:
    """``mpjpe_cm_finetuned`` from the default auto-encoder and from those pretrained with each of
    ``args.pretrain_seeds`` (the same config, on ``ds``; trained and cached on first use), each fine-tuned as
    the default one is. One pretraining is one draw, and the figure varies from one to the next
    (``docs/results/notes.md``)."""
    import statistics

    from .train_vq import VQTrainConfig, evaluate_vq, finetune_vq, pretrained_vq

    base = VQTrainConfig()
    seeds, errs = [base.seed], [default_err]
    for s in args.pretrain_seeds:
        if s == base.seed:
            continue
        vq, _ = pretrained_vq(ds, train=replace(base, seed=s), progress=not args.json, device=args.device)
        tuned, _ = finetune_vq(vq, splits["train"], steps=args.finetune_steps, seed=args.seed,
                               progress=not args.json, weight_decay=wd)
        seeds.append(s)
        errs.append(evaluate_vq(tuned, splits["test"])["mpjpe_cm"])
    return dict(seeds=seeds, mpjpe_cm_finetuned=[round(e, 3) for e in errs], mean=round(statistics.fmean(errs), 3),
                std=round(statistics.stdev(errs), 3) if len(errs) > 1 else 0.0, min=round(min(errs), 3),
                max=round(max(errs), 3), finetune_seed=args.seed)


def bench_gpt(args) -> dict:
    import time

    from data_synth.dataset import load

    from .evaluate import condition_following, evaluate_gpt
    from .gpt import GPTConfig
    from .train_gpt import GPTTrainConfig, encode_split, pretrained_gpt
    from .train_vq import pretrained_vq

    ds = load(args.data)
    vq, vinfo = pretrained_vq(ds, progress=not args.json, device=args.device)   # cached by `bench vq` or a notebook
    steps = {} if args.steps is None else dict(steps=args.steps)
    idx = encode_split(vq, ds.train)
    test_idx = encode_split(vq, ds.test)
    res, seconds, steps_of = {}, 0.0, {}
    for name in ("locomotion", "interaction"):
        train = GPTTrainConfig.named(name, seed=args.seed, **steps)
        steps_of[name] = train.steps
        gpt, info = pretrained_gpt(ds, vq, vinfo["path"], getattr(GPTConfig, name)(), train, idx=idx,
                                   progress=not args.json, retrain=True, desc=name, device=args.device)
        seconds += info["train_seconds"]
        speed = _train_efficiency("gpt", gpt, ds, train.batch_size, info, idx=idx, vq=vq)
        t0 = time.perf_counter()
        # each model on the clips it was trained for (the locomotion model: walks and idles)
        res[name] = dict(evaluate_gpt(gpt, vq, ds, idx=test_idx, seed=args.seed, actions=gpt.cfg.train_actions),
                         **condition_following(gpt, vq, ds, seed=args.seed),
                         train_seconds=info["train_seconds"], eval_seconds=time.perf_counter() - t0, **speed)
    loco, inter = res["locomotion"], res["interaction"]
    # how each model's samples move, on the clips it is for (locomotion: walks; interaction: sit / lie)
    quality = dict(locomotion=loco["quality"]["by_kind"]["walk"], interaction=inter["quality"]["by_kind"]["sit_lie"])
    r = lambda v: round(v, 4) if isinstance(v, float) else v
    return dict(train_seconds=round(seconds, 2),
                train_clips_per_s=round(sum(steps_of.values()) * train.batch_size / seconds, 1),
                train_tokens_per_s=round(sum(steps_of.values()) * train.batch_size * idx.shape[1] / seconds, 1),
                model_flops_per_step=loco["model_flops_per_step"], matmul_peak_gflops=loco["matmul_peak_gflops"],
                mfu=round((loco["mfu"] * loco["train_seconds"] + inter["mfu"] * inter["train_seconds"]) / seconds, 4),
                test_nll=round((loco["nll"] + inter["nll"]) / 2, 4),
                path_err_cm=r(loco["path_err_cm"]),
                target_err_cm=r(inter["target_err_cm_interactions"]),
                target_err_cm_all_clips=r(inter["target_err_cm"]),
                noncollision=r((loco["noncollision"] + inter["noncollision"]) / 2),
                contact_002=r(inter["contact_002"]),
                apd=r(inter["apd"]),
                target_follow_slope=r(inter["target_follow_slope"]), target_follow_lateral_cm=r(inter["target_follow_lateral_cm"]),
                target_follow_slope_by_start=inter["target_follow_slope_by_start"],
                goal_follow_slope=r(loco["goal_follow_slope"]), goal_follow_lateral_cm=r(loco["goal_follow_lateral_cm"]),
                sample_quality=quality,
                locomotion={k: r(v) for k, v in loco.items()}, interaction={k: r(v) for k, v in inter.items()},
                steps=steps_of, test_clips=len(test_idx), vq_checkpoint=vinfo["path"])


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
                      target_mask=mask, target_codes=torch.where(mask[..., None], torch.randint(0, cfg.codes, (1, T, cfg.groups)), -1))
    first = torch.randint(0, cfg.codes, (1, 1, cfg.groups))

    def run(cache):
        t0 = time.perf_counter()
        idx = sample(gpt, cond, k=args.k, observed=first, use_cache=cache, seed=0, vq=vq)
        root, rot = vq.decode(idx)
        assert root.shape == (args.k, frames, 3)
        return time.perf_counter() - t0

    run(True), run(False)                                          # warm-up
    cached = statistics.median(run(True) for _ in range(args.repeats))
    nocache = statistics.median(run(False) for _ in range(args.repeats))
    return dict(sample_seconds_cached=round(cached, 4), sample_seconds_nocache=round(nocache, 4),
                speedup=round(nocache / cached, 2), k=args.k, frames=frames, repeats=args.repeats,
                threads=torch.get_num_threads(), includes="sampling 32 latent steps + decoding to 64 frames")


LONG_COMMANDS = ("sit:chair,sit:couch,lie:couch", "sit:chair,lie:bed", "lie:bed,sit:chair", "sit:couch,sit:chair",
                 "lie:couch,sit:chair", "sit:bed,lie:bed")


def bench_long(args) -> dict:
    """Long-term motions (Sec. 3.5) for several command lists in test rooms, with the demo's models:
    per-segment path / target errors by kind, seam jumps, contact, time."""
    import statistics
    import time

    from data_synth.dataset import load, load_or_build

    from .demo import demo_models, motion_report, pick_scene, start_motion
    from .long_term import CommandError, LongTermConfig, generate_long_term, parse_commands

    ds = load(args.data) if args.data else load_or_build("tiny", progress=not args.json)
    vq, gpts, targets = demo_models(ds, progress=not args.json)
    config = LongTermConfig(candidates=args.candidates)
    runs, errs, seconds, samples, n_segments, touched = [], {}, [], 0, 0, []
    for i in range(args.lists):
        commands, seed = LONG_COMMANDS[i % len(LONG_COMMANDS)], args.seed + i
        cmds = parse_commands(commands)
        try:
            scene = pick_scene(ds, cmds, seed)
        except CommandError:
            continue
        torch.manual_seed(seed)
        t0 = time.perf_counter()
        motion = generate_long_term(scene, cmds, vq, gpts["locomotion"], gpts["interaction"], targets,
                                    start=start_motion(scene, seed), config=config, seed=seed)
        seconds.append(time.perf_counter() - t0)
        rep = motion_report(ds, scene, motion)
        for s in rep["segments"]:
            if "path_err_cm" in s:
                errs.setdefault("path_walk", []).append(s["path_err_cm"])
            if "target_err_cm" in s:
                errs.setdefault(f"target_{s['action']}", []).append(s["target_err_cm"])
        touched += [s["contact_002"] for s in rep["segments"] if "contact_002" in s]
        samples += sum(s["samples"] for s in rep["segments"])
        n_segments += len(rep["segments"])
        runs.append(dict(commands=commands, seed=seed, scene_id=scene.id, seam_jump_ratio=rep["seam_jump_ratio"],
                         frame_jump_ratio_max=rep["frame_jump_ratio_max"], jump_frames_over_3x=rep["jump_frames_over_3x"],
                         frames=rep["frames"], foot_skate=rep["foot_skate"], jerk_ratio=rep["jerk_ratio"],
                         heading_ratio=rep["quality"].get("heading_ratio"),
                         contact=rep["contact"], noncollision=rep["noncollision"], segments=len(rep["segments"])))
    if not runs:
        raise ValueError("no test room can carry out any of the command lists")
    def bound(kind):
        return LONG_BOUNDS_CM["path" if kind == "path_walk" else "target"]
    summary = {k: dict(mean=round(statistics.mean(v), 2), median=round(statistics.median(v), 2), max=round(max(v), 2),
                       n=len(v), within_bound=round(sum(x <= bound(k) for x in v) / len(v), 3))
               for k, v in sorted(errs.items())}
    all_t = [x for k, v in errs.items() if k.startswith("target_") for x in v]
    inside = [x <= bound(k) for k, v in errs.items() for x in v]
    contacts = [r["contact"] for r in runs if r["contact"] is not None]
    return dict(lists=len(runs), candidates=args.candidates, samples_per_segment_mean=round(samples / max(n_segments, 1), 2),
                path_err_cm_mean=summary.get("path_walk", {}).get("mean"), path_err_cm_max=summary.get("path_walk", {}).get("max"),
                target_err_cm_mean=round(statistics.mean(all_t), 2), target_err_cm_max=round(max(all_t), 2),
                seam_jump_ratio_max=max(r["seam_jump_ratio"] for r in runs),
                frame_jump_ratio_max=max(r["frame_jump_ratio_max"] for r in runs),
                jump_frames_over_3x=sum(r["jump_frames_over_3x"] for r in runs), frames=sum(r["frames"] for r in runs),
                # how the chains move, frame-weighted over the lists, beside the dataset's test clips
                foot_skate=round(sum(r["foot_skate"] * r["frames"] for r in runs) / sum(r["frames"] for r in runs), 4),
                jerk_ratio=round(sum(r["jerk_ratio"] * r["frames"] for r in runs) / sum(r["frames"] for r in runs), 3),
                heading_ratio_max=max(r["heading_ratio"] for r in runs),
                contact=round(statistics.mean(contacts), 3) if contacts else None,
                # the lists' shares above weigh a list of one interaction like one of three; pooled, every segment alike
                interactions=len(touched), contact_segments=round(sum(touched) / len(touched), 3) if touched else None,
                noncollision=round(statistics.mean(r["noncollision"] for r in runs), 4),
                generate_seconds_median=round(statistics.median(seconds), 2),
                segments_within_bound=round(sum(inside) / len(inside), 3), segments_outside_bound=len(inside) - sum(inside),
                by_kind=summary, runs=runs,
                bounds_cm=dict(LONG_BOUNDS_CM))


def main(argv=None, prog: str = "python -m purposer_lite.bench") -> int:
    p = argparse.ArgumentParser(prog=prog, description="purposer-lite benchmarks")
    sub = p.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("vq", help="train the motion auto-encoder with a fixed seed and budget, evaluate on test scenes")
    v.add_argument("--data", required=True, help="dataset directory (python -m data_synth build --out DIR)")
    v.add_argument("--steps", type=positive_int, default=None, help="training steps (default: the VQTrainConfig budget)")
    v.add_argument("--seed", type=seed_arg, default=0)
    v.add_argument("--device", type=device_arg, default=None, help="cpu or cuda (default: cuda when present)")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    gp = sub.add_parser("gpt", help="train the locomotion and interaction GPTs (fixed seed and budget), evaluate on test scenes")
    gp.add_argument("--data", required=True, help="dataset directory")
    gp.add_argument("--steps", type=positive_int, default=None, help="training steps per configuration")
    gp.add_argument("--seed", type=seed_arg, default=0)
    gp.add_argument("--device", type=device_arg, default=None, help="cpu or cuda (default: cuda when present)")
    gp.add_argument("--json", action="store_true")
    sp = sub.add_parser("sample", help="time K samples of 64 frames with and without the KV cache")
    sp.add_argument("--k", type=positive_int, default=20)
    sp.add_argument("--repeats", type=positive_int, default=5)
    sp.add_argument("--seed", type=seed_arg, default=0)
    sp.add_argument("--json", action="store_true")
    lp = sub.add_parser("long", help="long-term chains in test rooms: per-segment path and target errors")
    lp.add_argument("--data", default=None, help="dataset directory (default: the tiny preset, built if missing)")
    lp.add_argument("--lists", type=positive_int, default=6, help="command lists to run (cycling through a fixed set)")
    lp.add_argument("--candidates", type=positive_int, default=4, help="samples per clip, the best one is kept (LongTermConfig)")
    lp.add_argument("--seed", type=seed_arg, default=0)
    lp.add_argument("--json", action="store_true")
    mp = sub.add_parser("mocap", help="import a BVH take: retargeting error, foot skating, the tiny auto-encoder on it")
    mp.add_argument("--bvh", required=True, help="a BVH file (e.g. ../shared/mocap/cmu_131_02.bvh)")
    mp.add_argument("--map", default=None, help="joint-name map (default: the built-in map that fits the file)")
    mp.add_argument("--finetune-steps", type=positive_int, default=300, help="fine-tuning steps on the take's train windows")
    mp.add_argument("--finetune-weight-decay", type=decay_arg, default=None,
                    help="AdamW weight decay of the fine-tune (default: purposer_lite.train_vq.FINETUNE_WEIGHT_DECAY; 0: none)")
    mp.add_argument("--pretrain-seeds", type=seeds_arg, default=(),
                    help="also fine-tune auto-encoders pretrained with these seeds (comma-separated; trained and "
                         "cached on first use, minutes each) and report the spread under pretraining_seeds")
    mp.add_argument("--no-mirror", dest="mirror", action="store_false",
                    help="fine-tune without the mirror images of the train windows")
    mp.add_argument("--speeds", type=speeds_arg, default=None,
                    help="also fine-tune on the take's train part played at these speeds, comma-separated "
                         "(default: purposer_lite.mocap.dataset.SPEEDS; 'none': the take's own windows only)")
    mp.add_argument("--seed", type=seed_arg, default=0)
    mp.add_argument("--device", type=device_arg, default=None, help="cpu or cuda (default: cuda when present)")
    mp.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    from data_synth.dataset import DatasetError

    from .checkpoint import CheckpointError
    try:
        from .training import budget_scale
        budget_scale()                        # a bad $PURPOSER_LITE_BUDGET stops here, before any work
        out = {"vq": bench_vq, "gpt": bench_gpt, "sample": bench_sample, "long": bench_long, "mocap": bench_mocap}[a.cmd](a)
    except (DatasetError, CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(out) if a.json else "\n".join(f"{k:>22}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
