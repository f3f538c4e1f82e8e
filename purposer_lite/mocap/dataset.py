"""Real motion as a dataset: windows of imported BVH takes, in the folder format that
``data_synth.dataset.load``, ``bench vq --data DIR`` and the auto-encoder's training read.

Each take stands on an empty floor: a furniture-free room sized to hold it (the scene points are its floor
and walls). Its windows are cut every ``stride`` frames; the last ``test_fraction`` of each take's frames
(at least one window long) gives the test windows, the rest the train windows, so no test frame is seen
in training. Clips are labelled ``walk`` with no object (a BVH file carries no action label; the
auto-encoder does not read labels). ``foot_contact`` marks a foot whose ankle is within 1 cm of its
standing height and moves under 0.2 m/s.

For fine-tuning on one take, :func:`take_splits` also cuts train windows from time-scaled copies of the
take's train part (:func:`time_scaled`, ``speeds``): the same movements played faster and slower, so that
a short take shows its movements at more than one tempo. The copies are made from the frames before the
first test window only, and the test windows are never scaled. What they buy depends on the pretrained
model (``docs/results/notes.md``). ``speeds=()`` turns them off. The train split also holds the :func:`mirrored` images of
all of these windows (``mirror=False`` turns them off): a movement made with one hand or foot is then also seen
made with the other (figures in :func:`take_splits`).
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from data_synth.actions import ACTIONS, Clip
from data_synth.dataset import (OBJECT_LABELS, SPLITS, DatasetConfig, _sha256, canonicalise, records_to_tensors,
                                write_dataset)
from data_synth.navigation import resample_path
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix
from data_synth.scene import Scene
from data_synth.skeleton import ANKLE_HEIGHT, JOINT_INDEX, JOINT_NAMES, forward_kinematics

from .retarget import FPS, ImportedMotion, import_bvh, resample

# playback speeds of the train part's time-scaled copies (1.6: played 1.6 times as fast); see the module docstring
SPEEDS = (0.6, 0.75, 0.9, 1.1, 1.3, 1.6)

ROOM_MARGIN = 1.0          # metres of floor between the take's farthest pelvis position and a wall
WALL_HEIGHT = 2.5
ANKLES = (JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"])


@dataclass(frozen=True)
class WindowConfig:
    frames: int = DatasetConfig.frames                     # the synthetic presets' clip length and scene points
    stride: int = 8
    test_fraction: float = 0.25
    points_per_clip: int = DatasetConfig.points_per_clip
    points_per_scene: int = DatasetConfig.points_per_scene
    crop_radius: float = DatasetConfig.crop_radius

    def validate(self):
        for k in ("frames", "stride", "points_per_clip", "points_per_scene"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{k} must be a positive integer, got {v!r}")
        if self.frames < 8 or self.frames % 2:
            raise ValueError(f"frames must be even and >= 8 (latent steps are 2 frames), got {self.frames}")
        if not 0 < self.test_fraction < 1:
            raise ValueError(f"test_fraction must be between 0 and 1, got {self.test_fraction}")


def foot_contact(joints, fps: int = FPS):
    """``(..., T, J, 3) -> (..., T, 2)`` bool (numpy or torch, as given): each ankle within 1 cm of its standing
    height and slower than 0.2 m/s (frame 0 counts as still): the labels of a motion that comes without them."""
    if isinstance(joints, torch.Tensor):
        a = joints[..., ANKLES, :]                                     # (..., T, 2, 3)
        v = torch.zeros(a.shape[:-1], dtype=a.dtype, device=a.device)
        v[..., 1:, :] = (a[..., 1:, :, :2] - a[..., :-1, :, :2]).norm(dim=-1) * fps
        return (a[..., 2] < ANKLE_HEIGHT + 0.01) & (v < 0.2)
    a = joints[..., ANKLES, :]
    v = np.zeros(a.shape[:-1])
    v[..., 1:, :] = np.linalg.norm(np.diff(a[..., :2], axis=-3), axis=-1) * fps
    return (a[..., 2] < ANKLE_HEIGHT + 0.01) & (v < 0.2)


def empty_room(motion: ImportedMotion, scene_id: int):
    """A furniture-free room around the take, and the shift ``(3,)`` that moves the take into it: ``(scene, shift)``."""
    xy = motion.root[:, :2].double().numpy()
    lo, hi = xy.min(0) - ROOM_MARGIN, xy.max(0) + ROOM_MARGIN
    size = np.maximum(hi - lo, 2.0)
    shift = np.r_[-lo + (size - (hi - lo)) / 2, 0.0]
    return Scene(scene_id, (float(size[0]), float(size[1])), WALL_HEIGHT, []), shift


def windows(n_frames: int, cfg: WindowConfig) -> dict:
    """``{split: [start frames]}`` of the windows of a take of ``n_frames`` frames."""
    if n_frames < 2 * cfg.frames:
        raise ValueError(f"a take of {n_frames} frames gives fewer than two windows of {cfg.frames} frames "
                         f"(one to train on, one to test); it needs at least {2 * cfg.frames} frames at {FPS} fps")
    n_test = max(cfg.frames, int(round(cfg.test_fraction * n_frames)))
    cut = n_frames - n_test
    train = list(range(0, cut - cfg.frames + 1, cfg.stride))
    test = list(range(cut, n_frames - cfg.frames + 1, max(1, cfg.stride // 2)))
    return dict(train=train, test=test)


def _records(motion: ImportedMotion, scene_id: int, cfg: WindowConfig, starts, rng_of, cloud_seed: int):
    """Dataset records of the windows of ``motion`` starting at ``starts`` (window k canonicalised with
    the generator ``rng_of(k)``), in an empty room around the take: ``(records, scene)``."""
    scene, shift = empty_room(motion, scene_id)
    root = motion.root.double().numpy() + shift
    joints = motion.joints.double().numpy() + shift
    rot6d = motion.rot6d.numpy()
    contact = foot_contact(joints)
    pts, labs = scene.point_cloud(cfg.points_per_scene, seed=cloud_seed)
    pts, labs = pts.numpy().astype(np.float64), labs.numpy()
    crop = DatasetConfig(name="mocap", frames=cfg.frames, points_per_clip=cfg.points_per_clip,
                         crop_radius=cfg.crop_radius)
    recs = []
    for k, s in enumerate(starts):
        sl = slice(s, s + cfg.frames)
        clip = Clip(scene_id, "walk", -1, "none", root[sl].astype(np.float32), rot6d[sl], joints[sl],
                    resample_path(root[sl, :2], cfg.frames).astype(np.float32), contact[sl],
                    np.zeros(cfg.frames, bool))
        rec = canonicalise(clip, pts, labs, crop, rng_of(k))
        rec.update(action=ACTIONS.index("walk"), object_label=OBJECT_LABELS.index("none"), object_id=-1,
                   scene_id=scene_id)
        recs.append(rec)
    return recs, scene


def window_records(motion: ImportedMotion, scene_id: int, cfg: WindowConfig, seed: int = 0):
    """The take's windows as dataset records ``{split: [record]}`` and its room description."""
    out = {}
    for split, starts in windows(len(motion.root), cfg).items():
        rng_of = lambda k, split=split: np.random.default_rng([seed, scene_id, k, split == "test"])
        out[split], scene = _records(motion, scene_id, cfg, starts, rng_of, seed)
    return out, scene.to_dict()


