"""Training the GPT on the auto-encoder's indices: a plain loop with one hook, and a cache."""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tqdm.auto import tqdm

from data_synth.actions import ACTIONS

from . import distributed
from .autoencoder import MotionVQ
from .checkpoint import CheckpointError, model_digest
from .conditioning import TargetSteps, conditions_from_split
from .gpt import GPTConfig, PurposerGPT, fit_odometry, step_displacements, step_weights
from .training import budget, default_device, one_cycle, train_or_load


@dataclass(frozen=True)
class GPTTrainConfig:
    steps: int = field(default_factory=lambda: budget(1800))   # scaled by $PURPOSER_LITE_BUDGET (training.budget)
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 0.01
    corrupt: float = 0.5        # share of past steps read as random indices (T2M-GPT's remedy for exposure bias)
    seed: int = 0

    # the planner's two models, as GPTConfig's: each its own step budget
    @classmethod
    def locomotion(cls, **kw) -> "GPTTrainConfig":
        """1000 steps: the walking model follows its path and its goal long before the interaction model has
        learnt where to end and how to touch its seat (fewer steps left one walk of ``bench long`` far off its
        path; the measurements are in ``docs/results/notes.md``)."""
        return cls(**{"steps": budget(1000), **kw})

    @classmethod
    def interaction(cls, **kw) -> "GPTTrainConfig":
        """The default step budget, with seven in ten of the past steps read as random indices instead of half (``corrupt``), and a
        learning rate of 3e-3 instead of 2e-3. The more of its past a model cannot trust, the more it steers by
        what it can: the odometry and the target pose. The price is smoothness and likelihood: a model taught
        to doubt its past gives the true next index less mass, and its feet slide more (``docs/results/notes.md``
        has what each setting measured)."""
        return cls(**{"corrupt": 0.7, "lr": 3e-3, **kw})

    @classmethod
    def named(cls, name: str, **kw) -> "GPTTrainConfig":
        """The training budget of the planner's configuration ``name`` ("locomotion" or "interaction")."""
        if name not in ("locomotion", "interaction"):
            raise ValueError(f"GPTTrainConfig.named: no budget for configuration {name!r}; "
                             f"the planner's are 'locomotion' and 'interaction'")
        return getattr(cls, name)(**kw)


def corrupt(idx: torch.Tensor, p: float, codes: int, generator: torch.Generator) -> torch.Tensor:
    """``idx (B, T', G)`` with each step replaced by random indices with probability ``p``.

    Read as the past (``PurposerGPT.nll(inputs=...)``) while the loss still asks for the true next
    step: a model trained on clean pasts only learns to continue them, and once its own samples
    drift from anything in the data it does not steer back towards its target (T2M-GPT, Zhang et
    al. 2023, corrupts its training sequences the same way)."""
    if p <= 0:
        return idx
    hit = torch.rand(idx.shape[:2], generator=generator) < p
    rnd = torch.randint(codes, idx.shape, generator=generator)
    return torch.where(hit[..., None].to(idx.device), rnd.to(idx.device), idx)


@torch.no_grad()
def encode_split(vq: MotionVQ, split: dict, batch_size: int = 256) -> torch.Tensor:
    """All clips of a split as indices ``(N, T', G)``."""
    dev = next(vq.parameters()).device
    out = [vq.encode(split["root"][s:s + batch_size].to(dev), split["rot6d"][s:s + batch_size].to(dev)).cpu()
           for s in range(0, len(split["root"]), batch_size)]
    return torch.cat(out)


