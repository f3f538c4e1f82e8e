"""Training and evaluation of the motion auto-encoder: a plain loop with one hook.

Batches are drawn at random, sit and lie clips ``VQTrainConfig.interaction_weight`` times as often.
Loss = feature MSE (normalised 6D rotations, root height and velocity)
     + w_pos * L1 of the integrated root translation (metres)
     + w_pos * L1 of the FK joint positions (metres)
     + w_vel * L1 of the joints' frame-to-frame velocities (metres per frame)
     + w_acc * L1 of their accelerations (metres per frame^2)
     + w_foot * the horizontal speed of each foot at the frames its label says planted (metres per frame)
     + the quantizer's codebook + beta * commitment terms.

A reconstruction can be close frame by frame and still move badly: an error that alternates from frame
to frame costs little position but is jitter (a third difference amplifies it eightfold), and a planted
foot that wanders by a centimetre a frame slides at walking pace. The velocity and acceleration terms
penalise motion unlike the data's; the foot term (T2M-GPT and MDM use the like) holds the planted feet
still, where the data's own labels say so (``foot_contact``).
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import torch
from tqdm.auto import tqdm

from . import distributed
from .autoencoder import MotionVQ, VQConfig
from .checkpoint import CheckpointError, load_checkpoint, load_state
from .training import budget, default_device, one_cycle, train_or_load
from .features import motion_joints
from .quantizer import ProductQuantizer


@dataclass(frozen=True)
class VQTrainConfig:
    steps: int = field(default_factory=lambda: budget(2000))   # scaled by $PURPOSER_LITE_BUDGET (training.budget)
    batch_size: int = 32
    lr: float = 3e-3
    w_pos: float = 20.0
    w_vel: float = 50.0         # the velocity, acceleration and planted-foot terms (module docstring)
    w_acc: float = 50.0
    w_foot: float = 50.0
    reset_every: int = 50       # dead-code reset period (steps); 0 disables
    seed: int = 0
    # sit and lie clips are drawn this many times as often as the others: their last frames are what contact
    # and target error judge, and a lying body is the hardest pose to rebuild. 1: every clip alike. 2 gave the
    # interaction GPT's samples the best contact and target error (docs/results/notes.md)
    interaction_weight: float = 2.0

    def __post_init__(self):
        w = self.interaction_weight
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 < w < float("inf"):
            raise ValueError(f"VQTrainConfig.interaction_weight must be a positive number, got {w!r}")
        for k in ("w_pos", "w_vel", "w_acc", "w_foot"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < float("inf"):
                raise ValueError(f"VQTrainConfig.{k} must be a number >= 0, got {v!r}")

    @property
    def weights(self) -> dict:
        return dict(w_pos=self.w_pos, w_vel=self.w_vel, w_acc=self.w_acc, w_foot=self.w_foot)


def clip_weights(split: dict, interaction_weight: float) -> torch.Tensor | None:
    """Sampling weights of a split's clips (``interaction_weight`` for sit / lie, 1 for the others), or None
    when all are equal (a split without ``action``, or weight 1): then batches are drawn uniformly."""
    from data_synth.actions import ACTIONS, CONTACT_ACTIONS

    if interaction_weight == 1 or "action" not in split:
        return None
    inter = torch.isin(split["action"], torch.tensor([ACTIONS.index(a) for a in CONTACT_ACTIONS]))
    if not inter.any() or inter.all():
        return None
    return torch.where(inter, float(interaction_weight), 1.0)


def split_contact(split: dict) -> torch.Tensor:
    """A split's planted-foot labels ``(N, T, 2)`` bool: its ``foot_contact``, or, for a split that comes
    without them, labels read off its joints (:func:`purposer_lite.mocap.dataset.foot_contact`)."""
    if "foot_contact" in split:
        return split["foot_contact"].bool()
    from .mocap.dataset import foot_contact
    return foot_contact(split["joints"])


def planted_count(contact: torch.Tensor) -> torch.Tensor:
    """How many (clip, frame pair, foot joint) samples ``contact (B, T, 2)`` labels planted: the number
    :func:`planted_foot_speed` averages over."""
    from data_synth.stats import FOOT_JOINTS

    both = contact[:, 1:] & contact[:, :-1]                                            # (B, T-1, 2)
    return sum(both[..., side].sum() * len(ids) for side, ids in enumerate(FOOT_JOINTS)).float()


def planted_foot_speed(joints: torch.Tensor, contact: torch.Tensor, count=None) -> torch.Tensor:
    """Mean horizontal displacement per frame (m) of each foot's ankle and toe between consecutive frames
    in which ``contact (B, T, 2)`` says that foot is planted (0 when none is): differentiable. ``count``: what
    to divide by instead of this batch's :func:`planted_count` (a process's share of a global batch's count,
    so that the processes' mean gradient is the whole batch's)."""
    from data_synth.stats import FOOT_JOINTS

    total = joints.new_zeros(())
    for side, ids in enumerate(FOOT_JOINTS):
        both = (contact[:, 1:, side] & contact[:, :-1, side]).float()                  # (B, T-1)
        step = (joints[:, 1:, list(ids), :2] - joints[:, :-1, list(ids), :2]).norm(dim=-1)  # (B, T-1, 2)
        total = total + (step * both[..., None]).sum()
    count = planted_count(contact) if count is None else torch.as_tensor(count)
    return total / torch.clamp(count.to(joints.dtype), min=1.0)


def vq_losses(model: MotionVQ, x, root, joints, w_pos: float, w_vel: float = 0.0, w_acc: float = 0.0,
              w_foot: float = 0.0, contact=None, foot_count=None):
    """The training loss of a batch (module docstring) and its parts; ``contact (B, T, 2)``: the feet's
    planted labels, needed when ``w_foot > 0``; ``foot_count``: :func:`planted_foot_speed`'s ``count``."""
    x_hat, idx, vq = model(x)
    root_hat, rot_hat = model.to_motion(x_hat)
    joints_hat = motion_joints(root_hat, rot_hat)
    rec = torch.mean((x_hat - x) ** 2)
    pos = torch.mean(torch.abs(root_hat - root)) + torch.mean(torch.abs(joints_hat - joints))
    dv_hat, dv = joints_hat[:, 1:] - joints_hat[:, :-1], joints[:, 1:] - joints[:, :-1]
    vel = torch.mean(torch.abs(dv_hat - dv))
    acc = torch.mean(torch.abs((dv_hat[:, 1:] - dv_hat[:, :-1]) - (dv[:, 1:] - dv[:, :-1])))
    loss = rec + w_pos * pos + w_vel * vel + w_acc * acc + vq
    out = dict(rec=rec, pos=pos, vel=vel, acc=acc, vq=vq)
    if w_foot:
        if contact is None:
            raise ValueError("w_foot > 0 needs the feet's contact labels (the split's foot_contact)")
        out["foot"] = planted_foot_speed(joints_hat, contact, foot_count)
        loss = loss + w_foot * out["foot"]
    return dict(loss=loss, **out), idx


