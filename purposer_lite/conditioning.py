"""The context Purposer conditions on (Sec. 3.3) and how each piece is embedded.

``Conditions`` holds a batch of context, all in the clip's canonical frame:

- ``points (B, N, 3)`` + ``point_labels (B, N)``: the scene, embedded by a PointNet [37]
  and a linear layer, ``c_s = W_s PointNet(S)``;
- ``action (B,)``: an action label, ``c_a`` = an embedding;
- ``path (B, T', 2)``: the 2D root path, one point per latent step, ``c_p = (W_p (x_t, y_t))_t`` (Eq. 6);
- ``target (B, T', J*3)`` + ``target_mask (B, T')``: target poses (joint positions) at
  chosen latent steps, ``c_f = (W_f p_t)_{t in T}`` (Eq. 7). At generation T is the last step;
  in training, a random subset of steps, each carrying the pose of its own step
  (``random_target_steps``), so that the model learns to put the body where a target says;
- ``goal (B, 2)``: a target root position XY (Table 1's "XY" instead of a full pose);
- ``target_codes (B, T', G)``: the same target pose as the stage-1 auto-encoder's indices
  (the pose held still, encoded; ``pose_codes``) at steps of ``target_mask`` whose target is a
  held final pose, ``-1`` at every other step. Our addition, used when ``GPTConfig.target_code``
  is on: the GPT reads the target in its own token space, where copying it at the last step is
  easy (see ``gpt.py``). Intermediate targets in training (a moving body) carry no indices: a
  held pose's indices are not what a moving body's step gets.

How each signal enters the GPT (prompt token, feature added to every token, or the
future stream) is chosen by ``GPTConfig`` (``gpt.py``).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
from torch import nn

from data_synth.actions import ACTIONS
from data_synth.scene import POINT_LABELS
from data_synth.skeleton import NUM_JOINTS

from .features import FRAMES_PER_STEP, step_ends

TARGET_DIM = NUM_JOINTS * 3
COORDINATES = ("points", "path", "target", "goal")       # in metres; the other fields are labels, indices, a mask


@dataclass
class Conditions:
    points: torch.Tensor | None = None        # (B, N, 3)
    point_labels: torch.Tensor | None = None  # (B, N) int
    action: torch.Tensor | None = None        # (B,) int
    path: torch.Tensor | None = None          # (B, T', 2)
    target: torch.Tensor | None = None        # (B, T', J*3)
    target_mask: torch.Tensor | None = None   # (B, T') bool
    goal: torch.Tensor | None = None          # (B, 2)
    target_codes: torch.Tensor | None = None  # (B, T', G) int, the target pose as indices

    def to(self, device):
        """On ``device``; coordinates as float32 (the models' dtype: float64 or integer input is accepted)."""
        def move(name, v):
            v = torch.as_tensor(v).to(device)
            return v.float() if name in COORDINATES and v.dtype != torch.bool else v
        return Conditions(**{f.name: (None if getattr(self, f.name) is None else move(f.name, getattr(self, f.name)))
                             for f in fields(self)})

    def index(self, idx):
        return Conditions(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[idx])
                             for f in fields(self)})

    def repeat(self, k: int):
        """Each batch element k times in a row (for K samples with the same inputs)."""
        return Conditions(**{f.name: (None if getattr(self, f.name) is None
                                      else getattr(self, f.name).repeat_interleave(k, dim=0)) for f in fields(self)})

    def check_types(self) -> None:
        """Every given field a tensor with a batch dimension, of a usable dtype (a ValueError naming it)."""
        ints = ("point_labels", "action", "target_codes")
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            if not isinstance(v, torch.Tensor):
                raise ValueError(f"Conditions.{f.name} must be a torch.Tensor, got {type(v).__name__}")
            if v.dim() == 0:
                raise ValueError(f"Conditions.{f.name} must have a batch dimension, got a scalar")
            if v.is_complex():
                raise ValueError(f"Conditions.{f.name} must hold real numbers, got {v.dtype}")
            if f.name in ints and (v.is_floating_point() or v.dtype == torch.bool):
                raise ValueError(f"Conditions.{f.name} must hold integer labels or indices, got {v.dtype}")
            if f.name == "target_mask" and v.dtype != torch.bool:
                raise ValueError(f"Conditions.target_mask must be a bool tensor, got {v.dtype}")
            if f.name not in ints and f.name != "target_mask" and v.dtype == torch.bool:
                raise ValueError(f"Conditions.{f.name} must hold numbers, got {v.dtype}")

    def batch_size(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                return v.shape[0]
        return None

    def validate(self, steps: int, room_radius: float = 20.0) -> None:
        """Clear errors for malformed context (shapes, NaN, unknown labels, absurd coordinates)."""
        self.check_types()
        B = self.batch_size()
        if B == 0:
            raise ValueError("the conditions hold an empty batch (B = 0): give at least one clip")

        def need(name, shape, x):
            if x is None:
                return
            if tuple(x.shape) != tuple(shape):
                raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(x.shape)}")
            if x.is_floating_point() and not torch.isfinite(x).all():
                raise ValueError(f"{name} contains NaN or inf values")

        if self.points is not None:
            if self.points.dim() != 3 or self.points.shape[-1] != 3:
                raise ValueError(f"points must be (B, N, 3), got {tuple(self.points.shape)}")
            if self.points.shape[1] == 0:
                raise ValueError("points must hold at least one scene point per clip, got N = 0")
            need("points", (B, self.points.shape[1], 3), self.points)
            need("point_labels", (B, self.points.shape[1]), self.point_labels)
            if self.point_labels is not None and (self.point_labels.min() < 0 or self.point_labels.max() >= len(POINT_LABELS)):
                raise ValueError(f"point_labels must be in [0, {len(POINT_LABELS)})")
        if self.action is not None:
            need("action", (B,), self.action)
            if self.action.min() < 0 or self.action.max() >= len(ACTIONS):
                raise ValueError(f"unknown action index {int(self.action.max())}; actions are {list(ACTIONS)}")
        need("path", (B, steps, 2), self.path)
        if self.path is not None and self.path.abs().max() > room_radius:
            raise ValueError(f"path goes {float(self.path.abs().max()):.1f} m from the clip origin, "
                             f"beyond {room_radius} m: outside any room")
        need("target", (B, steps, TARGET_DIM), self.target)
        need("target_mask", (B, steps), self.target_mask)
        if (self.target is None) != (self.target_mask is None):
            raise ValueError("target and target_mask go together")
        need("goal", (B, 2), self.goal)
        for name, x in (("goal", self.goal), ("target", self.target)):
            if x is not None and x.numel() and x.abs().max() > room_radius:
                raise ValueError(f"{name} is {float(x.abs().max()):.1f} m from the clip origin, beyond {room_radius} m: "
                                 f"outside any room")
        if self.target_codes is not None:
            tc = self.target_codes
            if tc.dim() != 3 or tuple(tc.shape[:2]) != (B, steps):
                raise ValueError(f"target_codes must have shape ({B}, {steps}, G), got {tuple(tc.shape)}")
            if tc.is_floating_point() or (tc.numel() and tc.min() < -1):
                raise ValueError("target_codes must be integer indices (conditioning.pose_codes), -1 where absent")
            if self.target_mask is None:
                raise ValueError("target_codes need a target_mask saying which steps carry them")


