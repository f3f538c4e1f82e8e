"""The post-processing optimisation of Table 2 (the step [52, 53] apply after sampling).

A decoded motion (root translation + 6D local rotations) is refined by gradient descent on

    L = w_coll  sum_points relu(-sdf(body))          collision with the furniture (per frame)
      + w_floor sum_points relu(-z)                  no body point below the floor
      + w_cont  relu(d_anchor - gap)                 contact: the final frame touches its target object
      + w_smooth |joint acceleration|^2              smoothness
      + w_skate |foot velocity|^2 where feet are low no foot skating
      + w_data  |joints - joints_0|^2                stay close to the sample

The scene is the clip's own furniture, moved into the clip frame, so the signed distance
(``data_synth.sdf``) is exact and differentiable. The paper reports that the step improves
physical plausibility slightly but makes motion stiffer (Sec. 4.2); ``experiments table2``
measures both sides of that trade-off here.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch
from tqdm.auto import tqdm

from data_synth.body_surface import surface_points
from data_synth.checks import check_motion
from data_synth.frames import boxes_to_clip
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix
from data_synth.skeleton import motion_fk
from data_synth.stats import FOOT_JOINTS



@dataclass(frozen=True)
class PostOptConfig:
    steps: int = 60
    lr: float = 3e-3
    w_coll: float = 1.0
    w_floor: float = 1.0
    w_cont: float = 10.0
    w_smooth: float = 100.0
    w_skate: float = 1.0
    w_data: float = 10.0
    contact_gap: float = 0.005    # pull the anchor frame to within 5 mm of its object
    point_stride: int = 3         # use every 3rd body-surface point in the loss (all are used by the metrics)
    batch_size: int = 32
    margin: float = 0.05          # collision terms on points within 5 cm of furniture, ...
    refresh: int = 10             # ... a set recomputed every 10 steps (the motion moves little between)

    def to_dict(self):
        return asdict(self)


def boxes_in_clip_frame(scene, frame, object_ids=None):
    """The scene's furniture boxes ``(centers, halves, yaws)`` in a clip's canonical frame."""
    c, h, y, _ = scene.box_arrays(object_ids)
    c, y = boxes_to_clip(c, y, frame)
    return c, h, y


def near_boxes(boxes, root: torch.Tensor, reach: float = 1.2):
    """Only the boxes that a body moving along ``root (T, 3)`` can touch (within ``reach`` m of
    the root's XY range); the rest cannot change the loss and would cost memory."""
    c, h, y = boxes
    if len(c) == 0:
        return boxes
    lo, hi = root[:, :2].min(0).values - reach, root[:, :2].max(0).values + reach
    r = h.norm(dim=-1, keepdim=True)
    keep = ((c[:, :2] + r >= lo) & (c[:, :2] - r <= hi)).all(-1)
    return c[keep], h[keep], y[keep]


def _pad_boxes(per_clip):
    """Stack lists of boxes into ``(B, M, ...)`` with far-away dummy boxes as padding."""
    M = max(1, max(len(c) for c, _, _ in per_clip))
    C = torch.full((len(per_clip), M, 3), 1e3)
    H = torch.full((len(per_clip), M, 3), 1e-3)
    Y = torch.zeros(len(per_clip), M)
    for b, (c, h, y) in enumerate(per_clip):
        C[b, :len(c)], H[b, :len(c)], Y[b, :len(c)] = c, h, y
    return C, H, Y


def batched_sdf(points: torch.Tensor, C, H, Y) -> torch.Tensor:
    """Signed distance (negative inside) of ``points (B, N, 3)`` to per-clip boxes ``(B, M, .)`` -> ``(B, N)``."""
    d = points[:, :, None, :] - C[:, None]                            # (B, N, M, 3)
    c, s = torch.cos(Y)[:, None], torch.sin(Y)[:, None]
    q = torch.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1).abs() - H[:, None]
    per_box = q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)
    inside = (per_box < 0).any(-1)
    return torch.where(inside, -per_box.abs().min(-1).values, per_box.min(-1).values)


def _body(root, rot6d, stride):
    joints, grot = motion_fk(root, rot6d)
    return joints, surface_points(joints, grot)[..., ::stride, :]