def decay_groups(model: MotionVQ, weight_decay: float) -> list:
    """AdamW parameter groups: ``weight_decay`` on the weight matrices of the conv nets, none on the biases
    and the codebooks. A code stands for the encoder outputs near it; decaying it towards zero would pull it
    away from them (and a bias is an offset, not a capacity to restrain), the usual exception for embeddings
    and biases; on a CMU take's held-out windows the matrices alone decayed do better than every parameter
    (docs/results/notes.md)."""
    decayed = lambda name, p: p.dim() >= 2 and not name.startswith("quantizer.")
    named = list(model.named_parameters())
    return [dict(params=[p for n, p in named if decayed(n, p)], weight_decay=weight_decay),
            dict(params=[p for n, p in named if not decayed(n, p)], weight_decay=0.0)]


class _Loss(torch.nn.Module):
    """The training loss as a module's forward, so that DDP can wrap it."""

    def __init__(self, model: MotionVQ, weights: dict):
        super().__init__()
        self.model, self.weights = model, weights

    def forward(self, x, root, joints, contact, foot_count):
        return vq_losses(self.model, x, root, joints, contact=contact, foot_count=foot_count, **self.weights)[0]


def train_vq(model: MotionVQ, split: dict, cfg: VQTrainConfig | None = None, device=None, on_step=None,
             progress: bool = True, fit_normalizer: bool = True, weight_decay: float = 0.0) -> dict:
    """Train ``model`` on a dataset split (``ds.train``). Returns a summary dict.

    ``on_step(step, losses)`` is called after every step (a notebook draws a live curve with it).
    The normaliser is fitted on this split first (``fit_normalizer=False`` keeps the model's: fine-tuning).
    ``weight_decay``: AdamW's decoupled decay towards zero, per unit of learning rate, of the weight
    matrices (:func:`decay_groups`); the pretraining uses none, :func:`finetune_vq` :data:`FINETUNE_WEIGHT_DECAY`.
    """
    cfg = VQTrainConfig() if cfg is None else cfg
    if isinstance(weight_decay, bool) or not isinstance(weight_decay, (int, float)) or not 0 <= weight_decay < float("inf"):
        raise ValueError(f"weight_decay must be a number >= 0, got {weight_decay!r}")
    device = torch.device(device) if device is not None else default_device()
    torch.manual_seed(cfg.seed)
    feats = model.raw_features(split["root"], split["rot6d"])
    if fit_normalizer:
        model.normalizer.fit(feats)
    model.to(device).train()
    x_all, root_all, joints_all = model.normalizer(feats.to(device)), split["root"].to(device), split["joints"].to(device)
    contact_all = split_contact(split).to(device)
    opt = torch.optim.AdamW(decay_groups(model, float(weight_decay)), lr=cfg.lr)
    sched = one_cycle(opt, cfg.lr, cfg.steps, warmup=0.1)
    g = torch.Generator().manual_seed(cfg.seed)
    world = distributed.world()             # several processes: each takes its shard of the global batch
    loss_fn = world.wrap(_Loss(model, cfg.weights), device)
    weights = clip_weights(split, cfg.interaction_weight)
    draw = ((lambda: torch.randint(len(x_all), (cfg.batch_size,), generator=g)) if weights is None else
            (lambda: torch.multinomial(weights, cfg.batch_size, replacement=True, generator=g)))
    t0, resets, hist = time.perf_counter(), 0, []
    # mininterval: a notebook progress bar sends a message per refresh; thousands flood the kernel channel
    bar = tqdm(range(cfg.steps), desc="auto-encoder", disable=not (progress and world.main), mininterval=1.0)
    for step in bar:
        whole = draw()
        b = world.shard(whole).to(device)
        # the global batch's planted count, this process's share of it: the processes' mean gradient is the batch's
        count = planted_count(contact_all[whole.to(device)]) / world.size
        losses = loss_fn(x_all[b], root_all[b], joints_all[b], contact_all[b], count)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if cfg.reset_every and (step + 1) % cfg.reset_every == 0 and step < 0.9 * cfg.steps:
            resets += model.quantizer.reset_dead_codes(world=world)
        vals = {k: float(v.detach()) for k, v in losses.items()}
        hist.append(vals["loss"])
        if step % 20 == 0:
            bar.set_postfix(loss=f"{vals['loss']:.3f}", pos_cm=f"{vals['pos'] * 100:.2f}", refresh=False)
        if on_step is not None:
            on_step(step, vals)
    world.mean_(model.quantizer.usage)      # the code usage each rank tracked on its shard -> the whole batch's
    model.eval()
    return dict(train_seconds=time.perf_counter() - t0, steps=cfg.steps, dead_code_resets=resets, batch_per_rank=cfg.batch_size // world.size,
                final_loss=hist[-1] if hist else float("nan"))


