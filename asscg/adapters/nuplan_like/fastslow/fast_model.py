"""The GameFormer-style fast planner with AsyncDriver's instruction injection (torch, CPU, a few ms per frame).

* :class:`VectorEncoder`: per-kind MLPs (ego, agents, lanes, route, lights) -> tokens [B, N, D] + a type
  embedding -> a small ``nn.TransformerEncoder`` over the valid tokens. This is ``adapter.encode`` and feeds
  the gate too.
* :class:`FastDecoder`: M mode queries (learned embeddings + the ego token) through ``n_blocks`` blocks of
  self-attention among the modes and cross-attention to the scene tokens. Every attention has an
  :class:`InjectedAttention` path (AsyncDriver's ``AdaptiveBlock``): ``out = attn + tanh(g) * SDPA(Wq x, Wk h,
  Wv h)`` with ``g`` a per-head parameter initialised to zero and ``h`` the guidance latent after a small adapter
  (``GuidanceAdapter``: latent [G] -> ``n_guidance_tokens`` tokens). ``guidance=None`` (the null vector)
  skips the path entirely, so at initialisation and under DROP the planner is the plain decoder.
* Heads: per mode an 8 s plan at 0.5 s steps (16 x (progress along the route / 20 m, lateral offset from the
  route / 2 m, heading offset from the route [rad]); ``fastslow.route_frame_trajectory`` decodes it) and a score
  logit.
* The guided mode (``guided_mode``, only when a guidance latent is given): one more query, seeded by the
  guidance tokens, decoded through the same blocks (the free modes do not attend to it) into a *residual* on the
  slow planner's plan read back from the latent (:func:`slow_plan_anchor`; the residual head is zero-initialised).
  The score head ranks it against the free modes, so the planner follows the slow plan where its own 40 m view
  is not enough and overrules it where the plan is stale or wrong.
* ``age_input``: the guidance adapter also reads the latent's age (frames since its query, log-scaled to [0, 1]
  at ``AGE_SCALE_FRAMES``), so a cached plan is discounted by how old it is rather than guessed from the scene.
* ``age_gate`` (with ``age_input``): a learned trust ``w(age) = sigmoid(a - softplus(b) * age_feature)`` scales
  every injection path and adds ``log w`` to the guided mode's score, so guidance that has gone stale can be
  faded out to exactly the unguided planner (w -> 0) instead of being cancelled by learned biases.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from . import features as fx

N_STEPS = 16
STEP_S = 0.5
AGE_SCALE_FRAMES = 150  # one nuplan_like episode: age feature = log1p(age) / log1p(150), 1.0 at the episode length


def age_feature(age: torch.Tensor) -> torch.Tensor:
    """[B] guidance ages [frames] -> [B, 1] log-scaled feature (0 = fresh)."""
    age = torch.as_tensor(age, dtype=torch.float32).clamp(min=0)
    return (torch.log1p(age) / torch.log1p(torch.tensor(float(AGE_SCALE_FRAMES))))[:, None]


@dataclass(frozen=True)
class FastPlannerConfig:
    """Architecture of the fast planner (the checkpoint stores it and refuses another on load).

    ``feature_version``: which agents and lanes of an observation it reads (:data:`features.FEATURE_SPECS`)."""

    d_model: int = 64
    n_heads: int = 4
    encoder_layers: int = 2
    decoder_blocks: int = 2
    n_modes: int = 6
    guidance_dim: int = 32
    n_guidance_tokens: int = 2
    ff_mult: int = 2
    guided_mode: bool = True
    age_input: bool = False
    age_gate: bool = False
    feature_version: int = 1

    def __post_init__(self):
        fx.feature_spec(self.feature_version)  # raises on an unknown version
        if self.age_gate and not self.age_input:
            raise ValueError("FastPlannerConfig: age_gate needs age_input (the trust is a function of the age)")

    @property
    def features(self) -> "fx.FeatureSpec":
        return fx.feature_spec(self.feature_version)

    def to_dict(self) -> dict:
        # fields added after weights were published are left out at their defaults, so those weights still load
        return {k: v for k, v in asdict(self).items() if not (k in _ADDED_LATER and v == _ADDED_LATER[k])}


_ADDED_LATER = {"age_input": False, "age_gate": False, "feature_version": 1}


def _mlp(i: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, d), nn.ReLU(), nn.Linear(d, d))


class VectorEncoder(nn.Module):
    def __init__(self, cfg: FastPlannerConfig):
        super().__init__()
        d = cfg.d_model
        self.ego = _mlp(fx.EGO_DIM, d)
        self.agents = _mlp(fx.AGENT_DIM, d)
        self.lanes = _mlp(fx.LANE_DIM, d)
        self.route = _mlp(fx.ROUTE_DIM, d)
        self.lights = _mlp(fx.LIGHT_DIM, d)
        self.type_emb = nn.Parameter(torch.zeros(5, d))
        layer = nn.TransformerEncoderLayer(d, cfg.n_heads, cfg.ff_mult * d, dropout=0.0, batch_first=True,
                                           norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.encoder_layers, enable_nested_tensor=False)

    def forward(self, f: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        b = f["ego"].shape[0]
        te = self.type_emb
        parts = [self.ego(f["ego"])[:, None] + te[0], self.agents(f["agents"]) + te[1], self.lanes(f["lanes"]) + te[2],
                 self.route(f["route"])[:, None] + te[3], self.lights(f["lights"]) + te[4]]
        one = torch.ones(b, 1, dtype=torch.bool)
        mask = torch.cat([one, f["agents_mask"], f["lanes_mask"], one, f["lights_mask"]], 1)
        x = torch.cat(parts, 1)
        x = self.encoder(x, src_key_padding_mask=~mask)
        return x * mask[..., None], mask


class InjectedAttention(nn.Module):
    """Multi-head attention plus AsyncDriver's gated guidance path (zero-initialised per-head tanh gate)."""

    def __init__(self, d: int, n_heads: int):
        super().__init__()
        self.attn = nn.MultiheadAttention(d, n_heads, batch_first=True)
        self.n_heads = n_heads
        self.wq, self.wk, self.wv = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.gate = nn.Parameter(torch.zeros(1, n_heads, 1, 1))

    def forward(self, q, kv, kv_mask=None, h=None, trust=None):
        out, _ = self.attn(q, kv, kv, key_padding_mask=None if kv_mask is None else ~kv_mask, need_weights=False)
        if h is None:  # the null guidance vector disables the path
            return out
        b, m, d = q.shape
        nh, dh = self.n_heads, d // self.n_heads
        qq = self.wq(q).view(b, m, nh, dh).transpose(1, 2)
        kk = self.wk(h).view(b, -1, nh, dh).transpose(1, 2)
        vv = self.wv(h).view(b, -1, nh, dh).transpose(1, 2)
        inj = torch.tanh(self.gate) * F.scaled_dot_product_attention(qq, kk, vv)
        if trust is not None:  # [B]: the age gate's trust in this guidance
            inj = inj * trust[:, None, None, None]
        return out + inj.transpose(1, 2).reshape(b, m, d)


