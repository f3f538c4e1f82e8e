"""Semantic targets (Sec. 3.3, after COINS [64]): a generative model of a *static*
interaction pose given (action, object) and the object's geometry.

Purposer decouples "sit on the couch" into (a) a static target pose for (sit, couch) and
(b) motion conditioned on that pose. Our (a) is a small conditional VAE over one pose,
expressed in the object's *interaction frame* (origin at the centre of its seat or
mattress top, x pointing out of its front). Its condition is the action, the object
label and the surface's geometry (height, depth, width, which end the head goes). For
lying the frame is also turned so that the head end is always +y: a bed whose head is at
the other end is the same problem turned by 180 degrees, and a decoder asked to flip the
whole body on one input bit sometimes learns it for one end only (in one of two seeds
every sample on beds with the head at +y lay the wrong way round).
Samples are mapped back to the room and *placed* on the object: lowered or raised
until the body rests ``CONTACT_GAP`` above it (seated and lying poses), as COINS places
its generated bodies; candidates that collide with other furniture are rejected.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from data_synth.actions import ACTIONS
from data_synth.frames import clip_to_world
from data_synth.furniture import AFFORDANCES, LABELS
from data_synth.phases import CONTACT_GAP
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix, rot_z
from data_synth.skeleton import NUM_JOINTS
from data_synth.stats import body_surface_from_motion

from . import distributed
from .features import motion_joints
from .training import budget, one_cycle, train_or_load

TARGET_ACTIONS = ("sit", "lie", "stand_up")
POSE_DIM = 3 + NUM_JOINTS * 6
COND_DIM = len(TARGET_ACTIONS) + len(LABELS) + 4


@dataclass(frozen=True)
class TargetConfig:
    latent: int = 8
    width: int = 256
    beta: float = 1.0           # KL weight (0.02 left holes in the prior: half-seated "lying" poses)
    steps: int = field(default_factory=lambda: budget(3000))
    batch_size: int = 128
    lr: float = 2e-3
    seed: int = 0

    def to_dict(self):
        return asdict(self)


def surface_frame(obj, action: str | None = None):
    """``(origin (3,), yaw)`` of an object's interaction frame, and the surface record: x out of
    the object's front, or for ``action == "lie"`` turned so that the head end is +y."""
    c, fwd, _, surf = obj.surface_world("seat")
    yaw = float(obj.yaw)
    if action == "lie" and surf.head_dir < 0:
        yaw += float(torch.pi)
    return c, yaw, surf


def condition_vector(action: str, obj) -> torch.Tensor:
    if action not in TARGET_ACTIONS:
        raise ValueError(f"no target poses for action {action!r}; target actions are {', '.join(TARGET_ACTIONS)}")
    if action not in AFFORDANCES[obj.label]:
        ok = [l for l, a in AFFORDANCES.items() if action in a]
        raise ValueError(f"cannot {action} on a {obj.label} (#{obj.id}); {action} works on {', '.join(ok)}")
    _, _, surf = surface_frame(obj)
    v = torch.zeros(COND_DIM)
    v[TARGET_ACTIONS.index(action)] = 1
    v[len(TARGET_ACTIONS) + LABELS.index(obj.label)] = 1
    v[-4:] = torch.tensor([surf.top, surf.depth, surf.width, float(surf.head_dir)])
    return v


def to_object_frame(root, rot6d, origin, yaw):
    """World pose ``root (3,), rot6d (J, 6)`` -> pose vector ``(POSE_DIM,)`` in the interaction frame."""
    R = rot_z(torch.tensor(-yaw, dtype=torch.float32))
    r = R @ (torch.as_tensor(root, dtype=torch.float32) - torch.as_tensor(origin, dtype=torch.float32))
    q = torch.as_tensor(rot6d, dtype=torch.float32).clone()
    q[0] = matrix_to_rot6d(R @ rot6d_to_matrix(q[0]))
    return torch.cat([r, q.flatten()])


def from_object_frame(vec, origin, yaw):
    """Inverse of :func:`to_object_frame`, batched: ``(B, POSE_DIM) -> root (B, 3), rot6d (B, J, 6)``."""
    R = rot_z(torch.tensor(yaw, dtype=torch.float32))
    root = vec[:, :3] @ R.T + torch.as_tensor(origin, dtype=torch.float32)
    q = vec[:, 3:].reshape(-1, NUM_JOINTS, 6).clone()
    q[:, 0] = matrix_to_rot6d(R @ rot6d_to_matrix(q[:, 0]))
    return root, q


class TargetPoseVAE(nn.Module):
    def __init__(self, cfg: TargetConfig | None = None):
        cfg = TargetConfig() if cfg is None else cfg
        super().__init__()
        self.cfg = cfg
        W, Z = cfg.width, cfg.latent
        self.register_buffer("mean", torch.zeros(POSE_DIM))
        self.register_buffer("std", torch.ones(POSE_DIM))
        self.enc = nn.Sequential(nn.Linear(POSE_DIM + COND_DIM, W), nn.GELU(), nn.Linear(W, W), nn.GELU(), nn.Linear(W, 2 * Z))
        self.dec = nn.Sequential(nn.Linear(Z + COND_DIM, W), nn.GELU(), nn.Linear(W, W), nn.GELU(), nn.Linear(W, POSE_DIM))

    def forward(self, x, c, eps=None):
        """Reconstruction, mean and log-variance; ``eps``: the reparameterisation noise (drawn here if None)."""
        mu, logvar = self.enc(torch.cat([(x - self.mean) / self.std, c], -1)).chunk(2, -1)
        z = mu + (torch.randn_like(mu) if eps is None else eps) * (0.5 * logvar).exp()
        return self.dec(torch.cat([z, c], -1)) * self.std + self.mean, mu, logvar

    @torch.no_grad()
    def sample(self, c, n: int, generator=None):
        z = torch.randn(n, self.cfg.latent, generator=generator)
        return self.dec(torch.cat([z, c.expand(n, -1)], -1)) * self.std + self.mean


