"""Ground-truth statistics of a built dataset (the oracle values later models are compared to).

- ``gt_noncollision``: mean over all frames of the fraction of body-surface
  points outside the furniture (signed distance > 0) and inside the walls, as in [62] of the paper;
- ``gt_contact_002``: fraction of sit / lie clips whose final frame has a
  body-to-target-object distance below 0.02 m (HUMANISE's threshold);
- ``foot_skate``: mean horizontal speed (m/s) of a foot joint (ankle and toe)
  over consecutive frames in which it is labelled in ground contact;
- ``start_to_end_m``: per action, the 10th / 50th / 90th percentile of the horizontal
  distance from a clip's first to its last pelvis position;
- ``end_offset_std_m``: per action, the standard deviation ``[x, y]`` of the last pelvis
  position in the clip frame (first pelvis at the origin, facing +x).

The last two are the spread the models learn from: if every sit clip ended 0.57 m ahead of
its start, a target pose would say nothing that the action does not, and a model would learn
to ignore it (issue 15).
"""
from __future__ import annotations

import numpy as np
import torch

from .actions import ACTIONS
from .body_surface import surface_points
from .dataset import SyntheticDataset
from .frames import clip_to_world
from .locomotion import FPS
from .skeleton import JOINT_INDEX, motion_fk

FOOT_JOINTS = ((JOINT_INDEX["left_ankle"], JOINT_INDEX["left_foot"]), (JOINT_INDEX["right_ankle"], JOINT_INDEX["right_foot"]))


def body_surface_from_motion(root: torch.Tensor, rot6d: torch.Tensor) -> torch.Tensor:
    """``(..., T, 3)``, ``(..., T, J, 6)`` -> body surface points ``(..., T, P, 3)``."""
    joints, grot = motion_fk(root, rot6d)
    return surface_points(joints, grot)


def foot_skate(joints: torch.Tensor, foot_contact: torch.Tensor, fps: int = FPS) -> tuple[float, int]:
    """Sum-and-count form so it can be pooled: returns (mean speed m/s, number of samples).

    joints ``(B, T, J, 3)``, foot_contact ``(B, T, 2)`` bool.
    """
    total, count = 0.0, 0
    for side, ids in enumerate(FOOT_JOINTS):
        both = foot_contact[:, 1:, side] & foot_contact[:, :-1, side]          # (B, T-1)
        for j in ids:
            v = (joints[:, 1:, j, :2] - joints[:, :-1, j, :2]).norm(dim=-1) * fps
            total += float(v[both].sum())
            count += int(both.sum())
    return (total / count if count else 0.0), count


def end_spread(splits) -> dict:
    """``start_to_end_m`` and ``end_offset_std_m`` per action over the clips of ``splits``
    (a list of split dicts with ``root (N, T, 3)`` in the clip frame and ``action (N,)``)."""
    end = torch.cat([d["root"][:, -1, :2] - d["root"][:, 0, :2] for d in splits]).double()     # (N, 2)
    act = torch.cat([d["action"] for d in splits])
    dist, std = {}, {}
    for a, name in enumerate(ACTIONS):
        e = end[act == a]
        if len(e) < 2:
            continue
        q = torch.quantile(e.norm(dim=-1), torch.tensor([0.1, 0.5, 0.9], dtype=torch.float64))
        dist[name] = dict(p10=round(float(q[0]), 3), p50=round(float(q[1]), 3), p90=round(float(q[2]), 3))
        std[name] = [round(float(v), 3) for v in e.std(0)]
    return dict(start_to_end_m=dist, end_offset_std_m=std)


def dataset_stats(ds: SyntheticDataset, progress: bool = False) -> dict:
    from tqdm.auto import tqdm

    out = dict(clips=len(ds), frames=ds.frames)
    train_ids, test_ids = set(ds.scene_ids("train")), set(ds.scene_ids("test"))
    clip_scenes = {s: set(ds.splits[s]["scene_id"].tolist()) for s in ("train", "test")}
    out["train_scenes"], out["test_scenes"] = len(train_ids), len(test_ids)
    out["scenes_in_both_splits"] = len((train_ids | clip_scenes["train"]) & (test_ids | clip_scenes["test"]))
    counts = {a: 0 for a in ACTIONS}
    for d in ds.splits.values():
        for a, n in zip(*np.unique(d["action"].numpy(), return_counts=True)):
            counts[ACTIONS[a]] += int(n)
    out["clips_per_action"] = counts
    out.update(end_spread(list(ds.splits.values())))
    free_frac, n_frames, contact_ok, n_inter = 0.0, 0, 0, 0
    skate_sum, skate_n = 0.0, 0
    inter = {ACTIONS.index("sit"), ACTIONS.index("lie")}
    bar = tqdm(total=len(ds), desc="stats", unit="clip", disable=not progress, mininterval=1.0)
    for split, d in ds.splits.items():
        for i in range(len(d["action"])):
            scene = ds.scene(int(d["scene_id"][i]))
            pts = body_surface_from_motion(d["root"][i], d["rot6d"][i])         # (T, P, 3) clip frame
            pts_w = clip_to_world(pts, d["frame"][i].tolist())
            inside = scene.solid(pts_w)                                          # (T, P) furniture or walls
            free_frac += float((~inside).float().mean(dim=1).sum())
            n_frames += inside.shape[0]
            if int(d["action"][i]) in inter:
                n_inter += 1
                obj = int(d["object_id"][i])
                contact_ok += int(float(scene.sdf(pts_w[-1], [obj]).min()) < 0.02)
            bar.update(1)
        s, n = foot_skate(d["joints"], d["foot_contact"])
        skate_sum, skate_n = skate_sum + s * n, skate_n + n
    bar.close()
    out["gt_noncollision"] = free_frac / max(n_frames, 1)
    out["gt_contact_002"] = contact_ok / max(n_inter, 1)
    out["foot_skate"] = skate_sum / max(skate_n, 1)
    out["build_seconds"] = ds.build_info.get("build_seconds")
    return out