@torch.no_grad()
def evaluate_vq(model: MotionVQ, split: dict, batch_size: int = 256) -> dict:
    """Reconstruction errors (cm: ``mpjpe_cm``, ``root_err_cm``, ``per_joint_cm`` by joint name) and codebook
    statistics on a split."""
    from data_synth.skeleton import JOINT_NAMES

    model.eval()
    dev = next(model.parameters()).device
    err_j, err_r, n, all_idx, per_joint = 0.0, 0.0, 0, [], 0.0
    for s in range(0, len(split["root"]), batch_size):
        root, rot6d, joints = (split[k][s:s + batch_size].to(dev) for k in ("root", "rot6d", "joints"))
        x = model.features(root, rot6d)
        x_hat, idx, _ = model(x)
        root_hat, rot_hat = model.to_motion(x_hat)
        j_hat = motion_joints(root_hat, rot_hat)
        d = (j_hat - joints).norm(dim=-1)                        # (B, T, J)
        err_j += float(d.mean(dim=(1, 2)).sum())
        per_joint = per_joint + d.mean(dim=1).sum(0).cpu()
        err_r += float((root_hat - root).norm(dim=-1).mean(dim=1).sum())
        n += len(root)
        all_idx.append(idx.cpu())
    idx = torch.cat(all_idx)
    K = model.cfg.codes
    return dict(mpjpe_cm=100 * err_j / n, root_err_cm=100 * err_r / n,
                per_joint_cm={k: 100 * float(v) / n for k, v in zip(JOINT_NAMES, per_joint)},
                perplexity_per_book=ProductQuantizer.perplexity(idx, K).tolist(),
                codes_used_frac=ProductQuantizer.usage_fraction(idx, K).tolist())


