"""FD_static (Sec. 4.1): a Frechet distance on per-frame pose features.

The paper embeds single frames with VPoser [33], a VAE of SMPL body poses, and computes
the Frechet distance [20] between the embeddings of generated and real frames. We have
no SMPL, so our stand-in is the same idea at our scale: a small VAE over one frame's
body pose (the 6D local rotations of the 21 non-root joints; like VPoser, no global
orientation and no translation), trained on the synthetic training poses. FD_static is
the Frechet distance between the encoder means of two sets of frames.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from tqdm.auto import tqdm

from data_synth.skeleton import NUM_JOINTS

from . import metrics
from .checkpoint import CheckpointError, load_checkpoint, load_state
from .training import budget, train_or_load

POSE_DIM = (NUM_JOINTS - 1) * 6


@dataclass(frozen=True)
class PosePriorConfig:
    hidden: int = 256
    latent: int = 16
    kl_weight: float = 1e-3
    steps: int = field(default_factory=lambda: budget(1500))   # about 10 s on 2 CPU cores
    batch_size: int = 512
    lr: float = 2e-3
    seed: int = 0

    def to_dict(self):
        return asdict(self)


def pose_features(rot6d: torch.Tensor) -> torch.Tensor:
    """``(..., J, 6)`` local rotations -> ``(..., 126)`` body-pose features (root dropped)."""
    if rot6d.shape[-2:] != (NUM_JOINTS, 6):
        raise ValueError(f"rot6d must end in ({NUM_JOINTS}, 6), got {tuple(rot6d.shape)}")
    return rot6d[..., 1:, :].flatten(-2)


class PoseVAE(nn.Module):
    """One frame's body pose -> a ``latent``-dim Gaussian -> the pose again."""

    def __init__(self, cfg: PosePriorConfig | None = None):
        cfg = PosePriorConfig() if cfg is None else cfg
        super().__init__()
        self.cfg = cfg
        H = cfg.hidden
        self.register_buffer("mean", torch.zeros(POSE_DIM))
        self.register_buffer("std", torch.ones(POSE_DIM))
        self.enc = nn.Sequential(nn.Linear(POSE_DIM, H), nn.GELU(), nn.Linear(H, H), nn.GELU(), nn.Linear(H, 2 * cfg.latent))
        self.dec = nn.Sequential(nn.Linear(cfg.latent, H), nn.GELU(), nn.Linear(H, H), nn.GELU(), nn.Linear(H, POSE_DIM))

    def encode(self, feats: torch.Tensor):
        mu, logvar = self.enc((feats - self.mean) / self.std).chunk(2, -1)
        return mu, logvar.clamp(-10, 5)

    def forward(self, feats):
        mu, logvar = self.encode(feats)
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        return self.dec(z) * self.std + self.mean, mu, logvar

    @torch.no_grad()
    def embed(self, rot6d: torch.Tensor, batch_size: int = 65536) -> torch.Tensor:
        """Encoder means of every frame: ``(..., J, 6)`` -> ``(frames, latent)``."""
        f = pose_features(rot6d).reshape(-1, POSE_DIM).float()
        metrics._finite("poses", f)
        return torch.cat([self.encode(f[s:s + batch_size])[0] for s in range(0, len(f), batch_size)])


def train_pose_prior(model: PoseVAE, rot6d: torch.Tensor, progress: bool = True) -> dict:
    cfg = model.cfg
    torch.manual_seed(cfg.seed)
    x = pose_features(rot6d).reshape(-1, POSE_DIM).float()
    # a floor on the scale: near-constant rotation entries must not turn tiny errors into huge features
    model.mean.copy_(x.mean(0)), model.std.copy_(x.std(0).clamp_min(0.1))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    g = torch.Generator().manual_seed(cfg.seed)
    t0, rec = time.perf_counter(), float("nan")
    model.train()
    for _ in tqdm(range(cfg.steps), desc="pose prior", disable=not progress, mininterval=1.0):
        b = x[torch.randint(len(x), (cfg.batch_size,), generator=g)]
        x_hat, mu, logvar = model(b)
        r = (((x_hat - b) / model.std) ** 2).mean()
        kl = -0.5 * (1 + logvar - mu ** 2 - logvar.exp()).sum(-1).mean()
        loss = r + cfg.kl_weight * kl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        rec = float(r.detach())
    model.eval()
    return dict(train_seconds=time.perf_counter() - t0, steps=cfg.steps, final_recon=rec)


def pretrained_pose_prior(ds, cfg: PosePriorConfig | None = None, progress: bool = True, retrain: bool = False):
    """The pose VAE for ``ds`` (train split), from the cache when trained before: ``(model, info)``."""
    cfg = PosePriorConfig() if cfg is None else cfg
    return train_or_load("pose_prior", cfg.to_dict(), (ds.manifest["config_hash"],), lambda: PoseVAE(cfg),
                         lambda m: train_pose_prior(m, ds.train["rot6d"], progress), cfg.seed, retrain, device="cpu")


def load_pose_prior(path) -> PoseVAE:
    blob = load_checkpoint(path, "pose_prior")
    try:
        cfg = PosePriorConfig(**blob["config"])
    except TypeError as e:
        raise CheckpointError(f"{path} has an unknown pose-prior config: {e}") from None
    return load_state(PoseVAE(cfg), blob, path).eval()


def fd_static(prior: PoseVAE, rot6d_a: torch.Tensor, rot6d_b: torch.Tensor) -> float:
    """FD_static between two sets of motions (or frames) ``(..., J, 6)``: every frame is one sample."""
    return metrics.frechet_distance(prior.embed(rot6d_a), prior.embed(rot6d_b))
