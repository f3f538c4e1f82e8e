"""Sampling-based evaluation of a conditioned GPT on clips from test scenes (Sec. 4.1's metrics).

``evaluate_gpt`` returns, on one sample per test clip: NLL (nats per index), path and
target errors, non-collision, contact within 2 cm and within 1 cm, foot skating, FD_static (with a
pose prior), and APD on joints and markers from K=20 samples of ``apd_cases`` clips.
"""
from __future__ import annotations

import torch

from data_synth.actions import ACTIONS, CONTACT_ACTIONS
from data_synth.frames import clip_to_world
from data_synth.stats import body_surface_from_motion

from . import metrics
from .autoencoder import MotionVQ
from .conditioning import conditions_from_split
from .features import motion_joints
from .generate import move_target
from .gpt import PurposerGPT
from .pose_prior import fd_static
from .sampling import odometry_displacements, sample
from .train_gpt import clips_of, encode_split

INTERACTIONS = tuple(ACTIONS.index(a) for a in CONTACT_ACTIONS)


@torch.no_grad()
def decode(vq: MotionVQ, idx: torch.Tensor, batch_size: int = 256):
    roots, rots = [], []
    for s in range(0, len(idx), batch_size):
        r, q = vq.decode(idx[s:s + batch_size].to(next(vq.parameters()).device))
        roots.append(r.cpu()), rots.append(q.cpu())
    return torch.cat(roots), torch.cat(rots)


@torch.no_grad()
def physics(ds, split: str, clip_ids, root, rot6d, threshold=metrics.CONTACT_M):
    """Per clip: mean non-collision over frames, and contact of the final (anchor) frame with
    the target object (``None`` for clips without one). ``threshold`` may be a tuple of
    thresholds; then one contact list per threshold is returned."""
    d = ds.splits[split]
    many = isinstance(threshold, (tuple, list))
    ths = tuple(threshold) if many else (threshold,)
    nonc, cont = [], [[] for _ in ths]
    for j, i in enumerate(clip_ids):
        scene = ds.scene(int(d["scene_id"][i]))
        pts = clip_to_world(body_surface_from_motion(root[j], rot6d[j]), d["frame"][i].tolist())
        nonc.append(float(metrics.noncollision(scene, pts).mean()))
        obj = int(d["object_id"][i])
        dist = float(metrics.min_distance(scene, pts[-1:], [obj])[0]) if obj >= 0 else None
        for c, th in zip(cont, ths):
            c.append(None if dist is None else dist < th)
    return (nonc, cont) if many else (nonc, cont[0])


@torch.no_grad()
def reconstruction_at_interactions(vq: MotionVQ, ds, split: str = "test") -> dict:
    """The auto-encoder's own reconstructions of the split's sit / lie clips: the mean joint error of their
    final frames (``final_frame_err_cm``) and the share that ends within ``metrics.CONTACT_M`` of the target
    object (``contact_002``, per action too). Every generated interaction is decoded by this auto-encoder, so
    these are the ceiling under the GPTs' target error and contact. Empty when the split has no such clip."""
    data = ds.splits[split]
    ids = clips_of(data, CONTACT_ACTIONS).nonzero().flatten()
    if len(ids) == 0:
        return {}
    idx = encode_split(vq, {k: v[ids] for k, v in data.items()})
    root, rot6d = decode(vq, idx)
    final = (motion_joints(root, rot6d)[:, -1] - data["joints"][ids, -1]).norm(dim=-1).mean(-1)
    _, contact = physics(ds, split, ids.tolist(), root, rot6d, metrics.CONTACT_M)
    acts = data["action"][ids]
    out = dict(clips=len(ids), final_frame_err_cm=round(100 * float(final.mean()), 3),
               contact_002=round(sum(contact) / len(contact), 4))
    for a in CONTACT_ACTIONS:
        sel = (acts == ACTIONS.index(a)).nonzero().flatten().tolist()
        if sel:
            out[f"contact_002_{a}"] = round(sum(contact[i] for i in sel) / len(sel), 4)
    return out


QUALITY_KINDS = {"walk": ("walk",), "sit_lie": CONTACT_ACTIONS}


