"""The dataset builder: scenes + clips, split by scene, canonicalised, cached on disk.

Layout of a dataset directory::

    manifest.json   config, its hash, counts, file checksums (identical for identical builds)
    scenes.json     every room (furniture boxes, surfaces) and its split
    train.pt        tensors of the train clips (torch.save, loads with weights_only=True)
    test.pt         tensors of the test clips
    build_info.json build_seconds and when (the only file that differs between builds)

Each clip is *canonicalised* (DESIGN.md data contract): the first-frame pelvis
is above the origin and faces +x; its scene points are expressed in the same
frame and cropped around the first frame (``scene_crop``). ``frame[i] = (x0, y0, yaw0)`` maps a clip's
coordinates back to its world room (:func:`data_synth.frames.clip_to_world`).
"""
from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from .actions import ACTIONS, ActionError, generate_clip
from .checks import check_seed
from .files import atomic_write
from .frames import forward_yaw, rotate_xy, world_to_clip
from .furniture import LABELS
from .navigation import OccupancyGrid
from .scene import POINT_LABELS, Scene, SceneConfig, generate_scene

DATA_VERSION = 7     # 2: windows of varied performances, cluttered rooms, crops centred on the first frame; 3: file sizes in the manifest; 4: interaction holds at most 18 frames; 5: walks that start facing anywhere; 6: a fifth of sit / lie approaches start standing by the seat; 7: CMU-proportioned trunk, arms and hips, lying legs sloping down to the heels
OBJECT_LABELS: tuple[str, ...] = ("none",) + LABELS
SPLITS = ("train", "test")


class DatasetError(RuntimeError):
    """A dataset directory that is missing, incomplete, corrupt or from another config."""


