"""The main job: ``python -m purposer_lite demo --out DIR [--commands "sit:chair,lie:bed"] [--seed S]``.

Builds the tiny dataset if missing, trains or reuses the tiny models (auto-encoder,
locomotion and interaction GPTs, target-pose model), generates one long-term motion in
a test room, and writes ``motion.html`` (offline 3D viewer), ``motion.gif``, ``motion.bvh``
(for Blender, Maya and other BVH readers: :mod:`purposer_lite.mocap`) and ``metrics.json``.
"""
from __future__ import annotations

import json
import time

import numpy as np
import torch

from data_synth.actions import generate_clip
from data_synth.checks import check_seed
from data_synth.dataset import load_or_build
from data_synth.files import atomic_write_text, check_writable
from data_synth.locomotion import FPS
from data_synth.navigation import OccupancyGrid
from data_synth.stats import body_surface_from_motion

from . import metrics
from .export import export_gif, export_html
from .features import motion_joints
from .gpt import GPTConfig
from .long_term import CommandError, check_names, generate_long_term, parse_commands, resolve
from .mocap import export_bvh
from .targets import pretrained_targets
from .train_gpt import GPTTrainConfig, pretrained_gpt
from .train_vq import pretrained_vq

DEFAULT_COMMANDS = "sit:chair,sit:couch,lie:couch"   # Figure 1's 'sit on table, sit on couch, lie on couch'


def frame_jump_p99(ds) -> float:
    """The dataset's 99th-percentile per-joint frame-to-frame jump (metres)."""
    return metrics.data_jump_p99(ds.train["joints"])


def data_quality(ds) -> dict:
    """:func:`metrics.motion_quality` of the dataset's test clips, every kind together: what a long motion,
    which walks, sits and lies, is compared to (computed once per dataset object)."""
    if getattr(ds, "_quality", None) is None:
        d = ds.test
        ds._quality = metrics.motion_quality(d["root"], d["rot6d"], jump_p99=frame_jump_p99(ds))
    return ds._quality


def pick_scene(ds, commands, seed):
    """A test room that has every commanded object (the first one, in a seeded order)."""
    ids = ds.scene_ids("test")
    order = np.random.default_rng(seed).permutation(ids)
    errors = []
    for sid in order:
        try:
            resolve(ds.scene(int(sid)), commands)
            return ds.scene(int(sid))
        except CommandError as e:
            errors.append(str(e))
    raise CommandError(f"no test room can carry out {commands}: {errors[0]}")


def demo_models(ds, progress: bool = True, device=None):
    """The main job's models, trained once and then read from the cache: the auto-encoder, the
    locomotion and interaction GPTs (``{name: model}``) and the target-pose model (small: on the CPU).
    ``device``: where the auto-encoder and the GPTs train and run (default: CUDA when present)."""
    vq, vinfo = pretrained_vq(ds, progress=progress, device=device)
    gpts = {name: pretrained_gpt(ds, vq, vinfo["path"], getattr(GPTConfig, name)(), GPTTrainConfig.named(name),
                                 progress=progress, desc=name, device=device)[0] for name in ("locomotion", "interaction")}
    targets, _ = pretrained_targets(ds, progress=progress)
    return vq, gpts, targets


def start_motion(scene, seed: int):
    """Where a long-term motion begins: the first 2 frames of an idle clip at a free spot of the room."""
    start = generate_clip(scene, OccupancyGrid(scene), "idle", np.random.default_rng(seed), frames=8)
    return start.root[:2], start.rot6d[:2]