def quality_beside_data(root, rot6d, data: dict, jump_p99: float, labels: bool = True, kinds: bool = True) -> dict:
    """:func:`metrics.motion_quality` of motions ``root (B, T, 3)``, ``rot6d (B, T, J, 6)`` made for the clips
    of ``data`` (motion b for clip b), beside the same figures of those clips themselves
    (:func:`metrics.beside_data`): ``jerk_ratio`` and ``heading_ratio`` are 1 for motion that moves as the
    data does. ``labels``: also the foot speed at the clips' own planted-foot frames (a reconstruction or a
    sample that keeps the clip's timing). ``kinds``: the same under ``by_kind`` for the walk and the sit /
    lie clips."""
    def one(sel):
        fc = data["foot_contact"][sel] if labels else None
        model = metrics.motion_quality(root[sel], rot6d[sel], fc, jump_p99)
        own = metrics.motion_quality(data["root"][sel], data["rot6d"][sel], fc, jump_p99)
        return {k: round(v, 5) if isinstance(v, float) else v for k, v in metrics.beside_data(model, own).items()}

    out = one(torch.arange(len(root)))
    out["clips"] = len(root)
    if kinds:
        out["by_kind"] = {}
        for name, acts in QUALITY_KINDS.items():
            sel = clips_of(data, acts).nonzero().flatten()
            if len(sel):
                out["by_kind"][name] = dict(one(sel), clips=len(sel))
    return out


@torch.no_grad()
def reconstruction_quality(vq: MotionVQ, ds, split: str = "test") -> dict:
    """How the auto-encoder's reconstructions of a split's clips move, beside the clips themselves
    (:func:`quality_beside_data`; glitches against the train split's 99th-percentile frame jump)."""
    data = ds.splits[split]
    root, rot6d = decode(vq, encode_split(vq, data))
    return quality_beside_data(root, rot6d, data, metrics.data_jump_p99(ds.train["joints"]))


def bodies(root: torch.Tensor, rot6d: torch.Tensor):
    """Joints ``(..., T, J, 3)`` and markers ``(..., T, M, 3)`` of motions."""
    from data_synth.body_surface import markers
    from data_synth.skeleton import motion_fk

    joints, grot = motion_fk(root, rot6d)
    return joints, markers(joints, grot)


@torch.no_grad()
def motion_metrics(ds, split: str, data: dict, root, rot6d, path=None, prior=None, recon_rot6d=None) -> dict:
    """Metrics of motions ``root (B, T, 3)``, ``rot6d (B, T, J, 6)``, motion b made for clip b of
    ``data`` (a split, or a subset of one, of ``ds``): path and target errors, non-collision, contact
    within 2 cm and within 1 cm (sit / lie clips, final frame, target object), foot skating, FD_static.

    FD_static is measured against the clips' real frames (``fd_static``, as in the paper) and,
    given ``recon_rot6d``, against the auto-encoder's reconstructions of the same clips
    (``fd_static_recon``): every generator decodes through that auto-encoder, whose own error
    (FD about 0.3 to the real frames on the tiny preset) otherwise hides the differences
    between generators."""
    if len(root) != len(data["action"]):
        raise ValueError(f"{len(root)} motions for {len(data['action'])} clips")
    joints = motion_joints(root, rot6d)
    out = {}
    if path is not None:
        out["path_err_cm"] = 100 * float(metrics.path_error(root, path).mean())
    out["target_err_cm"] = 100 * float(metrics.target_error(joints, data["joints"][:, -1]).mean())
    inter = torch.isin(data["action"], torch.tensor(INTERACTIONS))
    out["target_err_cm_interactions"] = 100 * float(metrics.target_error(joints[inter], data["joints"][inter, -1]).mean())
    walk = data["action"] == ACTIONS.index("walk")
    if path is not None:
        out["path_err_cm_walk"] = 100 * float(metrics.path_error(root[walk], path[walk]).mean())
    view = _SplitView(ds, {**ds.splits, split: data})
    nonc, (c2, c1) = physics(view, split, range(len(root)), root, rot6d, (metrics.CONTACT_M, 0.01))
    out["noncollision"] = sum(nonc) / len(nonc)
    inter_ids = inter.nonzero().flatten().tolist()
    out["contact_002"] = sum(c2[i] for i in inter_ids) / max(len(inter_ids), 1)
    out["contact_001"] = sum(c1[i] for i in inter_ids) / max(len(inter_ids), 1)
    out["foot_skate"] = metrics.foot_skate(joints)
    out["jerk"] = metrics.jerk(joints)
    if prior is not None:
        out["fd_static"] = fd_static(prior, rot6d, data["rot6d"])
        if recon_rot6d is not None:
            out["fd_static_recon"] = fd_static(prior, rot6d, recon_rot6d)
    return out