class DecoderBlock(nn.Module):
    def __init__(self, d: int, n_heads: int, ff_mult: int):
        super().__init__()
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = InjectedAttention(d, n_heads)
        self.cross_attn = InjectedAttention(d, n_heads)
        self.ff = nn.Sequential(nn.Linear(d, ff_mult * d), nn.ReLU(), nn.Linear(ff_mult * d, d))

    def forward(self, x, tokens, mask, h, self_mask=None, trust=None):
        y = self.n1(x)
        x = x + self.self_attn(y, y, self_mask, h, trust)
        x = x + self.cross_attn(self.n2(x), tokens, mask, h, trust)
        return x + self.ff(self.n3(x))


class FastPlanner(nn.Module):
    """Encoder + decoder; ``forward(features, guidance) -> (traj [B, M, 16, 3], logits [B, M])``."""

    def __init__(self, cfg: FastPlannerConfig = FastPlannerConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.encoder = VectorEncoder(cfg)
        self.mode_emb = nn.Parameter(torch.randn(cfg.n_modes, d) * 0.1)
        self.guidance_adapter = nn.Sequential(nn.Linear(cfg.guidance_dim + int(cfg.age_input), d), nn.ReLU(),
                                              nn.Linear(d, d * cfg.n_guidance_tokens))
        self.blocks = nn.ModuleList(DecoderBlock(d, cfg.n_heads, cfg.ff_mult) for _ in range(cfg.decoder_blocks))
        self.norm = nn.LayerNorm(d)
        self.traj_head = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, N_STEPS * 3))
        self.score_head = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 1))
        if cfg.guided_mode:  # registered last: the base planner's initialisation does not depend on it
            self.guided_query = nn.Parameter(torch.zeros(1, d))
            self.guided_res_head = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, N_STEPS * 3))
            nn.init.zeros_(self.guided_res_head[2].weight)
            nn.init.zeros_(self.guided_res_head[2].bias)
        if cfg.age_gate:  # starts trusting guidance of any age (w ~ 0.98), learns how fast to fade it
            self.age_gate = nn.Parameter(torch.tensor([4.0, -4.0]))  # (a, b_raw): w = sigmoid(a - softplus(b) f)

    def trust(self, age: torch.Tensor | None, b: int) -> torch.Tensor | None:
        """[B] trust in the guidance at ``age`` [frames] (None without ``age_gate``)."""
        if not self.cfg.age_gate:
            return None
        f = age_feature(torch.zeros(b) if age is None else age)[:, 0]
        return torch.sigmoid(self.age_gate[0] - F.softplus(self.age_gate[1]) * f)

    def guidance_tokens(self, guidance: torch.Tensor | None, age: torch.Tensor | None = None) -> torch.Tensor | None:
        """Guidance latent [B, G] (+ its age [B] frames when ``age_input``; None = fresh) -> tokens [B, T, D]."""
        if guidance is None:
            return None
        x = guidance
        if self.cfg.age_input:
            age = torch.zeros(guidance.shape[0]) if age is None else age
            x = torch.cat([guidance, age_feature(age)], -1)
        return self.guidance_adapter(x).view(guidance.shape[0], self.cfg.n_guidance_tokens, self.cfg.d_model)

    def decode(self, tokens, mask, guidance: torch.Tensor | None, age: torch.Tensor | None = None):
        """Modes from encoded tokens; ``age``: frames since the guidance was queried (ignored without
        ``age_input``)."""
        b = tokens.shape[0]
        m = self.cfg.n_modes
        h = self.guidance_tokens(guidance, age)
        trust = None if h is None else self.trust(age, b)
        x = self.mode_emb[None].expand(b, -1, -1) + tokens[:, :1]
        guided = h is not None and self.cfg.guided_mode
        self_mask = None
        if guided:  # the guided mode: a query seeded by the guidance tokens, decoded as a residual on the slow plan
            gq = self.guided_query[None] + tokens[:, :1] + h.mean(1, keepdim=True)
            x = torch.cat([x, gq], 1)
            # the free modes never attend to the guided one (at init they are exactly the unguided planner)
            self_mask = torch.ones(b, m + 1, dtype=torch.bool)
            self_mask[:, m] = False
        for blk in self.blocks:
            x = blk(x, tokens, mask, h, self_mask, trust)
        x = self.norm(x)
        traj = self.traj_head(x[:, :m]).view(b, m, N_STEPS, 3)
        logits = self.score_head(x).squeeze(-1)
        if guided:
            res = self.guided_res_head(x[:, m]).view(b, 1, N_STEPS, 3)
            traj = torch.cat([traj, slow_plan_anchor(guidance)[:, None] + res], 1)
            if trust is not None:  # an untrusted guided mode loses its probability
                logits = torch.cat([logits[:, :m], logits[:, m:] + torch.log(trust.clamp(min=1e-6))[:, None]], 1)
        return traj, logits

    def forward(self, feats: dict[str, torch.Tensor], guidance: torch.Tensor | None = None,
                age: torch.Tensor | None = None):
        tokens, mask = self.encoder(feats)
        return self.decode(tokens, mask, guidance, age)