def time_scaled(motion: ImportedMotion, speed: float, frames: int | None = None) -> ImportedMotion:
    """``motion`` (its first ``frames`` frames, default all) played ``speed`` times as fast, at the same
    30 fps: local rotations by spherical linear interpolation, the root and the source's joints linearly
    (as :func:`.retarget.resample` does for a file's frame rate); joints by forward kinematics."""
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not 0 < speed < float("inf"):
        raise ValueError(f"speed must be a positive number, got {speed!r}")
    n = motion.frames if frames is None else frames
    if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= motion.frames:
        raise ValueError(f"frames must be an integer in [2, {motion.frames}], got {frames!r}")
    R = rot6d_to_matrix(motion.rot6d[:n].double()).numpy()
    t = np.concatenate([motion.root[:n, None].double().numpy(), motion.source[:n].double().numpy()], 1)
    R, t = resample(R, t, FPS * speed, FPS)
    rot, root = torch.from_numpy(R), torch.from_numpy(np.ascontiguousarray(t[:, 0]))
    joints = forward_kinematics(rot, root)[0]
    f32 = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)
    info = dict(motion.info, frames=len(root), seconds=round((len(root) - 1) / FPS, 4), speed=speed)
    return ImportedMotion(f32(root), f32(matrix_to_rot6d(rot)), f32(joints), f32(t[:, 1:]), info)


# our joints' mirror images: left <-> right (the body is left-right symmetric)
MIRROR_JOINTS = tuple(JOINT_INDEX[n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")]
                      for n in JOINT_NAMES)
_FLIP_Y = torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))