def target_training_set(ds, split: str = "train"):
    """Final frames of the sit / lie / stand_up clips, in their object's interaction frame."""
    d = ds.splits[split]
    xs, cs = [], []
    for i in range(len(d["action"])):
        action = ACTIONS[int(d["action"][i])]
        if action not in TARGET_ACTIONS:
            continue
        scene = ds.scene(int(d["scene_id"][i]))
        obj = scene.object(int(d["object_id"][i]))
        frame = d["frame"][i].tolist()
        root_w = torch.tensor(clip_to_world(d["root"][i, -1:].numpy(), frame)[0], dtype=torch.float32)
        rot = d["rot6d"][i, -1].clone()
        rot[0] = matrix_to_rot6d(rot_z(torch.tensor(frame[2], dtype=torch.float32)) @ rot6d_to_matrix(rot[0]))
        origin, yaw, _ = surface_frame(obj, action)
        xs.append(to_object_frame(root_w, rot, origin, yaw))
        cs.append(condition_vector(action, obj))
    if not xs:
        raise ValueError(f"the {split} split has no sit / lie / stand_up clips to learn target poses from")
    return torch.stack(xs), torch.stack(cs)


def train_targets(model: TargetPoseVAE, x, c, on_step=None, progress=True) -> dict:
    cfg = model.cfg
    torch.manual_seed(cfg.seed)
    model.mean.copy_(x.mean(0))
    model.std.copy_(x.std(0).clamp_min(1e-3))
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr)
    sched = one_cycle(opt, cfg.lr, cfg.steps, warmup=0.3)
    g = torch.Generator().manual_seed(cfg.seed)
    world = distributed.world()       # several processes: the same global batch and noise, one shard each
    net = world.wrap(model, "cpu")
    t0 = time.perf_counter()
    joints = motion_joints(x[:, None, :3], x[:, None, 3:].view(-1, 1, NUM_JOINTS, 6))
    for step in tqdm(range(cfg.steps), desc="target poses", disable=not (progress and world.main), mininterval=1.0):
        b = torch.randint(len(x), (cfg.batch_size,), generator=g)
        eps = world.shard(torch.randn(cfg.batch_size, cfg.latent))
        b = world.shard(b)
        xh, mu, logvar = net(x[b], c[b], eps)
        jh = motion_joints(xh[:, None, :3], xh[:, None, 3:].view(-1, 1, NUM_JOINTS, 6))
        rec = F.mse_loss((xh - model.mean) / model.std, (x[b] - model.mean) / model.std)
        pos = (jh - joints[b]).abs().mean()
        kl = -0.5 * torch.mean(1 + logvar - mu ** 2 - logvar.exp())
        loss = rec + 20 * pos + cfg.beta * kl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if on_step:
            on_step(step, dict(loss=float(loss), rec=float(rec), pos=float(pos), kl=float(kl)))
    model.eval()
    return dict(train_seconds=time.perf_counter() - t0, steps=cfg.steps, poses=len(x), batch_per_rank=cfg.batch_size // world.size)


def pretrained_targets(ds, cfg: TargetConfig | None = None, progress=True, retrain=False, on_step=None):
    cfg = TargetConfig() if cfg is None else cfg
    def fit(model):
        x, c = target_training_set(ds)
        return train_targets(model, x, c, on_step=on_step, progress=progress)
    return train_or_load("targets", cfg.to_dict(), (ds.manifest["config_hash"],), lambda: TargetPoseVAE(cfg), fit,
                         cfg.seed, retrain, device="cpu")


@torch.no_grad()
def sample_targets(model: TargetPoseVAE, scene, action: str, obj_id: int, n: int = 1, seed: int = 0,
                   candidates: int = 8, place: bool = True):
    """``n`` target poses for ``action`` on object ``obj_id`` of ``scene``, in room coordinates.

    Returns ``root (n, 3)``, ``rot6d (n, J, 6)``. Each is the best of ``candidates`` draws
    (least penetration of other furniture), placed on the object when ``place``.
    """
    if n < 1 or candidates < 1:
        raise ValueError(f"n and candidates must be >= 1, got {n}, {candidates}")
    try:
        obj = scene.object(obj_id)
    except KeyError as e:
        raise ValueError(str(e.args[0])) from None
    c = condition_vector(action, obj)
    origin, yaw, _ = surface_frame(obj, action)
    g = torch.Generator().manual_seed(seed)
    roots, rots = [], []
    for _ in range(n):
        root, rot = from_object_frame(model.sample(c, candidates, g), origin, yaw)
        if place:
            root = place_on(scene, obj, action, root, rot)
        pts = body_surface_from_motion(root[:, None], rot[:, None])[:, 0]        # (cand, P, 3)
        free = torch.stack([(~scene.inside(p)).float().mean() for p in pts])
        best = int(free.argmax())
        roots.append(root[best]), rots.append(rot[best])
    return torch.stack(roots), torch.stack(rots)


def place_on(scene, obj, action, root, rot, gap: float = CONTACT_GAP):
    """Shift poses vertically: onto the object (sit, lie) or onto the floor (stand_up)."""
    root = root.clone()
    for _ in range(3):
        pts = body_surface_from_motion(root[:, None], rot[:, None])[:, 0]        # (B, P, 3)
        if action == "stand_up":
            d = pts[..., 2].min(-1).values                                       # lowest point above the floor
        else:
            d = scene.sdf(pts, [obj.id]).min(-1).values
        root[:, 2] += gap - d if action != "stand_up" else -d
    return root