def slow_plan_anchor(guidance: torch.Tensor) -> torch.Tensor:
    """The slow planner's plan read back from its latent, in the fast planner's output frame: [B, 16, 3].

    Progress: the latent's planned speeds at 0.5 .. 8 s (``[9:25]`` x 10 m/s) integrated with the trapezoid rule
    (the speed at the query time taken as the 0.5 s one); lateral offset: ``[25:32]`` x 3.5 m at 1 .. 7 s (held
    before 1 s and after 7 s); heading offset 0. Both are relative to the query time, so a cached latent describes
    where the ego *was* heading -- the guided mode's residual head and the score head learn how far to trust it."""
    v = guidance[:, 9:25] * 10.0
    v_prev = torch.cat([v[:, :1], v[:, :-1]], 1)
    s = torch.cumsum(0.25 * (v + v_prev), 1)  # 0.5 s * mean speed
    lat = guidance[:, 25:32] * 3.5
    idx = torch.clamp((torch.arange(1, N_STEPS + 1) // 2) - 1, 0, 6)  # 0.5 s -> 1 s, ..., 7.5 / 8 s -> 7 s
    d = lat[:, idx]
    return torch.stack([s / fx.POS_SCALE, d / 2.0, torch.zeros_like(s)], -1)  # fastslow.OUT_SCALE


def to_torch(feats: dict) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v) for k, v in feats.items()}


def batch_one(feats: dict) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v)[None] for k, v in feats.items()}