def mirrored(motion: ImportedMotion) -> ImportedMotion:
    """``motion`` in a mirror standing in the x-z plane: every y negated, left and right swapped.

    A local rotation ``R`` becomes ``M R M`` (``M = diag(1, -1, 1)``) on the other side's joint; because
    our rest offsets are left-right mirror images, forward kinematics of the result is the mirror image of
    the joints (a test checks 1e-5 m). The source's matched joints (``source``) are mirrored and swapped
    the same way."""
    R = _FLIP_Y @ rot6d_to_matrix(motion.rot6d.double())[:, list(MIRROR_JOINTS)] @ _FLIP_Y
    root = motion.root.double() @ _FLIP_Y
    joints = forward_kinematics(R, root)[0]
    source = motion.source.double()[:, list(MIRROR_JOINTS)] @ _FLIP_Y
    f32 = lambda a: a.to(torch.float32).contiguous()
    return ImportedMotion(f32(root), f32(matrix_to_rot6d(R)), f32(joints), f32(source),
                          dict(motion.info, mirrored=not motion.info.get("mirrored", False)))


def take_splits(motion: ImportedMotion, cfg: WindowConfig = WindowConfig(), seed: int = 0,
                speeds=SPEEDS, mirror: bool = True) -> dict:
    """The take's train and test windows as split tensors (what ``ds.train`` / ``ds.test`` hold).

    The train split holds, in this order: the take's own train windows
    (``windows(motion.frames, cfg)["train"]`` says how many); those (same length and stride) of the train
    part played at each of ``speeds`` (:func:`time_scaled`; ``()``: none); and, with ``mirror``, the
    :func:`mirrored` images of all of these. The test split is the take's own test windows, never
    scaled or mirrored.

    Mirror images double what a short take shows: a movement made with the right hand is also seen made
    with the left; with the copies they lower the held-out error of a fine-tune (``bench mocap``;
    ``docs/results/notes.md``).
    """
    cfg.validate()
    recs, _ = window_records(motion, 0, cfg, seed)
    cut = windows(motion.frames, cfg)["test"][0]          # the first test frame: the copies end before it
    images = [motion] + ([mirrored(motion)] if mirror else [])
    for m, src in enumerate(images):
        tag = 2 + 1000 * m                                  # a seed per copy for its windows' crops
        if m:                                               # the mirror image's own train windows
            recs["train"] += _records(src, 0, cfg, windows(motion.frames, cfg)["train"],
                                      lambda i, t=tag: np.random.default_rng([seed, 0, i, t + 999]), seed)[0]
        for k, v in enumerate(tuple(speeds)):
            copy = time_scaled(src, v, cut)
            starts = range(0, copy.frames - cfg.frames + 1, cfg.stride)
            recs["train"] += _records(copy, 0, cfg, starts,
                                      lambda i, t=tag + k: np.random.default_rng([seed, 0, i, t]), seed)[0]
    return {s: records_to_tensors(recs[s]) for s in SPLITS}


# the body's parts for :func:`pose_novelty` (the pelvis's rotation is the body's heading and tilt: left out)
BODY_PARTS = {
    "trunk": ("spine1", "spine2", "spine3", "neck", "head"),
    **{f"{side}_arm": tuple(f"{side}_{j}" for j in ("collar", "shoulder", "elbow", "wrist")) for side in ("left", "right")},
    **{f"{side}_leg": tuple(f"{side}_{j}" for j in ("hip", "knee", "ankle", "foot")) for side in ("left", "right")},
}


