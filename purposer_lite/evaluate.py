"""Sampling-based evaluation of a conditioned GPT on clips from test scenes."""
from __future__ import annotations

import torch

from data_synth.actions import ACTIONS
from data_synth.dataset import clip_to_world
from data_synth.stats import body_surface_from_motion

from . import metrics
from .autoencoder import MotionVQ
from .conditioning import conditions_from_split
from .features import motion_joints
from .gpt import PurposerGPT
from .sampling import sample
from .train_gpt import encode_split

INTERACTIONS = (ACTIONS.index("sit"), ACTIONS.index("lie"))


@torch.no_grad()
def decode(vq: MotionVQ, idx: torch.Tensor, batch_size: int = 256):
    roots, rots = [], []
    for s in range(0, len(idx), batch_size):
        r, q = vq.decode(idx[s:s + batch_size].to(next(vq.parameters()).device))
        roots.append(r.cpu()), rots.append(q.cpu())
    return torch.cat(roots), torch.cat(rots)


@torch.no_grad()
def physics(ds, split: str, clip_ids, root, rot6d, threshold: float = 0.02):
    """Per clip: mean non-collision over frames, and contact of the final frame with the target object."""
    d = ds.splits[split]
    nonc, cont = [], []
    for j, i in enumerate(clip_ids):
        scene = ds.scene(int(d["scene_id"][i]))
        pts = clip_to_world(body_surface_from_motion(root[j], rot6d[j]), d["frame"][i].tolist())
        nonc.append(float(metrics.noncollision(scene, pts).mean()))
        obj = int(d["object_id"][i])
        cont.append(bool(metrics.contact(scene, pts[-1:], threshold, [obj])[0]) if obj >= 0 else None)
    return nonc, cont


@torch.no_grad()
def evaluate_gpt(gpt: PurposerGPT, vq: MotionVQ, ds, split: str = "test", first_pose: bool = True,
                 apd_cases: int = 10, apd_k: int = 20, seed: int = 0, temperature: float = 1.0, top_k=None,
                 idx: torch.Tensor | None = None) -> dict:
    """NLL, path and target errors, physics and APD of samples, one per test clip (K=20 for APD)."""
    gpt.eval(), vq.eval()
    data = ds.splits[split]
    idx = encode_split(vq, data) if idx is None else idx
    steps = idx.shape[1]
    cond = conditions_from_split(data, steps)
    dev = next(gpt.parameters()).device
    nll = []
    for s in range(0, len(idx), 256):
        sl = slice(s, s + 256)
        nll.append(float(gpt.nll(idx[sl].to(dev), cond.index(sl).to(dev), skip=1 if first_pose else 0)) * len(idx[sl]))
    out = dict(nll=sum(nll) / len(idx))
    observed = idx[:, :1] if first_pose else None
    torch.manual_seed(seed)
    smp = torch.cat([sample(gpt, cond.index(slice(s, s + 256)), k=1, seed=seed + s,
                            observed=None if observed is None else observed[s:s + 256],
                            temperature=temperature, top_k=top_k).cpu() for s in range(0, len(idx), 256)])
    root, rot6d = decode(vq, smp)
    joints = motion_joints(root, rot6d)
    out["path_err_cm"] = 100 * float(metrics.path_error(root, cond.path).mean())
    out["target_err_cm"] = 100 * float(metrics.target_error(joints, data["joints"][:, -1]).mean())
    inter = torch.isin(data["action"], torch.tensor(INTERACTIONS))
    out["target_err_cm_interactions"] = 100 * float(metrics.target_error(joints[inter], data["joints"][inter, -1]).mean())
    walk = data["action"] == ACTIONS.index("walk")
    out["path_err_cm_walk"] = 100 * float(metrics.path_error(root[walk], cond.path[walk]).mean())
    nonc, cont = physics(ds, split, range(len(idx)), root, rot6d)
    out["noncollision"] = sum(nonc) / len(nonc)
    inter_ids = inter.nonzero().flatten().tolist()
    out["contact_002"] = sum(cont[i] for i in inter_ids) / max(len(inter_ids), 1)
    # diversity: K samples with exactly the same inputs
    cases = torch.linspace(0, len(idx) - 1, apd_cases).long()
    many = sample(gpt, cond.index(cases), k=apd_k, seed=seed + 1, observed=None if observed is None else observed[cases],
                  temperature=temperature, top_k=top_k).cpu()
    r, q = decode(vq, many)
    out["apd"] = metrics.apd(motion_joints(r, q).view(apd_cases, apd_k, *r.shape[1:2], -1, 3))
    out["samples"] = len(idx)
    return out
