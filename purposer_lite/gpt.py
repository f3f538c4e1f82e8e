"""Stage 2 (Sec. 3.1-3.3): the auto-regressive model over latent indices, with every
conditioning mechanism of the paper, switchable by config.

Sequence layout (P prompt tokens, then one position per latent step)::

    position:  0 .. P-1        P        P+1        ...   P+T'-1
    input:     prompts     <start>    emb(z_0)     ...  emb(z_{T'-2})
    predicts:     -          z_0        z_1        ...    z_{T'-1}

- a token is the sum of G per-book embeddings of its indices; G factorised heads give
  ``p(z_t) = prod_g p(z_t^g | z_<t, c)`` (Eq. 1, one softmax per book);
- **prompting** (Eq. 2): scene / action / target become extra tokens before ``<start>``;
- **feature-level** (Eq. 3): the same signals are added to every step's input; a per-step
  signal (the path) enters at its own step only, so under causal masking step t only ever
  sees ``c_<=t`` (Fig. 3c) -- the model must *guess* where the path goes next;
- **future stream** (Eq. 4): a second, non-causal stack over the per-step condition
  sequence ``g^0 = (W_p (x_t, y_t) + W_f p_t [t in T] + ...)_t``; after causal layer l its
  features ``g^l`` are added to the causal features, ``h~^l_t = h^l_t + g^l_t``. Every
  ``g^l_t`` sees all conditions ``c_1..c_T'``, while the causal path still sees only
  ``z_<t``: future *information* without future *tokens*.

Our addition, ``target_code`` (on in the interaction configuration): the target pose also
enters as the auto-encoder's indices of that pose held still (``conditioning.pose_codes``),
embedded with the GPT's own token embeddings, next to ``W_f p``. A linear map of joint
positions tells the model roughly where to end; the indices tell it *which tokens* end
there, and copying a token is what a GPT does well (Table 1, rows 8 and 9).

Our second addition, ``odometry`` (on in both configurations): the input of step t also carries
where the tokens ``z_0 .. z_{t-1}`` have taken the body, ``p_t = sum_{s<t} d(z_s)``, with ``d`` a
fixed per-book, per-code displacement fitted to the training set by least squares (``fit_odometry``),
and, as feature-level conditioning (Eq. 3), where the conditions want the body seen from there: the
path's point of step t minus ``p_t``, the next target's pelvis (the next step of T) minus ``p_t``, and
the steps left until it. A token sequence encodes velocities; to end at a target the model must know
how far it has come, and summing tens of token embeddings in its head is beyond a small GPT. The
offsets enter saturated, ``tanh(10 d)`` (and ``tanh(30 d)`` for the path), through a small MLP: the
last few centimetres decide where a body sits, and a linear map of metres weighs them by their size.
In sampling ``p_t`` is the table's estimate from the sampled tokens (``odometry_sample="tokens"``) or,
for the interaction model (``"decoder"``, ``sampling.decoded_position``), the auto-encoder's decoding of
the tokens sampled so far, read at the end of step t-2, plus the table's step t-1 (the decoder has seen
no step after t-1 yet, and those still move its last frames): the decoding drifts less than the table.
In training it is the same estimate (``odometry_train="tokens"``, the locomotion model) or where the
data's body really was (``"data"``, ``step_displacements``, the interaction model): then the model learns
that the offsets it reads are exact and steers by them rather than discounting them as noise. The
locomotion model keeps the table's estimate: its path gives an offset at every step, which it learns to
copy, and it would be misled by an estimate better in training than in sampling. It is causal in the
tokens: ``p_t`` reads steps before t only. What each choice measured is in ``docs/results/notes.md``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from data_synth.actions import ACTIONS
from data_synth.checks import check_sizes
from data_synth.skeleton import JOINT_INDEX

from .conditioning import TARGET_DIM, Conditions, PointNet
from .features import FRAMES_PER_STEP, step_ends

FEET = [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]]
# the odometry's features per step, in the order ``odometry_inputs`` lays them out: (what, width). The target's
# points are its pelvis and the mid-point of its feet, 2 numbers each
ODO_PARTS = (("position", 2), ("to the path", 2), ("to the next target's pelvis and feet", 4),
             ("the same per step left", 4), ("steps to that target, of T'", 1), ("whether there is one", 1),
             ("tanh of the offsets to the target", 4), ("tanh of the offset to the path", 2),
             ("tanh of the offset to the path, finer", 2))
ODO_DIM = sum(width for _, width in ODO_PARTS)
ODO_GAINS = (10.0, 10.0, 30.0)   # 1/m: tanh(10 d) for the target's offsets, tanh(10 d) and tanh(30 d) for the path's

MODES = {"scene": ("none", "prompt", "feature"), "action": ("none", "prompt", "feature"),
         "path": ("none", "feature", "stream"), "target": ("none", "pose", "xy"),
         "target_via": ("prompt", "feature", "stream"), "odometry_train": ("tokens", "data"),
         "odometry_sample": ("tokens", "decoder")}


@dataclass(frozen=True)
class GPTConfig:
    groups: int = 8             # G, must match the auto-encoder
    codes: int = 128            # K per book, as VQConfig.codes (gpt_config_for copies the auto-encoder's)
    steps: int = 32             # T' (latent steps per clip)
    n_layer: int = 3
    n_head: int = 4
    n_embd: int = 96
    dropout: float = 0.0
    point_width: int = 64
    scene: str = "none"         # none | prompt | feature
    action: str = "none"        # none | prompt | feature
    path: str = "none"          # none | feature | stream
    target: str = "none"        # none | pose (final joints) | xy (final root position)
    target_via: str = "prompt"  # prompt | feature | stream
    target_code: bool = False   # also give the target pose as its stage-1 indices (our addition)
    odometry: bool = False      # tell each step where the past tokens have taken the body (our addition)
    odometry_train: str = "tokens"   # what it reads in training: the tokens' estimate (as in sampling) | the data's
    odometry_sample: str = "tokens"  # what it reads in sampling: the tokens' estimate | the auto-encoder's decoding
    train_actions: tuple = ()   # the actions whose clips it is trained on (empty: every clip)
    late_weight: float = 1.0    # training loss weight of the last step against the first's 1, ramped (``step_weights``)

    def __post_init__(self):
        check_sizes("GPTConfig", 1, groups=self.groups, steps=self.steps, n_layer=self.n_layer, n_head=self.n_head,
                    n_embd=self.n_embd, point_width=self.point_width)
        check_sizes("GPTConfig", 2, codes=self.codes)
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"GPTConfig.dropout must be in [0, 1), got {self.dropout!r}")
        for k, allowed in MODES.items():
            if getattr(self, k) not in allowed:
                raise ValueError(f"GPTConfig.{k} must be one of {allowed}, got {getattr(self, k)!r}")
        if isinstance(self.train_actions, list):
            object.__setattr__(self, "train_actions", tuple(self.train_actions))
        if not isinstance(self.train_actions, tuple) or any(a not in ACTIONS for a in self.train_actions):
            raise ValueError(f"GPTConfig.train_actions must be a tuple of actions from {ACTIONS}, "
                             f"got {self.train_actions!r}")
        if not (isinstance(self.late_weight, (int, float)) and not isinstance(self.late_weight, bool)
                and 1.0 <= self.late_weight < float("inf")):
            raise ValueError(f"GPTConfig.late_weight must be a finite number >= 1, got {self.late_weight!r}")
        for k, v in (("odometry_train", "data"), ("odometry_sample", "decoder")):
            if getattr(self, k) == v and not self.odometry:
                raise ValueError(f"GPTConfig.{k}={v!r} needs odometry=True (it says what the odometry reads)")
        if self.target_code and self.target != "pose":
            raise ValueError(f"GPTConfig.target_code needs target='pose', got target={self.target!r}")
        if self.n_embd % self.n_head:
            raise ValueError(f"n_embd ({self.n_embd}) must be divisible by n_head ({self.n_head})")

    @property
    def stream(self) -> bool:
        return self.path == "stream" or (self.target != "none" and self.target_via == "stream")

    @property
    def prompts(self) -> tuple:
        p = [k for k in ("scene", "action") if getattr(self, k) == "prompt"]
        if self.target != "none" and self.target_via == "prompt":
            p.append("target")
        return tuple(p)

    def to_dict(self):
        return asdict(self)

    # the paper's configurations (Table 1; Sec. 3.5)
    @classmethod
    def unconditional(cls, **kw):
        return cls(**kw)

    @classmethod
    def locomotion(cls, **kw):
        """Row 6: future stream, scene prompt, path, target XY (plus action and first pose), with odometry
        (our addition, see the module docstring), trained on the walk and idle clips only: the planner asks it
        to walk, and trained on every clip it sat down at the end of half the planner's walks (a path that
        slows down near a chair is a sit clip's path; the action prompt did not outweigh that)."""
        return cls(**{**dict(scene="prompt", action="prompt", path="stream", target="xy", target_via="stream",
                             odometry=True, train_actions=("walk", "idle")), **kw})

    @classmethod
    def interaction(cls, **kw):
        """Row 8: future stream, scene prompt, target pose, no path (plus action and first pose),
        with the target pose also given as indices (``target_code``, our addition: Table 1 row 9) and odometry,
        trained on where the data's body really went (``odometry_train="data"``) and sampled reading where the
        auto-encoder's decoding of the steps so far puts it (``odometry_sample="decoder"``, see the module docstring).
        Its overfitting is held back by ``GPTTrainConfig.corrupt``, not dropout, whose masks slow a CPU step.

        Trained on the sit, lie and stand-up clips only (the planner asks it for nothing else), with the loss of
        late steps weighted up to 25 times the first's (``late_weight``, see :func:`step_weights`): the last
        steps decide where the body ends and whether it touches its seat. The price is the walk there, which
        gets a small share of the loss and whose feet slide; a milder ramp slides less in ``bench gpt`` but ends
        the planner's interactions farther from their targets.
        Table 1's row 9 keeps the conditioning and trains like the other rows. What each choice measured is in
        ``docs/results/notes.md``."""
        return cls(**{**dict(scene="prompt", action="prompt", target="pose", target_via="stream", target_code=True,
                             odometry=True, odometry_train="data", odometry_sample="decoder",
                             train_actions=("sit", "lie", "stand_up"),
                             late_weight=25.0), **kw})