@torch.no_grad()
def pose_codes(vq, root: torch.Tensor, rot6d: torch.Tensor, hold: int = 16) -> torch.Tensor:
    """The auto-encoder's indices ``(B, G)`` of a static pose ``root (B, 3)``, ``rot6d (B, J, 6)``
    (clip frame): the pose held still for ``hold`` frames, encoded, last latent step.

    A held pose is what the end of a sit or lie clip looks like, so these are close to the
    indices the real final step gets (nearly every book agrees with ``hold=16``; fewer frames leave the
    causal encoder's window half empty)."""
    if root.dim() != 2 or root.shape[-1] != 3 or rot6d.dim() != 3 or rot6d.shape[0] != root.shape[0]:
        raise ValueError(f"a target pose is root (B, 3) and rot6d (B, J, 6), got {tuple(root.shape)} and "
                         f"{tuple(rot6d.shape)}")
    dev = next(vq.parameters()).device
    out = []
    for s in range(0, len(root), 512):
        r = root[s:s + 512, None].expand(-1, hold, -1).contiguous().to(dev)
        q = rot6d[s:s + 512, None].expand(-1, hold, -1, -1).contiguous().to(dev)
        out.append(vq.encode(r, q)[:, -1].cpu())
    return torch.cat(out) if out else torch.zeros(0, vq.cfg.groups, dtype=torch.long)


def with_target_codes(cond: Conditions, vq, root: torch.Tensor, rot6d: torch.Tensor) -> Conditions:
    """A copy of ``cond`` whose ``target_codes`` hold the target pose ``(root (B, 3), rot6d (B, J, 6))``
    as indices at the steps of ``cond.target_mask``."""
    if cond.target_mask is None:
        raise ValueError("with_target_codes needs a target_mask (the steps that carry the target)")
    codes = pose_codes(vq, root, rot6d)                                  # (B, G)
    mask = cond.target_mask.cpu()[..., None]
    return replace(cond, target_codes=torch.where(mask, codes[:, None], -1))   # (B, T', G), -1: no target