@dataclass(frozen=True)
class DatasetConfig:
    """What to build. ``action_mix`` gives the fraction of clips per action."""

    name: str = "tiny"
    train_scenes: int = 50
    test_scenes: int = 10
    clips_per_scene: int = 50
    frames: int = 64
    points_per_clip: int = 512
    points_per_scene: int = 8192
    crop_radius: float = 3.0
    action_mix: dict = field(default_factory=lambda: {"walk": 0.3, "sit": 0.25, "stand_up": 0.15,
                                                      "lie": 0.15, "idle": 0.15})
    scene: SceneConfig = field(default_factory=SceneConfig)

    def validate(self):
        for k in ("train_scenes", "test_scenes", "clips_per_scene", "frames", "points_per_clip", "points_per_scene"):
            v = getattr(self, k)
            if not isinstance(v, int) or v <= 0:
                raise ValueError(f"DatasetConfig.{k} must be a positive integer, got {v!r}")
        if self.frames < 8 or self.frames % 2:
            raise ValueError(f"DatasetConfig.frames must be even and >= 8 (latent steps are 2 frames), got {self.frames}")
        if not self.crop_radius > 0:
            raise ValueError(f"DatasetConfig.crop_radius must be positive, got {self.crop_radius}")
        unknown = set(self.action_mix) - set(ACTIONS)
        if unknown:
            raise ValueError(f"unknown action(s) {sorted(unknown)} in action_mix; actions are {', '.join(ACTIONS)}")
        if any(v < 0 for v in self.action_mix.values()) or sum(self.action_mix.values()) <= 0:
            raise ValueError(f"action_mix weights must be >= 0 with a positive sum, got {self.action_mix}")
        self.scene.validate()

    def to_dict(self):
        d = asdict(self)
        d["scene"]["furniture"] = {k: list(v) for k, v in d["scene"]["furniture"].items()}
        d["scene"]["require"] = [list(r) if isinstance(r, tuple) else r for r in self.scene.require]
        return d

    def hash(self, seed: int) -> str:
        blob = json.dumps({"config": self.to_dict(), "seed": seed, "version": DATA_VERSION}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


PRESETS: dict[str, DatasetConfig] = {
    "debug": DatasetConfig(name="debug", train_scenes=3, test_scenes=2, clips_per_scene=10),
    "tiny": DatasetConfig(),
    "small": DatasetConfig(name="small", train_scenes=200, test_scenes=40, clips_per_scene=50),
    # HUMANISE-sized: 543 / 100 scenes, ~19.6k clips (Sec. 4.1), longer clips
    "humanise": DatasetConfig(name="humanise", train_scenes=543, test_scenes=100, clips_per_scene=30, frames=96),
}


def preset(name: str) -> DatasetConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets are {', '.join(PRESETS)}")
    return PRESETS[name]


# ---------------------------------------------------------------------------------------------
# canonical frames


def canonicalise(clip, pts_world, labels_world, cfg: DatasetConfig, rng):
    """One clip (world coordinates) as a dataset record in its canonical frame, with its scene crop."""
    frame = np.array([clip.root[0, 0], clip.root[0, 1], forward_yaw(clip.rot6d[0, 0])])
    root = world_to_clip(clip.root, frame).astype(np.float32)
    joints = world_to_clip(clip.joints, frame).astype(np.float32)
    path = world_to_clip(clip.path, frame).astype(np.float32)
    rot6d = clip.rot6d.copy()
    # the root rotation turns with the frame: R' = Rz(-yaw0) R; its two stored columns rotate in xy
    for k in (0, 3):
        rot6d[:, 0, k:k + 2] = rotate_xy(rot6d[:, 0, k:k + 2], -frame[2])
    points, labels = scene_crop(pts_world, labels_world, frame, cfg.points_per_clip, cfg.crop_radius, rng)
    return dict(root=root, rot6d=rot6d.astype(np.float32), joints=joints, path=path,
                foot_contact=clip.foot_contact, body_contact=clip.body_contact,
                points=points.astype(np.float32), point_labels=labels.astype(np.uint8),
                frame=frame.astype(np.float32))


def scene_crop(pts_world: np.ndarray, labels_world: np.ndarray, frame, n: int, radius: float, rng):
    """What a model sees of the room: ``n`` of its points ``(P, 3)`` within ``radius`` (m, in xy) of
    the clip's first pelvis position ``frame[:2]``, in the clip frame ``(x0, y0, yaw0)``; returns
    ``points (n, 3)`` and their ``labels (n,)``.

    Centred on the first frame, never on later ones (DESIGN.md data contract): a crop centred on
    the whole trajectory tells the model where the clip goes, and at generation time, where
    the future is what is sampled, no such centre exists. Training (the dataset) and generation
    (``purposer_lite.long_term``) both call this."""
    near = np.linalg.norm(pts_world[:, :2] - np.asarray(frame[:2], float), axis=1) < radius
    idx = np.flatnonzero(near)
    if len(idx) == 0:
        idx = np.arange(len(pts_world))
    pick = rng.choice(idx, n, replace=len(idx) < n)
    return world_to_clip(pts_world[pick], frame), labels_world[pick]


def _actions_for(cfg: DatasetConfig, scene_idx: int, seed: int):
    names = list(cfg.action_mix)
    w = np.array([cfg.action_mix[a] for a in names], float)
    counts = np.floor(w / w.sum() * cfg.clips_per_scene).astype(int)
    rng = np.random.default_rng([seed, scene_idx, 1])
    while counts.sum() < cfg.clips_per_scene:
        counts[rng.choice(len(names), p=w / w.sum())] += 1
    return [a for a, c in zip(names, counts) for _ in range(c)]


def build_scene(args):
    """Generate one scene and all its clips (a worker's unit of work)."""
    cfg, seed, scene_idx = args
    torch.set_num_threads(1)
    scene = generate_scene(scene_idx, seed, cfg.scene)
    grid = OccupancyGrid(scene)
    pts, labs = scene.point_cloud(cfg.points_per_scene, seed=int(np.random.default_rng([seed, scene_idx, 2]).integers(2**31)))
    pts, labs = pts.numpy().astype(np.float64), labs.numpy()
    out = []
    for k, action in enumerate(_actions_for(cfg, scene_idx, seed)):
        rng = np.random.default_rng([seed, scene_idx, 100 + k])
        try:
            clip = generate_clip(scene, grid, action, rng, cfg.frames)
        except ActionError:
            clip = generate_clip(scene, grid, "walk", rng, cfg.frames)   # the room lacks that object
        rec = canonicalise(clip, pts, labs, cfg, rng)
        rec.update(action=ACTIONS.index(clip.action), object_label=OBJECT_LABELS.index(clip.object_label),
                   object_id=clip.object_id, scene_id=scene_idx)
        out.append(rec)
    return scene.to_dict(), out


def _stack(records, key, dtype=None):
    arr = np.stack([r[key] for r in records]) if isinstance(records[0][key], np.ndarray) else np.array([r[key] for r in records])
    t = torch.from_numpy(np.ascontiguousarray(arr))
    return t.to(dtype) if dtype is not None else t


def records_to_tensors(records) -> dict:
    return dict(
        root=_stack(records, "root"), rot6d=_stack(records, "rot6d"), joints=_stack(records, "joints"),
        path=_stack(records, "path"), foot_contact=_stack(records, "foot_contact", torch.bool),
        body_contact=_stack(records, "body_contact", torch.bool), points=_stack(records, "points"),
        point_labels=_stack(records, "point_labels", torch.uint8), frame=_stack(records, "frame"),
        action=_stack(records, "action", torch.long), object_label=_stack(records, "object_label", torch.long),
        object_id=_stack(records, "object_id", torch.long), scene_id=_stack(records, "scene_id", torch.long),
    )


SPLIT_KEYS = ("root", "rot6d", "joints", "path", "foot_contact", "body_contact", "points", "point_labels", "frame",
              "action", "object_label", "object_id", "scene_id")      # what records_to_tensors writes


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _read_manifest(root: Path) -> dict:
    """``root/manifest.json``, checked for the shape a build writes, or DatasetError naming the file."""
    path = root / "manifest.json"
    if not path.exists():
        raise DatasetError(f"{root} has no manifest.json: not a dataset, or its build did not finish")
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path} is corrupt ({e})") from None
    want = dict(version=int, config=dict, seed=int, config_hash=str, clips=dict, files=dict, sizes=dict)
    if not isinstance(man, dict):
        raise DatasetError(f"{path} is corrupt: a JSON object was expected, found {type(man).__name__}")
    if man.get("version") != DATA_VERSION:       # before the other fields: an old build lacks some of them
        raise DatasetError(f"{root} was built by data version {man.get('version')}, this code reads version "
                           f"{DATA_VERSION}; rebuild it (`python -m data_synth build --out {root} --force`)")
    for k, t in want.items():
        if not isinstance(man.get(k), t):
            raise DatasetError(f"{path} is corrupt: field {k!r} should be a {t.__name__}, found {man.get(k)!r:.80}")
    need = {f"{s}.pt" for s in SPLITS} | {"scenes.json"}
    if set(man["files"]) != need or set(man["sizes"]) != need:
        raise DatasetError(f"{path} is corrupt: it should list the files {sorted(need)}, lists {sorted(man['files'])}")
    if not isinstance(man["config"].get("frames"), int):
        raise DatasetError(f"{path} is corrupt: config.frames should be an integer, found {man['config'].get('frames')!r}")
    return man


