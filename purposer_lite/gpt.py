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
there, and copying a token is what a GPT does well. On the tiny preset this lowers the
interaction model's final-frame error and raises its contact rate (Table 1, rows 8 and 9).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from data_synth.actions import ACTIONS

from .conditioning import TARGET_DIM, Conditions, PointNet

MODES = {"scene": ("none", "prompt", "feature"), "action": ("none", "prompt", "feature"),
         "path": ("none", "feature", "stream"), "target": ("none", "pose", "xy"),
         "target_via": ("prompt", "feature", "stream")}


@dataclass(frozen=True)
class GPTConfig:
    groups: int = 8             # G, must match the auto-encoder
    codes: int = 64             # K per book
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

    def __post_init__(self):
        for k, allowed in MODES.items():
            if getattr(self, k) not in allowed:
                raise ValueError(f"GPTConfig.{k} must be one of {allowed}, got {getattr(self, k)!r}")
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
        d = asdict(self)
        if not d["target_code"]:     # added later: left out when off, so earlier checkpoints and cache keys stay valid
            del d["target_code"]
        return d

    # the paper's configurations (Table 1; Sec. 3.5)
    @classmethod
    def unconditional(cls, **kw):
        return cls(**kw)

    @classmethod
    def locomotion(cls, **kw):
        """Row 6: future stream, scene prompt, path, target XY (plus action and first pose)."""
        return cls(**{**dict(scene="prompt", action="prompt", path="stream", target="xy", target_via="stream"), **kw})

    @classmethod
    def interaction(cls, **kw):
        """Row 8: future stream, scene prompt, target pose, no path (plus action and first pose),
        with the target pose also given as indices (``target_code``, our addition: Table 1 row 9) and
        dropout 0.1 (2,500 training clips: without it, this model overfits within its budget)."""
        return cls(**{**dict(scene="prompt", action="prompt", target="pose", target_via="stream", target_code=True,
                             dropout=0.1), **kw})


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

    def _target_vec(self, cond: Conditions):
        """The target as one vector per clip (for prompt / feature use), ``(B, C)``."""
        if self.cfg.target == "pose":
            m = cond.target_mask.float()
            last = (cond.target * m[..., None]).sum(1) / m.sum(1, keepdim=True).clamp_min(1)
            vec = self.target_enc(last)
            if self.cfg.target_code:
                vec = vec + (self.embed_tokens(cond.target_codes) * m[..., None]).sum(1) / m.sum(1, keepdim=True).clamp_min(1)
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
                    tgt = tgt + self.embed_tokens(cond.target_codes)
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
                g0_override=None, layer: int | None = None):
        """Logits ``(B, T', G, K)`` for every step of ``idx (B, T', G)`` (teacher forcing).

        ``steps`` is the length of the per-step conditions when ``idx`` is only a prefix of
        the sequence (default ``T'``). ``tok_override`` / ``g0_override`` replace the token
        embeddings / stream input (used to measure dependency maps by gradients, ``masks.py``);
        ``layer`` returns the step features ``(B, T', C)`` after that causal layer (1-based) instead.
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

    def nll(self, idx, cond=None, mask=None, skip: int = 0):
        """Mean negative log-likelihood (nats per index) over valid steps ``>= skip``."""
        logits = self(idx, cond)
        ce = F.cross_entropy(logits.flatten(0, 2), idx.flatten(), reduction="none").view(idx.shape)  # (B, T', G)
        w = torch.ones(idx.shape[:2], device=idx.device) if mask is None else mask.float()
        w = w.clone()
        w[:, :skip] = 0
        return (ce * w[..., None]).sum() / (w.sum() * idx.shape[-1]).clamp_min(1)

    # --- one step at a time, with a KV cache ----------------------------------------------------
    def prefill(self, cond: Conditions, batch: int, steps: int, device, observed=None):
        """Start incremental decoding. Returns ``state`` and the logits for the first free step."""
        prompts, add, g0 = self.context(cond, steps, batch, device)
        gs = self.stream_features(g0) if g0 is not None else None
        P = prompts.shape[1]
        n_obs = 0 if observed is None else observed.shape[1]
        tok = self.embed_tokens(observed) if n_obs else torch.zeros(batch, 0, self.cfg.n_embd, device=device)
        inp = torch.cat([self.start.expand(batch, 1, -1), tok], 1) + add[:, : n_obs + 1]
        x = torch.cat([prompts, inp], 1) + self.pos.weight[: P + n_obs + 1][None]
        caches = [dict() for _ in self.blocks]
        for l, blk in enumerate(self.blocks):
            x = blk(x, caches[l])
            if gs is not None:
                x = torch.cat([x[:, :P], x[:, P:] + gs[l][:, : n_obs + 1]], 1)
        state = dict(caches=caches, gs=gs, add=add, P=P, t=n_obs)      # t: the step the last logits predict
        return state, self._logits(x[:, -1:])

    def step(self, state, idx_t):
        """Feed the indices ``(B, G)`` chosen for step ``state['t']``; get logits for the next step."""
        t = state["t"] + 1
        x = self.embed_tokens(idx_t[:, None]) + state["add"][:, t: t + 1] + self.pos.weight[state["P"] + t][None, None]
        for l, blk in enumerate(self.blocks):
            x = blk(x, state["caches"][l])
            if state["gs"] is not None:
                x = x + state["gs"][l][:, t: t + 1]
        state["t"] = t
        return self._logits(x)

    def _logits(self, x):
        return self.head(self.ln_f(x))[:, 0].view(x.shape[0], self.cfg.groups, self.cfg.codes)