class SelfAttention(nn.Module):
    def __init__(self, cfg: GPTConfig, causal: bool):
        super().__init__()
        self.qkv = nn.Linear(cfg.n_embd, 3 * cfg.n_embd)
        self.proj = nn.Linear(cfg.n_embd, cfg.n_embd)
        self.drop = nn.Dropout(cfg.dropout)         # on the output, not the attention weights (that would leave
        self.nh, self.causal = cfg.n_head, causal    # the CPU's fused attention kernel for a much slower one)

    def forward(self, x, cache=None):
        B, T, C = x.shape
        q, k, v = self.qkv(x).split(C, dim=2)
        q, k, v = (t.view(B, T, self.nh, C // self.nh).transpose(1, 2) for t in (q, k, v))   # (B, nh, T, hs)
        if cache is not None:                        # append to the keys/values of earlier positions
            if cache.get("k") is not None:
                k, v = torch.cat([cache["k"], k], 2), torch.cat([cache["v"], v], 2)
            cache["k"], cache["v"] = k, v
        # with a cache and one new query, the query is the last position: it may see all keys
        causal = self.causal and q.shape[2] > 1
        if causal and k.shape[2] != q.shape[2]:
            raise RuntimeError("a multi-token step on a non-empty cache is not supported")
        y = F.scaled_dot_product_attention(q, k, v, is_causal=causal)
        return self.drop(self.proj(y.transpose(1, 2).reshape(B, T, C)))


class Block(nn.Module):
    def __init__(self, cfg: GPTConfig, causal: bool):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(cfg.n_embd), nn.LayerNorm(cfg.n_embd)
        self.attn = SelfAttention(cfg, causal)
        self.mlp = nn.Sequential(nn.Linear(cfg.n_embd, 4 * cfg.n_embd), nn.GELU(), nn.Linear(4 * cfg.n_embd, cfg.n_embd),
                                 nn.Dropout(cfg.dropout))

    def forward(self, x, cache=None):
        x = x + self.attn(self.ln1(x), cache)
        return x + self.mlp(self.ln2(x))


class PurposerGPT(nn.Module):
    def __init__(self, cfg: GPTConfig = GPTConfig()):
        super().__init__()
        self.cfg = cfg
        C = cfg.n_embd
        self.tok = nn.ModuleList(nn.Embedding(cfg.codes, C) for _ in range(cfg.groups))
        self.start = nn.Parameter(torch.zeros(C))
        self.pos = nn.Embedding(cfg.steps + len(cfg.prompts), C)
        uses = lambda sig: getattr(cfg, sig) != "none"
        self.scene_enc = PointNet(cfg.point_width, C) if uses("scene") else None
        self.action_enc = nn.Embedding(len(ACTIONS), C) if uses("action") else None
        self.path_enc = nn.Linear(2, C) if uses("path") else None                     # W_p (Eq. 6)
        if cfg.target == "pose":
            self.target_enc = nn.Linear(TARGET_DIM, C)                                 # W_f / W_ao (Eq. 7)
        elif cfg.target == "xy":
            self.target_enc = nn.Linear(2, C)
        else:
            self.target_enc = None
        if cfg.stream:
            self.mask_emb = nn.Parameter(torch.zeros(C))        # "this step carries a target"
            self.stream_pos = nn.Embedding(cfg.steps, C)
            self.stream = nn.ModuleList(Block(cfg, causal=False) for _ in range(cfg.n_layer))
        if cfg.odometry:
            # displacement (m, clip frame) of the body during a step, per book and code: fitted to the data
            # (``fit_odometry``) before training, stored with the weights; summed over books
            self.register_buffer("odo_table", torch.zeros(cfg.groups, cfg.codes, 2))
            # an MLP, not one linear map: a linear map of offsets in metres weighs a small miss by its size
            self.odo_enc = nn.Sequential(nn.Linear(ODO_DIM, C), nn.GELU(), nn.Linear(C, C))
        self.blocks = nn.ModuleList(Block(cfg, causal=True) for _ in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(C)
        self.head = nn.Linear(C, cfg.groups * cfg.codes)        # G factorised heads, one matmul
        self.apply(self._init)

    @staticmethod
    def _init(m):
        if isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, std=0.02)
        if isinstance(m, nn.Linear) and m.bias is not None:
            nn.init.zeros_(m.bias)

    # --- pieces ---------------------------------------------------------------------------------
    def embed_tokens(self, idx):
        """``(B, T', G)`` indices -> ``(B, T', C)`` token features (sum over books)."""
        if idx.dim() != 3 or idx.shape[-1] != self.cfg.groups:
            raise ValueError(f"indices must be (B, T', {self.cfg.groups}), got {tuple(idx.shape)}")
        if idx.numel() and (idx.min() < 0 or idx.max() >= self.cfg.codes):
            raise ValueError(f"indices must be in [0, {self.cfg.codes})")
        return sum(emb(idx[..., g]) for g, emb in enumerate(self.tok))

    def step_displacement(self, idx):
        """Odometry: ``(B, T', G)`` indices -> ``(B, T', 2)`` how far each step moves the body (m)."""
        return self.odo_table[torch.arange(self.cfg.groups, device=idx.device), idx].sum(-2)

    def steer(self, cond: Conditions, steps: int, batch: int, device):
        """Where the conditions want the body, per step: ``(path (B, T', 2) or None, target pelvis and feet xy (B, T', 4),
        steps until that target (B, T'), has a target (B, T'))``. The target of step t is the next step
        ``s >= t`` of the set T (the target pose's pelvis, or the goal at the last step)."""
        cfg = self.cfg
        ar = torch.arange(steps, device=device)
        if cfg.target == "pose":
            j = cond.target.view(batch, steps, -1, 3)
            txy = torch.cat([j[..., 0, :2], j[..., FEET, :2].mean(-2)], -1)             # pelvis, feet (B, T', 4)
            mask = cond.target_mask
        elif cfg.target == "xy":
            txy = cond.goal[:, None].expand(batch, steps, 2).repeat(1, 1, 2)
            mask = (ar == steps - 1)[None].expand(batch, steps)
        else:
            txy, mask = torch.zeros(batch, steps, 4, device=device), torch.zeros(batch, steps, dtype=torch.bool, device=device)
        at = torch.where(mask, ar, steps)                                              # (B, T')
        nxt = torch.cummin(at.flip(1), dim=1).values.flip(1)                           # next target step >= t
        has = nxt < steps
        q = torch.gather(txy, 1, nxt.clamp(max=steps - 1)[..., None].expand(-1, -1, 4))
        return (cond.path if cfg.path != "none" else None), q, (nxt - ar + 1).float(), has

    def odometry_features(self, pos, steer, t0: int = 0):
        """The embedded :meth:`odometry_inputs`, ``(B, n, C)``."""
        return self.odo_enc(self.odometry_inputs(pos, steer, t0))

    def odometry_inputs(self, pos, steer, t0: int = 0):
        """``ODO_DIM`` numbers for steps ``t0 .. t0 + n - 1`` from ``pos (B, n, 2)``, the body's position
        at the start of each (odometry), and the ``steer`` of :meth:`steer`: the position, the path's
        next point and the next target relative to it, the same per step left, the steps to that target
        (a fraction of T'), whether there is one, then ``tanh(g d)`` of the offsets ``d`` (gains ``ODO_GAINS``)."""
        path, q, tau, has = steer
        sl = slice(t0, t0 + pos.shape[1])
        to_path = path[:, sl] - pos if path is not None else torch.zeros_like(pos)
        h = has[:, sl, None].float()
        to_q = (q[:, sl] - pos.repeat(1, 1, 2)) * h
        gq, gp1, gp2 = ODO_GAINS                     # near the goal the last centimetres decide: the same offsets, saturating
        return torch.cat([pos, to_path, to_q, to_q / tau[:, sl, None], tau[:, sl, None] / self.cfg.steps * h, h,
                          torch.tanh(gq * to_q), torch.tanh(gp1 * to_path), torch.tanh(gp2 * to_path)], -1)

    def embed_target_codes(self, codes):
        """``(B, T', G)`` target indices, -1 where a step carries none -> ``(B, T', C)`` (zero there)."""
        present = (codes >= 0).all(-1, keepdim=True)
        return self.embed_tokens(codes.clamp_min(0)) * present

    def _target_vec(self, cond: Conditions):
        """The target as one vector per clip (for prompt / feature use), ``(B, C)``."""
        if self.cfg.target == "pose":
            m = cond.target_mask.float()
            last = (cond.target * m[..., None]).sum(1) / m.sum(1, keepdim=True).clamp_min(1)
            vec = self.target_enc(last)
            if self.cfg.target_code:
                vec = vec + (self.embed_target_codes(cond.target_codes) * m[..., None]).sum(1) / m.sum(1, keepdim=True).clamp_min(1)
            return vec
        return self.target_enc(cond.goal)

    def _require(self, cond: Conditions, steps: int):
        need = {"scene": ("points", "point_labels"), "action": ("action",), "path": ("path",)}
        for sig, names in need.items():
            if getattr(self.cfg, sig) != "none":
                for n in names:
                    if getattr(cond, n) is None:
                        raise ValueError(f"this model is conditioned on {sig} ({self.cfg.__dict__[sig]}): "
                                         f"Conditions.{n} is missing")
        if self.cfg.target == "pose" and (cond.target is None or cond.target_mask is None):
            raise ValueError("this model is conditioned on a target pose: Conditions.target / target_mask missing")
        if self.cfg.target == "xy" and cond.goal is None:
            raise ValueError("this model is conditioned on a target position: Conditions.goal is missing")
        if self.cfg.target_code:
            if cond.target_codes is None:
                raise ValueError("this model reads the target pose as indices too (target_code): Conditions.target_codes "
                                 "is missing; add them with conditioning.with_target_codes(cond, vq, root, rot6d)")
            if cond.target_codes.shape[-1] != self.cfg.groups or cond.target_codes.max() >= self.cfg.codes:
                raise ValueError(f"target_codes must be (B, T', {self.cfg.groups}) indices in [0, {self.cfg.codes}), got "
                                 f"shape {tuple(cond.target_codes.shape)} and max {int(cond.target_codes.max())}")
        cond.validate(steps)

    def context(self, cond: Conditions, steps: int, batch: int, device):
        """Everything the condition contributes, computed once per sample:
        prompt tokens ``(B, P, C)``, per-step additions ``(B, T', C)``, stream input ``g^0 (B, T', C)`` or None."""
        cfg, C = self.cfg, self.cfg.n_embd
        self._require(cond, steps)
        vec = {}
        if cfg.scene != "none":
            vec["scene"] = self.scene_enc(cond.points, cond.point_labels)
        if cfg.action != "none":
            vec["action"] = self.action_enc(cond.action)
        if cfg.target != "none" and cfg.target_via != "stream":
            vec["target"] = self._target_vec(cond)
        prompts = torch.stack([vec[p] for p in cfg.prompts], 1) if cfg.prompts else torch.zeros(batch, 0, C, device=device)
        add = torch.zeros(batch, steps, C, device=device)
        for k in ("scene", "action"):
            if getattr(cfg, k) == "feature":
                add = add + vec[k][:, None]
        if cfg.target != "none" and cfg.target_via == "feature":
            add = add + vec["target"][:, None]
        if cfg.path == "feature":
            add = add + self.path_enc(cond.path)           # step t sees only its own path point
        g0 = None
        if cfg.stream:
            g0 = self.stream_pos.weight[:steps][None].expand(batch, steps, C)
            if cfg.path == "stream":
                g0 = g0 + self.path_enc(cond.path)
            if cfg.target != "none" and cfg.target_via == "stream":
                if cond.target_mask is not None:
                    m = cond.target_mask.float()[..., None]
                else:                                      # a target position without a mask: the last step
                    m = torch.zeros(batch, steps, 1, device=device)
                    m[:, -1] = 1
                tgt = self.target_enc(cond.target) if cfg.target == "pose" else self.target_enc(cond.goal)[:, None]
                if cfg.target_code:
                    tgt = tgt + self.embed_target_codes(cond.target_codes)
                g0 = g0 + m * (tgt + self.mask_emb)
        return prompts, add, g0

    def stream_features(self, g0):
        """Eq. 4's non-causal stack: ``[g^1, ..., g^L]``, each ``(B, T', C)``."""
        out, g = [], g0
        for blk in self.stream:
            g = blk(g)
            out.append(g)
        return out

    # --- full forward ---------------------------------------------------------------------------
    def forward(self, idx, cond: Conditions | None = None, steps: int | None = None, tok_override=None,
                g0_override=None, layer: int | None = None, displacement=None):
        """Logits ``(B, T', G, K)`` for every step of ``idx (B, T', G)`` (teacher forcing).

        ``steps`` is the length of the per-step conditions when ``idx`` is only a prefix of
        the sequence (default ``T'``). ``tok_override`` / ``g0_override`` replace the token
        embeddings / stream input (used to measure dependency maps by gradients, ``masks.py``);
        ``layer`` returns the step features ``(B, T', C)`` after that causal layer (1-based) instead.
        ``displacement (B, T', 2)``: how far each step of ``idx`` really moved the body, for the odometry
        (training reads the data's, see :meth:`nll`); default the table's estimate from the indices.
        """
        B, Tp = idx.shape[:2]
        steps = steps or Tp
        if Tp > steps or steps > self.cfg.steps:
            raise ValueError(f"{Tp} latent steps (of {steps}) exceed the model's maximum of {self.cfg.steps}")
        cond = cond or Conditions()
        prompts, add, g0 = self.context(cond, steps, B, idx.device)
        add = add[:, :Tp]
        if g0_override is not None:
            g0 = g0_override
        tok = self.embed_tokens(idx) if tok_override is None else tok_override           # (B, T', C)
        inp = torch.cat([self.start.expand(B, 1, -1), tok[:, :-1]], 1) + add              # predicts z_0..z_{T'-1}
        if self.cfg.odometry:                 # step t is told where z_0..z_{t-1} took the body (causal)
            if displacement is None:
                displacement = self.step_displacement(idx)
            elif displacement.shape != (B, Tp, 2):
                raise ValueError(f"displacement must be ({B}, {Tp}, 2), got {tuple(displacement.shape)}")
            track = displacement.cumsum(1)                                                # (B, T', 2) after each step
            pos = torch.cat([torch.zeros_like(track[:, :1]), track[:, :-1]], 1)           # at the start of each step
            inp = inp + self.odometry_features(pos, self.steer(cond, steps, B, idx.device))
        x = torch.cat([prompts, inp], 1)
        P = prompts.shape[1]
        x = x + self.pos.weight[: P + Tp][None]
        gs = self.stream_features(g0) if g0 is not None else None
        for l, blk in enumerate(self.blocks):
            x = blk(x)
            if gs is not None:                                                            # h~^l_t = h^l_t + g^l_t
                x = torch.cat([x[:, :P], x[:, P:] + gs[l][:, :Tp]], 1)
            if layer is not None and l + 1 == layer:
                return x[:, P:]
        logits = self.head(self.ln_f(x[:, P:]))
        return logits.view(B, Tp, self.cfg.groups, self.cfg.codes)

    def nll(self, idx, cond=None, mask=None, skip: int = 0, inputs=None, displacement=None):
        """Mean negative log-likelihood (nats per index) of ``idx`` over valid steps ``>= skip``.

        ``inputs`` (training): the indices to read as the past instead of ``idx`` (corrupted ones,
        see ``train_gpt.corrupt``); odometry still reads ``idx``, the steps really taken, or
        ``displacement (B, T', 2)``, the data's own per-step root displacement (training, see
        :func:`step_displacements`)."""
        logits = self(idx, cond, tok_override=None if inputs is None else self.embed_tokens(inputs),
                      displacement=displacement)
        ce = F.cross_entropy(logits.flatten(0, 2), idx.flatten(), reduction="none").view(idx.shape)  # (B, T', G)
        w = torch.ones(idx.shape[:2], device=idx.device) if mask is None else mask.float()
        w = w.clone()
        w[:, :skip] = 0
        return (ce * w[..., None]).sum() / (w.sum() * idx.shape[-1]).clamp_min(1)

    # --- one step at a time, with a KV cache ----------------------------------------------------
    def prefill(self, cond: Conditions, batch: int, steps: int, device, observed=None, displacement=None):
        """Start incremental decoding. Returns ``state`` and the logits for the first free step.
        ``displacement (B, t0, 2)``: how far each observed step moved the body, for the odometry (default:
        the table's estimate from ``observed``)."""
        prompts, add, g0 = self.context(cond, steps, batch, device)
        gs = self.stream_features(g0) if g0 is not None else None
        P = prompts.shape[1]
        n_obs = 0 if observed is None else observed.shape[1]
        tok = self.embed_tokens(observed) if n_obs else torch.zeros(batch, 0, self.cfg.n_embd, device=device)
        inp = torch.cat([self.start.expand(batch, 1, -1), tok], 1) + add[:, : n_obs + 1]
        pos, steer = torch.zeros(batch, 2, device=device), None           # odometry: where the body is
        if self.cfg.odometry:
            steer = self.steer(cond, steps, batch, device)
            track = torch.zeros(batch, n_obs + 1, 2, device=device)
            if n_obs:
                if displacement is None:
                    displacement = self.step_displacement(observed)
                elif displacement.shape != (batch, n_obs, 2):
                    raise ValueError(f"displacement must be ({batch}, {n_obs}, 2), got {tuple(displacement.shape)}")
                track[:, 1:] = displacement.to(device).cumsum(1)
            inp = inp + self.odometry_features(track, steer)
            pos = track[:, -1]
        x = torch.cat([prompts, inp], 1) + self.pos.weight[: P + n_obs + 1][None]
        caches = [dict() for _ in self.blocks]
        for l, blk in enumerate(self.blocks):
            x = blk(x, caches[l])
            if gs is not None:
                x = torch.cat([x[:, :P], x[:, P:] + gs[l][:, : n_obs + 1]], 1)
        state = dict(caches=caches, gs=gs, add=add, P=P, t=n_obs, pos=pos,    # t: the step the last logits predict
                     steer=steer)
        return state, self._logits(x[:, -1:])

    def step(self, state, idx_t, pos=None):
        """Feed the indices ``(B, G)`` chosen for step ``state['t']``; get logits for the next step.
        ``pos (B, 2)``: where the body is after that step, for the odometry (default: the table's estimate,
        the position so far plus the step's displacement)."""
        t = state["t"] + 1
        x = self.embed_tokens(idx_t[:, None]) + state["add"][:, t: t + 1] + self.pos.weight[state["P"] + t][None, None]
        if self.cfg.odometry:
            state["pos"] = state["pos"] + self.step_displacement(idx_t[:, None])[:, 0] if pos is None else pos
            x = x + self.odometry_features(state["pos"][:, None], state["steer"], t0=t)
        for l, blk in enumerate(self.blocks):
            x = blk(x, state["caches"][l])
            if state["gs"] is not None:
                x = x + state["gs"][l][:, t: t + 1]
        state["t"] = t
        return self._logits(x)

    def _logits(self, x):
        return self.head(self.ln_f(x))[:, 0].view(x.shape[0], self.cfg.groups, self.cfg.codes)


def step_weights(steps: int, late_weight: float) -> torch.Tensor:
    """The training loss weight of each latent step, ``(steps,)``: ``1 + (late_weight - 1) (t / (T' - 1))^2``,
    1 at the first step and ``late_weight`` at the last (``GPTConfig.late_weight``).

    Weighted evenly, a clip's likelihood is mostly that of the way there: a body that walks well and ends
    a little above its seat loses little of it. The ramp is quadratic, slow at first and steep at the end.
    Weighted too steeply, the way there is learnt badly: the first steps, where the body walks up to its
    seat, get too small a share of the loss, and their feet slide (``docs/results/notes.md``)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    t = torch.arange(steps, dtype=torch.float32) / max(steps - 1, 1)
    return 1 + (late_weight - 1) * t ** 2


def step_displacements(root: torch.Tensor, steps: int) -> torch.Tensor:
    """How far the root moves in each latent step, ``(N, T', 2)`` (m, clip frame, from the origin), of
    roots ``(N, T, 3)`` at ``T / steps`` frames a step: what ``fit_odometry`` fits, and what the odometry
    reads in training with ``GPTConfig.odometry_train="data"``.

    In sampling the odometry can only estimate the body's position from the tokens (``fit_odometry``'s
    table, which drifts). Trained on that estimate, the model learns that its reading of the offset to the
    target is that noisy and discounts it; trained on where the body really went, it learns that the offset
    is exact and steers by it (the measurements are in ``docs/results/notes.md``)."""
    if root.dim() != 3 or steps < 1 or root.shape[1] < steps or root.shape[1] % steps:
        raise ValueError(f"root {tuple(root.shape)} does not make {steps} latent steps")
    f = root.shape[1] // steps
    pos = step_ends(root, f)[..., :2]
    return torch.diff(pos, dim=1, prepend=torch.zeros_like(pos[:, :1]))


@torch.no_grad()
def fit_odometry(idx: torch.Tensor, root: torch.Tensor, codes: int, factor: int = FRAMES_PER_STEP, ridge: float = 1.0) -> torch.Tensor:
    """The displacement table ``(G, K, 2)`` of ``GPTConfig.odometry``: least squares (ridge ``ridge``) of
    each step's root displacement (m) on the one-hot indices of its G books, over clips ``idx (N, T', G)``
    with roots ``root (N, T, 3)`` (clip frame, the first frame at the origin)."""
    N, Tp, G = idx.shape
    if root.shape[:2] != (N, Tp * factor):
        raise ValueError(f"root {tuple(root.shape)} does not match indices {tuple(idx.shape)} at {factor} frames a step")
    y = step_displacements(root.double(), Tp).flatten(0, 1)                          # (N T', 2), in float64 as before
    cols = (idx + torch.arange(G) * codes).flatten(0, 1)                              # (N T', G) one-hot columns
    xtx = torch.zeros(G * codes, G * codes, dtype=torch.float64)
    ones = torch.ones(cols.shape[0], G, dtype=torch.float64)
    for a in range(G):                                                                 # X^T X from co-occurrence counts
        xtx.index_put_((cols[:, a:a + 1].expand(-1, G), cols), ones, accumulate=True)
    xty = torch.zeros(G * codes, 2, dtype=torch.float64).index_add_(0, cols.flatten(), y.repeat_interleave(G, 0))
    w = torch.linalg.solve(xtx + ridge * torch.eye(G * codes, dtype=torch.float64), xty)
    return w.view(G, codes, 2).float()