def _check_files(root: Path, man: dict, checksums: bool):
    """Every file of the manifest present, of its recorded size, and (``checksums``) of its recorded SHA-256."""
    for f, digest in man["files"].items():
        p = root / f
        if not p.is_file():
            raise DatasetError(f"{root} is incomplete: {f} is missing")
        if p.stat().st_size != man["sizes"][f]:
            raise DatasetError(f"{p} has {p.stat().st_size} bytes, its manifest says {man['sizes'][f]} "
                               f"(truncated or replaced); rebuild with `python -m data_synth build --out {root} --force`")
        if checksums and _sha256(p) != digest:
            raise DatasetError(f"{p} does not match its checksum in the manifest (corrupt or modified); "
                               f"rebuild with `python -m data_synth build --out {root} --force`")


def is_built(out, config: DatasetConfig | str = "tiny", seed: int = 0) -> bool:
    """Is there a complete dataset of this config and seed in ``out``, every file matching its checksum?

    Only such a directory is ever reused: a build that stopped part-way has no manifest (the old one is
    removed before the first file is written), and a file changed since has another checksum.
    """
    cfg = preset(config) if isinstance(config, str) else config
    out = Path(out)
    try:
        man = _read_manifest(out)
        if man["config_hash"] != cfg.hash(seed):
            return False
        _check_files(out, man, checksums=True)
        return True
    except (DatasetError, OSError):
        return False


