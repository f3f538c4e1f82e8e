"""Where a take comes from: the CMU take beside the project (``../shared/mocap``, present in the
developers' checkout, not in a user's clone), or one the project writes itself."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .retarget import export_bvh

REPO = Path(__file__).resolve().parents[2]
SHARED_TAKE = "cmu_131_02.bvh"


def shared_take() -> Path | None:
    """``$PURPOSER_LITE_MOCAP`` if set, else ``../shared/mocap/cmu_131_02.bvh`` beside the repository, if it
    exists; None otherwise (and with ``PURPOSER_LITE_MOCAP=none``: what a clone without ../shared sees)."""
    env = os.environ.get("PURPOSER_LITE_MOCAP")
    if env == "none":
        return None
    for p in ([Path(env)] if env else []) + [REPO.parent / "shared" / "mocap" / SHARED_TAKE]:
        if p.is_file():
            return p
    return None


def synthetic_take(path, seconds: float = 10.0, seed: int = 0) -> Path:
    """Write a walk of ``seconds`` from ``data_synth`` (a room-free performance: start, walk, stop) as BVH,
    so that everything that reads a take runs without ../shared."""
    from data_synth.actions import generate_clip
    from data_synth.navigation import OccupancyGrid
    from data_synth.scene import generate_scene

    scene = generate_scene(3, seed=seed)
    clip = generate_clip(scene, OccupancyGrid(scene), "walk", np.random.default_rng(seed), int(round(30 * seconds)))
    return export_bvh(path, clip.root, clip.rot6d)