def target_at_last_step(joints: torch.Tensor, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A target pose ``joints (B, J, 3)`` placed at the last of ``steps`` latent steps, the pattern of generation
    (Sec. 3.3: "we chose the last pose"): ``target (B, T', TARGET_DIM)`` (zeros elsewhere) and
    ``target_mask (B, T')`` (True at the last step only)."""
    B = joints.shape[0]
    target = torch.zeros(B, steps, TARGET_DIM)
    target[:, -1] = joints.flatten(-2)
    mask = torch.zeros(B, steps, dtype=torch.bool)
    mask[:, -1] = True
    return target, mask


def conditions_from_split(split: dict, steps: int, idx=None, factor: int = FRAMES_PER_STEP, vq=None) -> Conditions:
    """Training-time context of dataset clips: the ground-truth path, final pose and position.

    The path is the root XY at the last frame of each latent step; the target is the
    final frame's joints, placed at the last step (Sec. 3.3: "we chose the last pose").
    Given the auto-encoder ``vq``, the final pose is also added as indices (``target_codes``).
    """
    sel = slice(None) if idx is None else idx
    root, joints = split["root"][sel], split["joints"][sel]
    B, T = root.shape[:2]
    if T != steps * factor:
        raise ValueError(f"{T} frames do not make {steps} latent steps of {factor} frames")
    path = step_ends(root, factor)[..., :2]                                  # (B, T', 2)
    target, mask = target_at_last_step(joints[:, -1], steps)
    cond = Conditions(points=split["points"][sel], point_labels=split["point_labels"][sel].long(),
                      action=split["action"][sel], path=path, target=target, target_mask=mask,
                      goal=root[:, -1, :2])
    if vq is not None:
        cond = with_target_codes(cond, vq, root[:, -1], split["rot6d"][sel][:, -1])
    return cond


class TargetSteps:
    """Eq. 7's set T at training time: a random subset of the latent steps, each carrying the
    pose (joint positions) of its own step, drawn afresh for every batch.

    A clip keeps the generation-time pattern, T = {last step}, with probability ``p_only_last``;
    otherwise every step after the first (the observed one) joins T with probability ``p_step``,
    and the last step with ``p_last``. Targets only at the last step would teach the model one fact
    per clip; waypoints teach it, at many steps, that the body goes where the target is; and half
    the clips keep the pattern it is sampled with (a target 31 steps away, none in between: with
    waypoints in every clip, the interaction model's samples ended far from their target).
    The last step's indices (``target_codes``) stay where the last step is in T; intermediate
    steps carry none (-1).

    ``split``: a dataset split (``joints (N, T, J, 3)``); ``codes (N, G)``: the final poses as
    indices, or None."""

    def __init__(self, split: dict, steps: int, factor: int = FRAMES_PER_STEP, codes: torch.Tensor | None = None,
                 p_step: float = 0.1, p_last: float = 0.9, p_only_last: float = 0.5):
        joints = split["joints"]
        if joints.shape[1] != steps * factor:
            raise ValueError(f"{joints.shape[1]} frames do not make {steps} latent steps of {factor} frames")
        self.step_joints = step_ends(joints, factor).flatten(-2)             # (N, T', J*3): each step's last frame
        self.codes, self.p_step, self.p_last, self.p_only_last = codes, p_step, p_last, p_only_last

    def apply(self, cond: Conditions, rows: torch.Tensor, generator: torch.Generator) -> Conditions:
        """``cond`` (the conditions of clips ``rows``) with T drawn at random."""
        B, Tp = len(rows), self.step_joints.shape[1]
        u = torch.rand(B, Tp, generator=generator)
        only_last = torch.rand(B, generator=generator) < self.p_only_last
        mask = torch.zeros(B, Tp, dtype=torch.bool)
        mask[:, 1:-1] = (u[:, 1:-1] < self.p_step) & ~only_last[:, None]
        mask[:, -1] = (u[:, -1] < self.p_last) | only_last
        target = self.step_joints[rows] * mask[..., None]
        out = replace(cond, target=target.to(cond.target), target_mask=mask.to(cond.target_mask.device))
        if self.codes is not None:
            last = torch.full((B, Tp, self.codes.shape[-1]), -1, dtype=torch.long)
            last[:, -1] = torch.where(mask[:, -1:], self.codes[rows], -1)
            out = replace(out, target_codes=last.to(cond.target_mask.device))
        return out


class PointNet(nn.Module):
    """PointNet [37]: a shared per-point MLP, then a max over points (order-invariant).

    Training shortcut (same values, same gradients): the max keeps one point per channel, and
    only that point receives a gradient. So under autograd the MLP first runs on every point
    without a graph, to find each channel's winning point, and then again, with a graph, on the
    winners only (at most ``2 width`` points per cloud instead of N): about a third of the
    training step's time on the tiny preset, halved."""

    def __init__(self, width: int, out: int):
        super().__init__()
        n_in = 3 + len(POINT_LABELS)
        self.mlp = nn.Sequential(nn.Linear(n_in, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                 nn.Linear(width, 2 * width))
        self.proj = nn.Linear(2 * width, out)        # W_s

    def forward(self, points, labels):               # (B, N, 3), (B, N) -> (B, out)
        onehot = torch.nn.functional.one_hot(labels.long(), len(POINT_LABELS)).to(points)
        x = torch.cat([points, onehot], -1)          # (B, N, n_in)
        if not (torch.is_grad_enabled() and any(p.requires_grad for p in self.mlp.parameters())):
            return self.proj(self.mlp(x).max(dim=1).values)
        with torch.no_grad():
            win = self.mlp(x).argmax(dim=1)          # (B, 2w): the point each channel keeps
        sel = torch.gather(x, 1, win[..., None].expand(-1, -1, x.shape[-1]))   # (B, 2w, n_in)
        h = self.mlp(sel)                            # (B, 2w, 2w): channel c of winner c is the max
        return self.proj(torch.diagonal(h, dim1=1, dim2=2))