def build(out: str | os.PathLike, config: DatasetConfig | str = "tiny", seed: int = 0, workers: int | None = None,
          progress: bool = True, force: bool = False) -> Path:
    """Build a dataset into ``out`` (or reuse the one there if its config hash matches).

    Returns the directory. ``workers`` defaults to the number of CPU cores;
    results do not depend on it (every scene and clip has its own seed).
    """
    cfg = preset(config) if isinstance(config, str) else config
    cfg.validate()
    seed = check_seed(seed)
    out = Path(out)
    key = cfg.hash(seed)
    if not force and is_built(out, cfg, seed):
        return out
    if out.exists() and not out.is_dir():
        raise DatasetError(f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    # invalidate what is there before writing anything: a build that stops part-way leaves no manifest,
    # so its files (a mix of the new and the old build's) are never reused
    (out / "manifest.json").unlink(missing_ok=True)
    t0 = time.perf_counter()
    n_scenes = cfg.train_scenes + cfg.test_scenes
    jobs = [(cfg, seed, i) for i in range(n_scenes)]
    workers = workers or min(os.cpu_count() or 1, n_scenes)
    bar = tqdm(total=n_scenes * cfg.clips_per_scene, desc=f"building {cfg.name}", unit="clip", disable=not progress)
    results = []
    if workers > 1:
        import multiprocessing as mp
        with mp.get_context("fork").Pool(workers) as pool:
            for r in pool.imap(build_scene, jobs):
                results.append(r)
                bar.update(len(r[1]))
    else:
        for j in jobs:
            results.append(build_scene(j))
            bar.update(len(results[-1][1]))
    bar.close()
    scenes = [dict(r[0], split="train" if r[0]["id"] < cfg.train_scenes else "test") for r in results]
    records = {split: [c for r in results for c in r[1] if (r[0]["id"] < cfg.train_scenes) == (split == "train")]
               for split in SPLITS}
    write_dataset(out, records, scenes, cfg.to_dict(), seed, key, t0, workers)
    return out


def write_dataset(out, records: dict, scenes: list, config: dict, seed: int, config_hash: str, t0: float,
                  workers: int = 1, **manifest_extra) -> Path:
    """Write a dataset folder from clip records (``records[split]``: dicts of the :data:`SPLIT_KEYS`
    as arrays) and scene descriptions (each with its ``split``). The manifest goes last, so a folder
    whose writing stopped part-way is never taken for a dataset. Used by :func:`build` and by
    ``purposer_lite.mocap`` (windows of real motion)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "manifest.json").unlink(missing_ok=True)
    files = {}
    for split in SPLITS:
        if not records.get(split):
            raise DatasetError(f"cannot write {out}: the {split} split has no clips")
        atomic_write(out / f"{split}.pt", lambda p, recs=records[split]: torch.save(records_to_tensors(recs), p))
        files[f"{split}.pt"] = _sha256(out / f"{split}.pt")
    atomic_write(out / "scenes.json", lambda p: p.write_text(json.dumps(scenes)))
    files["scenes.json"] = _sha256(out / "scenes.json")
    sizes = {f: (out / f).stat().st_size for f in files}
    build_seconds = time.perf_counter() - t0
    atomic_write(out / "build_info.json", lambda p: p.write_text(json.dumps(
        dict(build_seconds=round(build_seconds, 3), workers=workers, built_at=time.strftime("%Y-%m-%dT%H:%M:%S")))))
    manifest = dict(version=DATA_VERSION, config=config, seed=seed, config_hash=config_hash,
                    clips={s: len(records[s]) for s in SPLITS},
                    actions=list(ACTIONS), object_labels=list(OBJECT_LABELS), point_labels=list(POINT_LABELS),
                    files=files, sizes=sizes, **manifest_extra)
    atomic_write(out / "manifest.json", lambda p: p.write_text(json.dumps(manifest, indent=1)))  # written last
    return out


class SyntheticDataset:
    """A built dataset, loaded: ``ds.train`` / ``ds.test`` are dicts of tensors (see module doc)."""

    def __init__(self, root: str | os.PathLike, verify: bool = False):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"no dataset directory at {self.root}; build one with "
                               f"`python -m data_synth build --out {self.root} --preset tiny`")
        self.manifest = _read_manifest(self.root)
        _check_files(self.root, self.manifest, checksums=verify)
        self.splits = {}
        for split in SPLITS:
            p = self.root / f"{split}.pt"
            try:
                self.splits[split] = torch.load(p, weights_only=True)
            except Exception as e:  # torch raises many types for a damaged zip
                raise DatasetError(f"{p} is corrupt and cannot be loaded ({type(e).__name__}: {e})") from None
            d = self.splits[split]
            missing = sorted(set(SPLIT_KEYS) - set(d)) if isinstance(d, dict) else sorted(SPLIT_KEYS)
            n = {len(v) for k, v in d.items() if k in SPLIT_KEYS and isinstance(v, torch.Tensor)} if not missing else set()
            if missing or len(n) != 1 or n != {self.manifest["clips"].get(split)}:
                raise DatasetError(f"{p} does not hold a split of this format: missing {missing}, clip counts {sorted(n)}, "
                                   f"manifest says {self.manifest['clips'].get(split)}")
        sp = self.root / "scenes.json"
        try:
            scenes = json.loads(sp.read_text())
            if not isinstance(scenes, list) or not all(isinstance(d, dict) and isinstance(d.get("id"), int)
                                                       and d.get("split") in SPLITS for d in scenes):
                raise ValueError("a list of scenes, each with an integer 'id' and a 'split', was expected")
            self._scenes = {d["id"]: d for d in scenes}
        except ValueError as e:
            raise DatasetError(f"{sp} is corrupt ({e})") from None
        self.build_info = {}                # timing only: a damaged one is ignored, with a warning
        bp = self.root / "build_info.json"
        if bp.exists():
            try:
                self.build_info = json.loads(bp.read_text())
                if not isinstance(self.build_info, dict):
                    raise ValueError(f"a JSON object was expected, found {type(self.build_info).__name__}")
            except ValueError as e:
                warnings.warn(f"{bp} is unreadable ({e}); build timings unknown")
                self.build_info = {}
        self._scene_cache = {}

    train = property(lambda self: self.splits["train"])
    test = property(lambda self: self.splits["test"])

    @property
    def frames(self) -> int:
        return int(self.manifest["config"]["frames"])

    def scene(self, scene_id: int) -> Scene:
        if scene_id not in self._scenes:
            raise KeyError(f"dataset has no scene {scene_id}")
        if scene_id not in self._scene_cache:
            self._scene_cache[scene_id] = Scene.from_dict(self._scenes[scene_id])
        return self._scene_cache[scene_id]

    def scene_ids(self, split: str) -> list:
        return sorted(i for i, d in self._scenes.items() if d["split"] == split)

    def clip(self, split: str, i: int) -> dict:
        """One clip as a dict of tensors (no batch dimension), plus its labels as strings."""
        if split not in self.splits:
            raise KeyError(f"no split {split!r} in this dataset; it has {', '.join(self.splits)}")
        d = self.splits[split]
        n = len(d["action"])
        if not 0 <= i < n:
            raise IndexError(f"{split} has {n} clips, asked for clip {i}")
        c = {k: v[i] for k, v in d.items()}
        # the final (target) pose of the clip is its last frame
        c["target_root"], c["target_rot6d"], c["target_joints"] = c["root"][-1], c["rot6d"][-1], c["joints"][-1]
        c["action_name"] = ACTIONS[int(c["action"])]
        c["object_name"] = OBJECT_LABELS[int(c["object_label"])]
        return c

    def __len__(self):
        return sum(len(d["action"]) for d in self.splits.values())


def load(root, verify: bool = False) -> SyntheticDataset:
    return SyntheticDataset(root, verify=verify)


def default_cache_dir() -> Path:
    return Path(os.environ.get("PURPOSER_LITE_CACHE", Path.home() / ".cache" / "purposer-lite"))


def load_or_build(preset_name: str = "tiny", seed: int = 0, root: str | os.PathLike | None = None,
                  progress: bool = True) -> SyntheticDataset:
    """The dataset of a preset from the cache (``$PURPOSER_LITE_CACHE``), built on first use."""
    cfg = preset(preset_name)
    root = Path(root) if root is not None else default_cache_dir() / "data" / f"{cfg.name}-{cfg.hash(seed)}"
    return load(build(root, cfg, seed, progress=progress))