@torch.no_grad()
def pose_novelty(motion: ImportedMotion, cfg: WindowConfig = WindowConfig(), mirror: bool = True) -> dict:
    """How far the poses of a take's test windows lie from every pose of its train part, in degrees.

    For each test frame, the distance to a train frame is the mean, over a set of joints, of the angle
    between the two frames' local rotations of each joint; the figure is that distance to the nearest train
    frame. ``body``: over all joints but the pelvis at once (a pose seen as a whole); each of
    :data:`BODY_PARTS`: over that part's joints; ``each_joint``: each joint's nearest train frame found on
    its own, then the mean over the joints (so a pose made of parts seen in different frames scores 0 here
    but not in ``body``). Each gives ``mean`` and ``max`` over the test frames. The train part is the frames
    before the first test window (those the fine-tune's copies are made of) and, with ``mirror``, their
    :func:`mirrored` images, as in :func:`take_splits`; time-scaled copies add no pose of their own.

    What it tells: a test frame far from every train pose is one the fine-tune never showed the
    auto-encoder. On the CMU take of ``bench mocap``, ``body`` is 8.6 degrees on average (13.7 at most) while
    ``each_joint`` is 2.4: the joints' rotations were seen, but not together. The take kicks twice: in its
    train part with the right hand hanging (0.86-0.96 m above the floor), in its test part with the hand
    held up at 1.05 m; and the test part's kick (the ankle 0.53 m up) and raised hand (1.48 m) go higher
    than any train frame (0.45 m, 1.46 m).
    """
    cfg.validate()
    w = windows(motion.frames, cfg)
    cut, end = w["test"][0], w["test"][-1] + cfg.frames
    R = rot6d_to_matrix(motion.rot6d.double()).flatten(-2)                     # (T, J, 9)
    train = R[:cut]
    if mirror:
        train = torch.cat([train, rot6d_to_matrix(mirrored(motion).rot6d.double()).flatten(-2)[:cut]])
    test = R[cut:end]
    joints = [j for j in range(len(JOINT_NAMES)) if JOINT_NAMES[j] != "pelvis"]
    groups = {"body": joints, **{k: [JOINT_INDEX[n] for n in v] for k, v in BODY_PARTS.items()}}
    nearest = {k: [] for k in groups}
    each = []
    chunk = max(1, 2 ** 25 // (R.shape[1] * len(train)))     # test frames at a time: at most 256 MB of angles
    for s in range(0, len(test), chunk):
        te = test[s:s + chunk]
        # trace(A^T B) = 1 + 2 cos(angle) for two rotations A, B: one matrix product per joint
        ang = torch.stack([torch.rad2deg(torch.acos(((te[:, j] @ train[:, j].T - 1) / 2).clamp(-1, 1)))
                           for j in range(R.shape[1])])                         # (J, chunk, train frames)
        for k, idx in groups.items():
            nearest[k].append(ang[idx].mean(0).min(1).values)
        each.append(ang[joints].min(2).values.mean(0))
    stat = lambda v: dict(mean=round(float(torch.cat(v).mean()), 2), max=round(float(torch.cat(v).max()), 2))
    return dict(body=stat(nearest.pop("body")), each_joint=stat(each), parts={k: stat(v) for k, v in nearest.items()},
                frames=dict(train=len(train), test=len(test)), mirrored=mirror)


def bvh_files(inputs) -> list:
    """The BVH files named by ``inputs`` (files, or folders searched recursively), sorted; an error for a
    path that does not exist or a folder with none."""
    files = []
    for p in map(Path, inputs):
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.suffix.lower() == ".bvh")
            if not found:
                raise FileNotFoundError(f"{p} holds no .bvh file")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"no such file or folder: {p}")
    if not files:
        raise ValueError("no BVH file given")
    return sorted(set(files))


def import_dataset(inputs, out: str | os.PathLike, cfg: WindowConfig = WindowConfig(), joint_map=None,
                   seed: int = 0, progress: bool = True) -> Path:
    """Import every BVH file of ``inputs`` and write their windows to the dataset folder ``out``."""
    from tqdm.auto import tqdm

    cfg.validate()
    files = bvh_files(inputs)
    t0 = time.perf_counter()
    records = {s: [] for s in SPLITS}
    scenes, sources = [], []
    for i, f in enumerate(tqdm(files, desc="importing", unit="file", disable=not progress)):
        motion = import_bvh(f, joint_map=joint_map)
        recs, scene = window_records(motion, i, cfg, seed)
        for s in SPLITS:
            records[s] += recs[s]
        scenes.append(dict(scene, split="train"))     # one room holds train and test windows of its take
        sources.append(dict(file=str(f), sha256=_sha256(f)[:16], frames=motion.frames, joint_map=motion.info["joint_map"],
                            train_windows=len(recs["train"]), test_windows=len(recs["test"])))
    config = dict(name="mocap", frames=cfg.frames, stride=cfg.stride, test_fraction=cfg.test_fraction,
                  points_per_clip=cfg.points_per_clip, points_per_scene=cfg.points_per_scene,
                  crop_radius=cfg.crop_radius, joint_map=joint_map if not isinstance(joint_map, dict) else "custom",
                  sources=[s["sha256"] for s in sources])
    key = hashlib.sha256(json.dumps(dict(config=config, seed=seed), sort_keys=True).encode()).hexdigest()[:16]
    return write_dataset(out, records, scenes, config, seed, key, t0, sources=sources)