# AdamW's weight decay in a fine-tune: it keeps a take learnt almost by heart from its train windows lower on
# held-out ones; decay towards the pretrained weights instead made it worse (docs/results/notes.md)
FINETUNE_WEIGHT_DECAY = 1.0


def finetune_vq(model: MotionVQ, split: dict, steps: int | None = None, lr: float = 3e-3, seed: int = 0,
                refit_normalizer: bool = True, progress: bool = True, on_step=None,
                weight_decay: float = FINETUNE_WEIGHT_DECAY):
    """A copy of ``model`` trained ``steps`` more steps (default ``training.budget(300)``) on ``split``;
    ``model`` itself is left as it was. Returns ``(copy, info)``.

    The normaliser is refitted to ``split`` by default: real motion moves joints that synthetic motion
    keeps almost still, and their features, divided by the synthetic data's tiny spread, swamp the loss
    (``bench mocap`` measures it). No dead-code resets: the codebooks are kept. The weights
    decay towards zero (``weight_decay``, :data:`FINETUNE_WEIGHT_DECAY`): a take of a few seconds is
    learnt almost by heart, and the decay keeps the held-out error lower.
    """
    import copy

    from .checkpoint import reproducible

    tuned = copy.deepcopy(model)
    steps = budget(300) if steps is None else steps
    cfg = VQTrainConfig(steps=steps, lr=lr, reset_every=0, seed=seed)
    with reproducible(seed):                  # deterministic kernels: one seed, one result
        info = train_vq(tuned, split, cfg, device=next(model.parameters()).device, on_step=on_step,
                        progress=progress, fit_normalizer=refit_normalizer, weight_decay=weight_decay)
    return tuned, dict(info, config=asdict(cfg), refit_normalizer=refit_normalizer, weight_decay=weight_decay)


def load_vq(path, config: VQConfig | None = None) -> MotionVQ:
    """Rebuild an auto-encoder from its checkpoint alone (or check it against ``config``)."""
    # a checkpoint from before VQConfig.edge was trained with zero padding
    # one from before VQConfig.upsample with the transposed convolution, one from before VQConfig.root in "world"
    blob = load_checkpoint(path, "vq", None if config is None else config.to_dict(),
                           defaults={"edge": "zeros", "upsample": "transposed", "root": "world"})
    try:
        cfg = VQConfig(**blob["config"])
    except TypeError as e:
        raise CheckpointError(f"{path} has an unknown vq config: {e}") from None
    return load_state(MotionVQ(cfg), blob, path)


def pretrained_vq(ds, cfg: VQConfig = VQConfig(), train: VQTrainConfig | None = None, device=None,
                  on_step=None, progress: bool = True, retrain: bool = False):
    """The auto-encoder for ``ds`` trained with ``train``, from the cache if one was trained before.

    The cache key covers the model config, the training config and the dataset's config hash,
    so any change retrains. Returns ``(model, info)``.
    """
    train = VQTrainConfig() if train is None else train
    return train_or_load("vq", cfg.to_dict(), (asdict(train), ds.manifest["config_hash"]), lambda: MotionVQ(cfg),
                         lambda m: train_vq(m, ds.train, train, device=device, on_step=on_step, progress=progress),
                         train.seed, retrain, meta=dict(data=ds.manifest["config_hash"]), device=device)