def gpt_config_for(vq: MotionVQ, frames: int, base: GPTConfig) -> GPTConfig:
    """Fill the GPT's G, K and T' from the auto-encoder and the clip length."""
    from dataclasses import replace

    return replace(base, groups=vq.cfg.groups, codes=vq.cfg.codes, steps=frames // vq.cfg.downsample)


def clips_of(split: dict, actions) -> torch.Tensor:
    """A split's clips whose action is one of ``actions`` (names), as a boolean mask ``(N,)``."""
    unknown = [a for a in actions if a not in ACTIONS]
    if unknown:
        raise ValueError(f"unknown actions {unknown}; actions are {ACTIONS}")
    return torch.isin(split["action"], torch.tensor([ACTIONS.index(a) for a in actions]))


def train_subset(cfg: GPTConfig, idx: torch.Tensor, split: dict):
    """The clips a GPT of config ``cfg`` trains on: those of ``cfg.train_actions`` (all when it is empty)."""
    if not cfg.train_actions:
        return idx, split
    if len(idx) != len(split["action"]):
        raise ValueError(f"{len(idx)} index sequences for {len(split['action'])} clips")
    keep = clips_of(split, cfg.train_actions)
    if not bool(keep.any()):
        raise ValueError(f"no training clip has an action in {cfg.train_actions}")
    return idx[keep], {k: v[keep] for k, v in split.items()}


class _Loss(torch.nn.Module):
    """The NLL as a module's forward, so that DDP can wrap it."""

    def __init__(self, model: PurposerGPT):
        super().__init__()
        self.model = model

    def forward(self, idx, cond, inputs, displacement=None):
        w = None
        if self.model.cfg.late_weight != 1:           # a weighted mean over steps (GPTConfig.late_weight)
            w = step_weights(idx.shape[1], self.model.cfg.late_weight).to(idx.device).expand(idx.shape[0], -1)
        return self.model.nll(idx, cond, inputs=inputs, displacement=displacement, mask=w)


def train_gpt(model: PurposerGPT, idx: torch.Tensor, split: dict, cfg: GPTTrainConfig | None = None,
              device=None, on_step=None, progress: bool = True, desc: str = "GPT", vq: MotionVQ | None = None) -> dict:
    """Train ``model`` on the indices ``idx`` of ``split``'s clips; ``vq`` (the auto-encoder that made
    them) is needed by a model that reads the target pose as indices (``GPTConfig.target_code``)."""
    cfg = GPTTrainConfig() if cfg is None else cfg
    device = torch.device(device) if device is not None else default_device()
    if model.cfg.target_code and vq is None:
        raise ValueError("this GPT reads target poses as indices (target_code): pass the auto-encoder, train_gpt(..., vq=vq)")
    torch.manual_seed(cfg.seed)
    idx, split = train_subset(model.cfg, idx, split)
    disp = step_displacements(split["root"], idx.shape[1]) if model.cfg.odometry_train == "data" else None
    if model.cfg.odometry:
        model.odo_table.copy_(fit_odometry(idx, split["root"], model.cfg.codes, split["root"].shape[1] // idx.shape[1]))
    model.to(device).train()
    cond_all = conditions_from_split(split, idx.shape[1], vq=vq if model.cfg.target_code else None)
    # Eq. 7's T: a random subset of steps per batch, where the target reaches the stream at its own step
    steps_T = None
    if model.cfg.target == "pose" and model.cfg.target_via == "stream":
        codes = cond_all.target_codes[:, -1] if model.cfg.target_code else None
        steps_T = TargetSteps(split, idx.shape[1], codes=codes)
    try:                          # the fused kernel: the same update, a few ms a step faster on a CPU (torch >= 2.4)
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.95),
                                fused=True)
    except (RuntimeError, TypeError):
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.95))
    sched = one_cycle(opt, cfg.lr, cfg.steps, warmup=0.05)
    g = torch.Generator().manual_seed(cfg.seed)
    world = distributed.world()       # several processes: the same global batch on each, one shard trained
    loss_fn = world.wrap(_Loss(model), device)
    t0, last = time.perf_counter(), float("nan")
    # mininterval: a notebook progress bar sends a message per refresh; thousands flood the kernel channel
    bar = tqdm(range(cfg.steps), desc=desc, disable=not (progress and world.main), mininterval=1.0)
    for step in bar:
        b = torch.randint(len(idx), (cfg.batch_size,), generator=g)
        cond = cond_all.index(b) if steps_T is None else steps_T.apply(cond_all.index(b), b, g)
        inputs = corrupt(idx[b], cfg.corrupt, model.cfg.codes, g)
        tgt, cond, inputs = world.shard(idx[b]), world.shard(cond), world.shard(inputs)
        d = None if disp is None else world.shard(disp[b]).to(device)
        loss = loss_fn(tgt.to(device), cond.to(device), inputs.to(device), d)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        last = float(loss.detach())
        if step % 20 == 0:
            bar.set_postfix(nll=f"{last:.3f}", refresh=False)
        if on_step is not None:
            on_step(step, {"nll": last})
    model.eval()
    return dict(train_seconds=time.perf_counter() - t0, steps=cfg.steps, final_nll=last, batch_per_rank=cfg.batch_size // world.size)


def pretrained_gpt(ds, vq: MotionVQ, vq_path: str, cfg: GPTConfig, train: GPTTrainConfig | None = None,
                   idx: torch.Tensor | None = None, device=None, on_step=None, progress: bool = True,
                   retrain: bool = False, desc: str = "GPT"):
    """A GPT trained on ``ds`` (indices from ``vq``), from the cache when one was trained before."""
    train = GPTTrainConfig() if train is None else train
    if vq_path is None or not Path(vq_path).is_file():
        raise CheckpointError(f"vq_path {vq_path} is not a file: pass the checkpoint the auto-encoder was loaded from "
                              f"(`pretrained_vq(ds)[1]['path']`)")
    cfg = gpt_config_for(vq, ds.frames, cfg)
    # the auto-encoder by its weights, not its path: a cache moved elsewhere still hits, and two
    # different auto-encoders saved under one file name never share a GPT
    device = device or default_device()

    def fit(model):
        tokens = encode_split(vq, ds.train) if idx is None else idx
        return train_gpt(model, tokens, ds.train, train, device=device, on_step=on_step, progress=progress, desc=desc, vq=vq)
    return train_or_load("gpt", cfg.to_dict(), (asdict(train), ds.manifest["config_hash"], model_digest(vq)),
                         lambda: PurposerGPT(cfg), fit, train.seed, retrain, meta=dict(vq=str(vq_path)), device=device)