def optimise(ds, split: str, clip_ids, root: torch.Tensor, rot6d: torch.Tensor,
             cfg: PostOptConfig = PostOptConfig(), progress: bool = True):
    """Refine motions ``root (B, T, 3)``, ``rot6d (B, T, J, 6)``, motion b belonging to clip
    ``clip_ids[b]`` of ``ds.splits[split]`` (its room, frame and target object). Returns
    ``(root, rot6d, info)`` with the loss terms before and after."""
    root, rot6d = check_motion(root, rot6d, batched=True)
    clip_ids = [int(i) for i in clip_ids]
    if len(clip_ids) != len(root):
        raise ValueError(f"{len(root)} motions but {len(clip_ids)} clip ids")
    d = ds.splits[split]
    t0 = time.perf_counter()
    out_root, out_rot, first, last = [], [], [], []
    feet = [j for pair in FOOT_JOINTS for j in pair]
    bar = tqdm(total=len(clip_ids), desc="post-optimisation", unit="motion", disable=not progress, mininterval=1.0)
    for s in range(0, len(clip_ids), cfg.batch_size):
        ids = clip_ids[s:s + cfg.batch_size]
        scenes = [ds.scene(int(d["scene_id"][i])) for i in ids]
        frames = [d["frame"][i].tolist() for i in ids]
        r0, q0 = root[s:s + len(ids)].detach().float(), rot6d[s:s + len(ids)].detach().float()
        C, H, Y = _pad_boxes([near_boxes(boxes_in_clip_frame(sc, f), r0[b]) for b, (sc, f) in enumerate(zip(scenes, frames))])
        objs = [int(d["object_id"][i]) for i in ids]
        has_obj = torch.tensor([o >= 0 for o in objs])
        Ct, Ht, Yt = _pad_boxes([boxes_in_clip_frame(sc, f, [o]) if o >= 0 else (torch.zeros(0, 3),) * 2 + (torch.zeros(0),)
                                 for sc, f, o in zip(scenes, frames, objs)])
        with torch.no_grad():
            j0, _ = _body(r0, q0, cfg.point_stride)
        r, q = r0.clone().requires_grad_(True), q0.clone().requires_grad_(True)
        opt = torch.optim.Adam([r, q], lr=cfg.lr)
        B, T = r.shape[:2]

        active = None

        def losses(step):
            nonlocal active
            joints, pts = _body(r, q, cfg.point_stride)                        # (B, T, J, 3), (B, T, P, 3)
            flat = pts.reshape(B, -1, 3)
            if step % cfg.refresh == 0:          # which points are near furniture: only those can collide
                with torch.no_grad():
                    active = (batched_sdf(flat, C, H, Y) < cfg.margin).nonzero(as_tuple=True)
            b_of = active[0]
            sd = batched_sdf(flat[active][:, None], C[b_of], H[b_of], Y[b_of])[:, 0]
            terms = dict(coll=(-sd).clamp_min(0).sum() / (B * T),
                         floor=(-pts[..., 2]).clamp_min(0).sum(-1).mean())
            anchor = batched_sdf(pts[:, -1], Ct, Ht, Yt).min(-1).values       # (B,)
            terms["cont"] = ((anchor - cfg.contact_gap).clamp_min(0) * has_obj).sum() / B
            terms["smooth"] = (joints[:, 2:] - 2 * joints[:, 1:-1] + joints[:, :-2]).pow(2).sum(-1).mean()
            f = joints[:, :, feet]
            low = (f[:, 1:, :, 2] < 0.1).float()
            terms["skate"] = ((f[:, 1:, :, :2] - f[:, :-1, :, :2]).pow(2).sum(-1) * low).mean()
            terms["data"] = (joints - j0).pow(2).sum(-1).mean()
            total = sum(getattr(cfg, f"w_{k}") * v for k, v in terms.items())
            return total, terms

        for step in range(cfg.steps + 1):
            total, terms = losses(step)
            if step == 0:
                first.append({k: float(v.detach()) * B for k, v in terms.items()})
            if step == cfg.steps:
                last.append({k: float(v.detach()) * B for k, v in terms.items()})
                break
            opt.zero_grad(set_to_none=True)
            total.backward()
            opt.step()
        # back to proper 6D rotations (the optimiser moves the 6 numbers freely)
        out_root.append(r.detach()), out_rot.append(matrix_to_rot6d(rot6d_to_matrix(q.detach())))
        bar.update(len(ids))
    bar.close()
    n = len(clip_ids)
    mean = lambda rows: {k: sum(r[k] for r in rows) / n for k in rows[0]}
    info = dict(seconds=time.perf_counter() - t0, motions=n, loss_before=mean(first), loss_after=mean(last),
                config=cfg.to_dict())
    return torch.cat(out_root), torch.cat(out_rot), info