def motion_report(ds, scene, motion) -> dict:
    """Metrics of a long-term motion: seam jumps against the dataset's 99th-percentile frame jump,
    the same ratio over every frame (``frame_jump_ratio_max``; the dataset's own clips stay under 3, so
    ``jump_frames_over_3x`` counts frames where a joint jumps as the data never does, seams or not),
    non-collision, contact of the sit / lie segments, and per-segment path and target errors."""
    joints = motion_joints(motion.root[None], motion.rot6d[None])[0]
    jumps = (joints[1:] - joints[:-1]).norm(dim=-1).max(-1).values                 # (T-1,) largest joint jump
    p99 = frame_jump_p99(ds)
    seam = [float(jumps[s - 1]) for s in motion.seams if s > 0]
    pts = body_surface_from_motion(motion.root, motion.rot6d)
    segs = []
    for s in motion.segments:
        rec = dict(command=s.command, kind=s.kind, action=s.action, frames=[s.start, s.end], object_id=s.object_id)
        if s.path is not None:
            rec.update(path=np.round(s.path, 3).tolist(), path_err_cm=round(s.path_err_cm, 2))
        if s.target is not None:
            rec.update(target_root=np.round(s.target[0].numpy(), 3).tolist(), target_err_cm=round(s.target_err_cm, 2))
            if s.action in ("sit", "lie"):
                d = float(metrics.min_distance(scene, pts[s.end - 1:s.end], [s.object_id])[0])
                rec.update(final_distance_m=round(d, 4), contact_002=d < metrics.CONTACT_M)
        rec["samples"] = s.samples
        segs.append(rec)
    inter = [s for s in segs if "contact_002" in s]
    q = metrics.beside_data(metrics.motion_quality(motion.root, motion.rot6d, jump_p99=p99), data_quality(ds))
    quality = {k: round(v, 5) if isinstance(v, float) else v for k, v in q.items()}
    return dict(frames=len(motion.root), seconds_of_motion=round(len(motion.root) / FPS, 2),
                foot_skate=quality["foot_skate"], jerk_ratio=quality.get("jerk_ratio"), quality=quality,
                seam_jump_cm=round(100 * max(seam), 3) if seam else 0.0,
                seam_jumps_cm=[round(100 * v, 3) for v in seam],
                dataset_p99_jump_cm=round(100 * p99, 3),
                seam_jump_ratio=round(max(seam) / p99, 3) if seam else 0.0,
                frame_jump_ratio_max=round(float(jumps.max()) / p99, 3) if len(jumps) else 0.0,
                jump_frames_over_3x=int((jumps > 3 * p99).sum()),
                noncollision=round(float(metrics.noncollision(scene, pts).mean()), 4),
                contact=round(sum(s["contact_002"] for s in inter) / len(inter), 3) if inter else None,
                samples_per_segment_mean=round(sum(s["samples"] for s in segs) / max(len(segs), 1), 2),
                segments=segs)


def run_demo(out, commands=DEFAULT_COMMANDS, seed: int = 0, scene_id=None, progress=True, log=print,
             device=None) -> dict:
    t0 = time.perf_counter()
    cmds = check_names(parse_commands(commands))
    seed = check_seed(seed)
    out = check_writable(out)                 # before minutes of training, not after
    log("[1/5] dataset")
    ds = load_or_build("tiny", progress=progress)
    if scene_id is not None and int(scene_id) not in ds.scene_ids("test"):
        t = ds.scene_ids("test")
        rooms = f"{t[0]}-{t[-1]}" if t == list(range(t[0], t[-1] + 1)) else str(t)
        raise ValueError(f"--scene {scene_id} is not a test room (the models were trained on the others); "
                         f"test rooms are {rooms}")
    scene = ds.scene(int(scene_id)) if scene_id is not None else pick_scene(ds, cmds, seed)
    resolve(scene, cmds)
    log("[2/5] models (trained once, then reused from the cache)")
    vq, gpts, targets = demo_models(ds, progress, device)
    log(f"[3/5] generating {cmds} in test room {scene.id} ({scene.describe_objects()})")
    torch.manual_seed(seed)
    motion = generate_long_term(scene, cmds, vq, gpts["locomotion"], gpts["interaction"], targets,
                                start=start_motion(scene, seed), seed=seed)
    log("[4/5] metrics")
    res = dict(commands=commands, seed=seed, scene_id=scene.id, **motion_report(ds, scene, motion))
    log("[5/5] writing motion.html, motion.gif, motion.bvh, metrics.json")
    paths = [s.path for s in motion.segments if s.path is not None]
    ghosts = [(s.target[0], s.target[1]) for s in motion.segments if s.target is not None and s.action in ("sit", "lie")]
    export_html(out / "motion.html", scene, motion.root, motion.rot6d, paths=paths, ghosts=ghosts,
                title=f"purposer-lite: {commands} in room {scene.id}")
    export_gif(out / "motion.gif", scene, motion.root, motion.rot6d, every=4, paths=paths, title=commands)
    export_bvh(out / "motion.bvh", motion.root, motion.rot6d)
    res["total_seconds"] = round(time.perf_counter() - t0, 1)
    atomic_write_text(out / "metrics.json", json.dumps(res, indent=1))
    return res