@torch.no_grad()
def diversity(root, rot6d, cases: int, k: int) -> dict:
    """APD on joints and on markers of ``cases * k`` motions (k in a row share their inputs)."""
    j, mk = bodies(root, rot6d)
    T = root.shape[1]
    return dict(apd=metrics.apd(j.view(cases, k, T, -1, 3)), apd_markers=metrics.apd(mk.view(cases, k, T, -1, 3)))


@torch.no_grad()
def evaluate_gpt(gpt: PurposerGPT, vq: MotionVQ, ds, split: str = "test", first_pose: bool = True,
                 apd_cases: int = 10, apd_k: int = 20, seed: int = 0, temperature: float = 1.0, top_k=None,
                 idx: torch.Tensor | None = None, prior=None, max_clips: int | None = None,
                 return_samples: bool = False, actions: tuple = ()) -> dict:
    """NLL, path and target errors, physics and APD of samples, one per test clip (K=20 for APD).

    ``first_pose``: condition on the first latent step (the first 2 frames), and leave it out of
    the NLL; ``prior``: a ``pose_prior.PoseVAE`` for FD_static against the split's real frames;
    ``max_clips``: evaluate on that many clips, evenly spread over the split; ``actions``: on the
    clips of these actions only (empty: every clip).
    """
    if apd_k < 2:
        raise ValueError(f"APD needs apd_k >= 2 samples per case, got {apd_k}")
    gpt.eval(), vq.eval()
    data = ds.splits[split]
    idx = encode_split(vq, data) if idx is None else idx
    clips = torch.arange(len(idx))
    if actions:
        clips = clips_of(data, actions).nonzero().flatten()
        if len(clips) == 0:
            raise ValueError(f"the {split} split has no clip of {actions}")
    if max_clips is not None and max_clips < len(clips):
        clips = clips[torch.linspace(0, len(clips) - 1, max_clips).round().long().unique()]
    data = {k: v[clips] for k, v in data.items()}
    idx = idx[clips]
    steps = idx.shape[1]
    cond = conditions_from_split(data, steps, vq=vq if gpt.cfg.target_code else None)
    dev = next(gpt.parameters()).device
    nll = []
    for s in range(0, len(idx), 256):
        sl = slice(s, s + 256)
        disp = odometry_displacements(gpt, vq, idx[sl])
        nll.append(float(gpt.nll(idx[sl].to(dev), cond.index(sl).to(dev), skip=1 if first_pose else 0,
                                 displacement=None if disp is None else disp.to(dev))) * len(idx[sl]))
    out = dict(nll=sum(nll) / len(idx))
    observed = idx[:, :1] if first_pose else None
    torch.manual_seed(seed)
    smp = torch.cat([sample(gpt, cond.index(slice(s, s + 256)), k=1, seed=seed + s,
                            observed=None if observed is None else observed[s:s + 256],
                            temperature=temperature, top_k=top_k, vq=vq).cpu() for s in range(0, len(idx), 256)])
    root, rot6d = decode(vq, smp)
    recon = decode(vq, idx)[1] if prior is not None else None
    out.update(motion_metrics(ds, split, data, root, rot6d, cond.path, prior, recon))
    # how the samples move, beside the clips they were made for (their timing differs: no contact labels)
    out["quality"] = quality_beside_data(root, rot6d, data, metrics.data_jump_p99(ds.train["joints"]), labels=False)
    # diversity: K samples with exactly the same inputs
    apd_cases = min(apd_cases, len(idx))
    cases = torch.linspace(0, len(idx) - 1, apd_cases).round().long()
    many = sample(gpt, cond.index(cases), k=apd_k, seed=seed + 1, observed=None if observed is None else observed[cases],
                  temperature=temperature, top_k=top_k, vq=vq).cpu()
    r, q = decode(vq, many)
    out.update(diversity(r, q, apd_cases, apd_k))
    out["samples"] = len(idx)
    if return_samples:
        out["_samples"] = dict(root=root, rot6d=rot6d, clips=clips, apd_root=r, apd_rot6d=q, apd_clips=clips[cases],
                               recon_rot6d=recon)
    return out


