"""From context to motion: sample index sequences, decode them, and build conditions
(paths from A*, target poses) for a chosen clip of a dataset."""
from __future__ import annotations

import numpy as np
import torch

from data_synth.frames import world_to_clip
from data_synth.locomotion import FPS
from data_synth.navigation import OccupancyGrid, resample_path

from .autoencoder import MotionVQ
from .conditioning import Conditions, conditions_from_split
from .features import FRAMES_PER_STEP
from .gpt import PurposerGPT
from .long_term import WALK_RAMP, WALK_SPEED
from .sampling import sample


@torch.no_grad()
def generate(gpt: PurposerGPT, vq: MotionVQ, cond: Conditions, k: int = 1, observed=None, seed: int | None = 0,
             temperature: float = 1.0, top_k=None):
    """Sample ``k`` motions per condition and decode them: ``root (B k, T, 3)``, ``rot6d (B k, T, J, 6)``."""
    idx = sample(gpt, cond, k=k, observed=observed, seed=seed, temperature=temperature, top_k=top_k, vq=vq)
    root, rot6d = vq.decode(idx)
    return root.cpu(), rot6d.cpu()


def clip_context(ds, split: str, i: int, vq: MotionVQ):
    """The ground-truth context of one dataset clip: ``(Conditions of batch 1, first-step indices (1, 1, G))``."""
    d = ds.splits[split]
    steps = ds.frames // vq.cfg.downsample
    cond = conditions_from_split(d, steps, idx=slice(i, i + 1), vq=vq)
    first = vq.encode(d["root"][i:i + 1, : vq.cfg.downsample], d["rot6d"][i:i + 1, : vq.cfg.downsample])
    return cond, first


def path_to_goal(scene, frame, start_xy, goal_xy, steps: int, speed: float = WALK_SPEED, fps: int = FPS, factor: int = FRAMES_PER_STEP,
                 grid: OccupancyGrid | None = None) -> torch.Tensor:
    """An A* path from ``start_xy`` to ``goal_xy`` (room coordinates) as a path condition
    ``(1, steps, 2)`` in the clip frame: one point per latent step, walked at ``speed`` m/s
    from a standing start, stopping at the goal. Raises ``PathError`` if the goal is blocked."""
    grid = grid or OccupancyGrid(scene)
    route = grid.astar(np.asarray(start_xy, float), np.asarray(goal_xy, float))
    dense = resample_path(route, 400)
    seg = np.r_[0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    t = (np.arange(steps) + 1) * factor / fps                                  # time at the end of each step
    ramp = WALK_RAMP                                                           # seconds to reach full speed
    s = np.where(t < ramp, 0.5 * speed * t**2 / ramp, speed * (t - ramp / 2))
    s = np.minimum(s, seg[-1])
    pts = np.stack([np.interp(s, seg, dense[:, 0]), np.interp(s, seg, dense[:, 1])], -1)
    return torch.tensor(world_to_clip(pts, frame), dtype=torch.float32)[None]


def move_target(cond, shift) -> "Conditions":
    """A copy of ``cond`` whose target pose (every joint, at every step of ``target_mask``) and goal are
    moved by ``shift (2,)`` metres in the clip frame. The target's indices (``target_codes``) stay: a held
    pose encodes the same wherever it is (the auto-encoder reads velocities, not positions)."""
    from dataclasses import replace

    shift = torch.as_tensor(shift, dtype=torch.float32).reshape(2)
    out = replace(cond)
    if cond.target is not None:
        B, T = cond.target.shape[:2]
        t = cond.target.view(B, T, -1, 3).clone()
        t[..., :2] += shift * cond.target_mask[..., None, None]
        out.target = t.flatten(-2)
    if cond.goal is not None:
        out.goal = cond.goal + shift
    return out


def seat_axis(ds, split: str, i: int) -> torch.Tensor:
    """The direction ``(2,)`` across the seat (or mattress) of clip ``i``'s object, in the clip's frame."""
    d = ds.splits[split]
    if int(d["object_id"][i]) < 0:
        raise ValueError(f"{split} clip {i} has no object")
    obj = ds.scene(int(d["scene_id"][i])).object(int(d["object_id"][i]))
    along = obj.surface_world("seat")[2]
    yaw = float(d["frame"][i][2])
    c, s = np.cos(-yaw), np.sin(-yaw)
    return torch.tensor([c * along[0] - s * along[1], s * along[0] + c * along[1]], dtype=torch.float32)