@torch.no_grad()
def condition_following(gpt: PurposerGPT, vq: MotionVQ, ds, split: str = "test", shift: float = 0.15, k: int = 4,
                        seed: int = 0, max_clips: int | None = None, first_pose: bool = True) -> dict:
    """Does the model go where it is told? Move the condition and measure how the motion moves.

    For an interaction model (a target pose): on the split's sit / lie clips, the target pose
    is moved by ``+shift`` and ``-shift`` (m) along x, then along y of the clip frame. For a
    locomotion model (a goal and a path): on the walk clips, the goal and the path's end are
    moved (the path by a ramp, 0 at its first step to the full shift at its last). Each moved
    condition gets ``k`` samples with the same seeds for ``+`` and ``-``, and the response is
    ``r = (mean final root xy at +shift - at -shift) / (2 shift)`` per clip and axis.

    Returns ``slope``: the mean of ``r`` along the shift (1: the motion ends where it is told,
    0: the condition is ignored), ``lateral_cm``: the mean size of ``r`` across the shift, times
    ``shift``, in cm (motion sideways of the request), and ``clips``; ``slope_by_start``: the same
    slope over the clips whose unmoved end lies under 0.5 m, 0.5-1 m and over 1 m from their start
    (a window that starts at the seat, its body already sitting down, has little room to follow).
    Keys are prefixed ``target_follow_`` for a target-pose model and ``goal_follow_`` for a goal model."""
    if gpt.cfg.target == "none":
        raise ValueError("condition_following needs a model conditioned on a target pose or a goal")
    if not shift > 0 or k < 1:
        raise ValueError(f"shift must be > 0 and k >= 1, got shift={shift}, k={k}")
    pose = gpt.cfg.target == "pose"
    data = ds.splits[split]
    want = torch.tensor(INTERACTIONS) if pose else torch.tensor([ACTIONS.index("walk")])
    clips = torch.isin(data["action"], want).nonzero().flatten()
    if max_clips is not None and max_clips < len(clips):
        clips = clips[torch.linspace(0, len(clips) - 1, max_clips).round().long().unique()]
    if len(clips) == 0:
        raise ValueError(f"the {split} split has no clips to move the condition of")
    sub = {key: v[clips] for key, v in data.items()}
    idx = encode_split(vq, sub)
    steps = idx.shape[1]
    cond = conditions_from_split(sub, steps, vq=vq if gpt.cfg.target_code else None)
    ramp = torch.arange(steps, dtype=torch.float32) / max(steps - 1, 1)          # (T',)
    along, across = [], []
    for axis in (0, 1):
        d = torch.zeros(2)
        d[axis] = shift
        ends = []
        for sign in (1.0, -1.0):
            c = move_target(cond, sign * d)           # the target pose or the goal
            if not pose:
                c.path = cond.path + sign * d * ramp[None, :, None]
            smp = torch.cat([sample(gpt, c.index(slice(s, s + 256)), k=k, seed=seed + s,
                                    observed=idx[s:s + 256, :1] if first_pose else None, vq=vq).cpu()
                             for s in range(0, len(clips), 256)])
            root, _ = decode(vq, smp)
            ends.append(root[:, -1, :2].view(len(clips), k, 2).mean(1))              # (B, 2)
        r = (ends[0] - ends[1]) / (2 * shift)                                          # (B, 2)
        along.append(r[:, axis])
        across.append(r[:, 1 - axis].abs() * shift * 100)
    key = "target_follow_" if pose else "goal_follow_"
    per_clip = torch.stack(along).mean(0)                                              # (B,) both axes
    start = (sub["root"][:, -1, :2] - sub["root"][:, 0, :2]).norm(dim=-1)              # end's distance from start (m)
    bins = {"under_0.5_m": start < 0.5, "0.5_to_1_m": (start >= 0.5) & (start < 1.0), "over_1_m": start >= 1.0}
    by_start = {name: dict(slope=None if not m.any() else round(float(per_clip[m].mean()), 4), clips=int(m.sum()))
                for name, m in bins.items()}
    return {key + "slope": float(torch.cat(along).mean()), key + "lateral_cm": float(torch.cat(across).mean()),
            key + "clips": len(clips), key + "shift_m": shift, key + "samples_per_clip": k,
            key + "slope_by_start": by_start}


class _SplitView:
    """A dataset whose splits are replaced (a subset of clips), sharing its scenes."""

    def __init__(self, ds, splits):
        self._ds, self.splits = ds, splits

    def scene(self, i):
        return self._ds.scene(i)
