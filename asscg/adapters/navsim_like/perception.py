"""The perceive-and-plan slow branch: a learned perception head, then a PDM-Closed search on what it perceived.

A slow branch of another kind than the fast end-to-end ViT (issue 16), mirroring a VLM + planner stack:

1. **reads more of the scene**: the stitched front, left and right cameras (each ``img_w`` x ``img_h``, 270 deg
   in all) at t0 - 0.5 s and t0 (the fast branch: the front camera at t0);
2. **perceives a structured scene with a learned head** (a BEV detector with known camera calibration, in the
   manner of Simple-BEV): a small CNN over each frame's image; every cell of an ego-frame grid (``grid_x`` x
   ``grid_y`` at ``cell_m``) gathers the features where its ground column (at ``heights``) projects in each frame,
   seen from the ego pose of that frame, so a moving object shows as a feature that moved between the frames; a
   BEV CNN predicts per cell objectness, the box centre's offset in the cell, log length and width, heading
   (cos, sin), velocity [m/s] and kind (vehicle / pedestrian / static); each traffic light of the map reads the
   t0 features at its lamp and predicts its state (green / yellow / red). Decoding keeps the cells above
   ``threshold`` that are the local maximum of their 3 x 3 neighbourhood;
3. **plans on the perceived scene**: the map (lanes, route) is the scene's, as NAVSIM gives it; the agents are the
   perceived boxes, extrapolated at their perceived velocity, and the lights the perceived states; PDM-Closed
   (``planners.pdm_closed``: 15 IDM proposals scored by the PDM score against a constant-velocity forecast) picks
   the trajectory.

So its errors come from its own mechanism: a missed agent (far, small, occluded, cluttered) is driven into; a
phantom or a misplaced one brakes for nothing; a misread light runs a red or stops at a green; where perception is
right, the search handles interaction and rules that an imitation ViT gets wrong. Nothing in it is keyed to
scenario types or to the gate.

Training (``train_perception``): the perception net alone, supervised by each navtrain scene's true agents and
light states at t0 (CenterNet's penalty-reduced focal loss on an objectness heatmap over the grid, L1 on the box
and motion of the centre cells, cross-entropy on kind and light state); the planner has no parameters.
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from .camera import CameraConfig, ImageSizeError, Renderer
from .scene import HIST, HISTORY_IDX, KIND_PEDESTRIAN, KIND_STATIC, KIND_VEHICLE, N_STEPS, Scene
from .simulate import DT

KINDS = (KIND_VEHICLE, KIND_PEDESTRIAN, KIND_STATIC)
N_LIGHT_STATES = 3
OUT_FIELDS = ("obj", "dx", "dy", "log_l", "log_w", "cos_h", "sin_h", "vx", "vy", "k_vehicle", "k_ped", "k_static")
VEL_SCALE = 10.0  # [m/s] velocity targets are divided by it
HEAT_SIGMA = 0.6  # [cells] spread of the objectness heatmap around a box centre
MAX_LIGHTS = 8


@dataclass(frozen=True)
class PerceptionConfig:
    """The perception net and its BEV grid.

    Attributes:
        img_h, img_w: one camera's image [px] (three are stitched: the input is 3 x img_w wide).
        frames: camera frames, the last ``frames`` of the 2 Hz history (2 = t0 - 0.5 s and t0).
        channels: widths of the image CNN's layers (the first two halve the resolution: features at 1/4).
        heights: heights above ground [m] at which each BEV cell is looked up in the image features.
        grid_x, grid_y: BEV extent [m] in the ego frame at t0 (x forward, y left), as (min, max).
        cell_m: BEV cell size [m].
        bev_dim, bev_layers: the BEV network's width and 3 x 3 convolution layers.
        threshold: objectness probability a detection needs.
    """

    img_h: int = 64
    img_w: int = 128
    frames: int = 2
    channels: tuple[int, ...] = (24, 48, 48)
    heights: tuple[float, ...] = (0.4, 1.2)
    grid_x: tuple[float, float] = (-8.0, 56.0)
    grid_y: tuple[float, float] = (-32.0, 32.0)
    cell_m: float = 2.0
    bev_dim: int = 64
    bev_layers: int = 3
    threshold: float = 0.2

    def __post_init__(self):
        for name in ("img_h", "img_w", "frames", "bev_dim", "bev_layers"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PerceptionConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if len(self.channels) < 2 or min(self.channels) < 1 or not self.heights:
            raise ValueError("PerceptionConfig.channels needs >= 2 positive widths and heights >= 1 height, got "
                             f"{self.channels!r}, {self.heights!r}")
        if not 1 <= self.frames <= len(HISTORY_IDX):
            raise ValueError(f"PerceptionConfig.frames must be in [1, {len(HISTORY_IDX)}], got {self.frames}")
        for name in ("grid_x", "grid_y"):
            lo, hi = getattr(self, name)
            if not hi > lo or (hi - lo) % self.cell_m:
                raise ValueError(f"PerceptionConfig.{name} must be (min, max) with max > min, a whole number of "
                                 f"cells of {self.cell_m} m, got {getattr(self, name)!r}")
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"PerceptionConfig.threshold must lie in (0, 1), got {self.threshold}")

    @property
    def shape(self) -> tuple[int, int]:
        """(cells along x, cells along y)."""
        return (int(round((self.grid_x[1] - self.grid_x[0]) / self.cell_m)),
                int(round((self.grid_y[1] - self.grid_y[0]) / self.cell_m)))

    def cell_centres(self) -> np.ndarray:
        """[nx * ny, 2] ego-frame centres [m] of the cells, x-major."""
        nx, ny = self.shape
        cx = self.grid_x[0] + (np.arange(nx) + 0.5) * self.cell_m
        cy = self.grid_y[0] + (np.arange(ny) + 0.5) * self.cell_m
        return np.stack(np.meshgrid(cx, cy, indexing="ij"), -1).reshape(-1, 2)

    def camera(self) -> CameraConfig:
        return CameraConfig(self.img_w, self.img_h, stitch=True)


PERCEPTION = PerceptionConfig()
LAMP_HEIGHT_M = 3.6  # where a light's lamp is drawn (camera.py: 3.2 .. 4.0 m)


@dataclass(frozen=True)
class Perceived:
    """What the perception net saw in one scene (ego frame at t0): boxes and light states.

    Attributes: xy [M, 2] box centres [m]; heading [M] [rad]; velocity [M, 2] [m/s]; length, width [M] [m];
    kind [M] (scene kind codes); score [M] objectness probability; light_state [K] (index into the scene's
    ``LIGHT_STATES``, one per map light)."""

    xy: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    length: np.ndarray
    width: np.ndarray
    kind: np.ndarray
    score: np.ndarray
    light_state: np.ndarray


@dataclass(frozen=True)
class PerceptionInput:
    """One scene as the perception net reads it: the images and where each BEV cell (at each height) and each
    map light lies in them (the cameras' calibration is known, as on a real car).

    Attributes: images uint8 [F, H, 3W, 3]; cell_uv [F, nH, G, 2] float32 in [-1, 1] (grid_sample coordinates);
    cell_seen [F, nH, G] bool (in some camera's view); light_uv [K, 2] and light_seen [K] (at t0)."""

    images: np.ndarray
    cell_uv: np.ndarray
    cell_seen: np.ndarray
    light_uv: np.ndarray
    light_seen: np.ndarray


class PerceptionNet(nn.Module):
    """A small CNN over each frame's stitched image; every BEV cell gathers the features where its ground column
    (at ``heights``) projects in each frame (``grid_sample``), a BEV CNN turns them into per-cell outputs
    ([B, G, 12], ``OUT_FIELDS``); each map light reads the t0 features at its lamp -> 3 state logits."""

    def __init__(self, cfg: PerceptionConfig = PERCEPTION):
        super().__init__()
        self.cfg = cfg
        layers, c_in = [], 3
        for i, c in enumerate(cfg.channels):
            layers += [nn.Conv2d(c_in, c, 3, stride=2 if i < 2 else 1, padding=1), nn.GroupNorm(4, c), nn.GELU()]
            c_in = c
        self.cnn = nn.Sequential(*layers)
        c = cfg.channels[-1]
        n_look = cfg.frames * len(cfg.heights)
        d = cfg.bev_dim
        self.lift = nn.Linear(n_look * (c + 1), d)
        self.register_buffer("cells", torch.from_numpy(cfg.cell_centres() / 32.0).float(), persistent=False)
        self.pos = nn.Linear(2, d)
        bev = []
        for _ in range(cfg.bev_layers):
            bev += [nn.Conv2d(d, d, 3, padding=1), nn.GroupNorm(4, d), nn.GELU()]
        self.bev = nn.Sequential(*bev)
        self.cell_head = nn.Conv2d(d, len(OUT_FIELDS), 1)
        self.light_head = nn.Sequential(nn.Linear(c + 1, d), nn.GELU(), nn.Linear(d, N_LIGHT_STATES))
        with torch.no_grad():  # objectness starts at the rare-positive prior (focal-loss practice)
            self.cell_head.bias[0] = -4.0

    def forward(self, images: torch.Tensor, cell_uv: torch.Tensor, cell_seen: torch.Tensor, light_uv: torch.Tensor,
                light_seen: torch.Tensor):
        """images [B, F, 3, H, 3W] in [0, 1]; cell_uv [B, F, nH, G, 2], cell_seen [B, F, nH, G]; light_uv
        [B, L, 2], light_seen [B, L] -> (cells [B, G, 12], light logits [B, L, 3])."""
        c = self.cfg
        if images.ndim != 5 or tuple(images.shape[1:]) != (c.frames, 3, c.img_h, 3 * c.img_w):
            raise ImageSizeError(f"perception net expects images [B, {c.frames}, 3, {c.img_h}, {3 * c.img_w}], "
                                 f"got {list(images.shape)}")
        b, f = images.shape[:2]
        feat = self.cnn(images.flatten(0, 1))  # [B*F, C, h, w]
        n_h, g = cell_uv.shape[2], cell_uv.shape[3]
        look = nn.functional.grid_sample(feat, cell_uv.reshape(b * f, n_h * g, 1, 2), align_corners=False)
        look = look.reshape(b, f, -1, n_h, g) * cell_seen[:, :, None].float()  # [B, F, C, nH, G]
        look = torch.cat([look, cell_seen[:, :, None].float()], 2)
        x = self.lift(look.permute(0, 4, 1, 3, 2).reshape(b, g, -1)) + self.pos(self.cells)[None]  # [B, G, d]
        nx, ny = c.shape
        x = self.bev(x.transpose(1, 2).reshape(b, -1, nx, ny))
        cells = self.cell_head(x).reshape(b, len(OUT_FIELDS), g).transpose(1, 2)
        now = feat.reshape(b, f, *feat.shape[1:])[:, -1]
        lamp = nn.functional.grid_sample(now, light_uv[:, :, None, :], align_corners=False)[..., 0]  # [B, C, L]
        lamp = torch.cat([lamp.transpose(1, 2) * light_seen[..., None].float(), light_seen[..., None].float()], -1)
        return cells, self.light_head(lamp)

    def describe(self) -> dict:
        return {**{k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self.cfg).items()},
                "branch_kind": "perceive_plan", "n_params": sum(p.numel() for p in self.parameters())}


# -- inputs and targets -------------------------------------------------------------------------------------------

def _to_grid(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    return np.stack([uv[..., 0] / width * 2 - 1, uv[..., 1] / height * 2 - 1], -1).astype(np.float32)


def perception_inputs(scene: Scene, cfg: PerceptionConfig = PERCEPTION,
                      renderer: Renderer | None = None) -> PerceptionInput:
    """What the perception net reads of one scene (rendering is part of its input path; the light positions are
    the map's stop lines)."""
    r = renderer or Renderer(cfg.camera())
    steps = HISTORY_IDX[-cfg.frames:]
    images = np.stack([r.render(scene, k) for k in steps])
    w, h = 3 * cfg.img_w, cfg.img_h
    centres = cfg.cell_centres()
    uv, seen = [], []
    for k in steps:
        per_h = [r.project(scene, np.c_[centres, np.full(len(centres), z)], k) for z in cfg.heights]
        uv.append(np.stack([_to_grid(p[0], w, h) for p in per_h]))
        seen.append(np.stack([p[1] for p in per_h]))
    lights = np.asarray(scene.light_xy, np.float64).reshape(-1, 2)
    l_uv, l_seen = r.project(scene, np.c_[lights, np.full(len(lights), LAMP_HEIGHT_M)], HIST)
    return PerceptionInput(images, np.stack(uv), np.stack(seen), _to_grid(l_uv, w, h).reshape(-1, 2),
                           l_seen.reshape(-1))


def perception_targets(scene: Scene, cfg: PerceptionConfig = PERCEPTION) -> np.ndarray:
    """[nx * ny, 12] float targets of the grid (``OUT_FIELDS`` order): per cell holding a true box centre at t0,
    objectness 1, the centre's offset from the cell centre in cells, log length and width, heading (cos, sin),
    velocity / VEL_SCALE and the kind one-hot; where two centres share a cell the one nearer its centre wins.
    Around each centre cell the objectness is a Gaussian of the distance to the centre (``HEAT_SIGMA`` cells,
    CenterNet's heatmap): the loss then hardly penalises a detection one cell off."""
    nx, ny = cfg.shape
    out = np.zeros((nx * ny, len(OUT_FIELDS)), np.float32)
    if scene.n_agents == 0:
        return out
    heat = np.zeros(nx * ny, np.float32)
    centres_xy = cfg.cell_centres()
    xy = scene.agent_xy[:, HIST]
    ix = np.floor((xy[:, 0] - cfg.grid_x[0]) / cfg.cell_m).astype(int)
    iy = np.floor((xy[:, 1] - cfg.grid_y[0]) / cfg.cell_m).astype(int)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    centres = cfg.cell_centres()
    best: dict[int, float] = {}
    for j in np.flatnonzero(inside):
        cell = int(ix[j] * ny + iy[j])
        off = (xy[j] - centres[cell]) / cfg.cell_m
        d = float(np.hypot(*off))
        if cell in best and best[cell] <= d:
            continue
        best[cell] = d
        h = float(scene.agent_heading[j, HIST])
        kind = np.zeros(len(KINDS), np.float32)
        kind[KINDS.index(int(scene.agent_kind[j]))] = 1.0
        out[cell] = [1.0, off[0], off[1], np.log(max(scene.agent_length[j], 0.1)),
                     np.log(max(scene.agent_width[j], 0.1)), np.cos(h), np.sin(h),
                     *(scene.agent_velocity[j, HIST] / VEL_SCALE), *kind]
    for j in np.flatnonzero(inside):
        d2 = ((centres_xy - scene.agent_xy[j, HIST]) ** 2).sum(1) / cfg.cell_m ** 2
        heat = np.maximum(heat, np.exp(-0.5 * d2 / HEAT_SIGMA ** 2))
    centre = out[:, 0] == 1.0
    out[~centre, 0] = np.minimum(heat[~centre], 0.99)  # only centre cells are exactly 1
    return out


def perception_loss(cell_out: torch.Tensor, light_logits: torch.Tensor, target: torch.Tensor,
                    light_state: torch.Tensor, light_mask: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss on the objectness heatmap (alpha 2, beta 4) normalised by the centre
    cells, L1 on the box and motion of centre cells, cross-entropy on their kind and on each map light's state."""
    logit, heat = cell_out[..., 0], target[..., 0]
    m = heat == 1.0
    log_p, log_q = nn.functional.logsigmoid(logit), nn.functional.logsigmoid(-logit)
    p = torch.sigmoid(logit)
    pos_term = ((1 - p) ** 2 * log_p)[m].sum()
    neg_term = ((1 - heat) ** 4 * p ** 2 * log_q)[~m].sum()
    n_pos = m.sum().clamp(min=1).float()
    focal = -(pos_term + neg_term) / n_pos
    reg = (cell_out[..., 1:9][m] - target[..., 1:9][m]).abs().sum() / n_pos if m.any() else logit.sum() * 0
    kind = nn.functional.cross_entropy(cell_out[..., 9:][m], target[..., 9:][m].argmax(-1)) if m.any() \
        else logit.sum() * 0
    lm = light_mask.reshape(-1)
    light = nn.functional.cross_entropy(light_logits.reshape(-1, N_LIGHT_STATES)[lm], light_state.reshape(-1)[lm]) \
        if lm.any() else logit.sum() * 0
    return focal + reg + kind + light


def pad_lights(light_uv: list[np.ndarray], seen: list[np.ndarray], states: list[np.ndarray] | None = None):
    """Light positions [K_i, 2], their visibility [K_i] (and states [K_i]) of a batch padded to [B, L, 2], [B, L]
    (and [B, L]) with a mask [B, L] of the real lights; L = the batch's most lights, at least 1 (a scene has at most
    ``MAX_LIGHTS``)."""
    most = max([len(x) for x in light_uv] + [1])
    if most > MAX_LIGHTS:
        raise ValueError(f"perception: a scene has {most} traffic lights, the net reads at most {MAX_LIGHTS}")
    b = len(light_uv)
    uv = np.zeros((b, most, 2), np.float32)
    vis = np.zeros((b, most), bool)
    st = np.zeros((b, most), np.int64)
    mask = np.zeros((b, most), bool)
    for i, x in enumerate(light_uv):
        uv[i, :len(x)] = x
        vis[i, :len(x)] = seen[i]
        mask[i, :len(x)] = True
        if states is not None:
            st[i, :len(x)] = states[i]
    return torch.from_numpy(uv), torch.from_numpy(vis), torch.from_numpy(st), torch.from_numpy(mask)


def batch_inputs(inputs: list[PerceptionInput]):
    """Tensors of a batch: (images float [B, F, 3, H, 3W], cell_uv, cell_seen, light_uv, light_seen, light mask)."""
    from .models import to_tensor

    uv, vis, _, mask = pad_lights([x.light_uv for x in inputs], [x.light_seen for x in inputs])
    return (to_tensor(np.stack([x.images for x in inputs])), torch.from_numpy(np.stack([x.cell_uv for x in inputs])),
            torch.from_numpy(np.stack([x.cell_seen for x in inputs])), uv, vis, mask)


# -- decoding and the perceived scene ----------------------------------------------------------------------------

def decode(cell_out: np.ndarray, light_logits: np.ndarray, cfg: PerceptionConfig = PERCEPTION) -> Perceived:
    """One scene's net outputs ([nx * ny, 12], [K, 3]) as boxes (cells above the threshold that are the maximum of
    their 3 x 3 neighbourhood) and light states (argmax)."""
    nx, ny = cfg.shape
    prob = 1.0 / (1.0 + np.exp(-cell_out[:, 0].astype(np.float64)))
    grid = prob.reshape(nx, ny)
    padded = np.pad(grid, 1, constant_values=-1.0)
    neigh = np.max(np.stack([padded[1 + dx:1 + dx + nx, 1 + dy:1 + dy + ny]
                             for dx in (-1, 0, 1) for dy in (-1, 0, 1)]), 0)
    keep = np.flatnonzero(((grid >= neigh) & (grid >= cfg.threshold)).reshape(-1))
    o = cell_out[keep].astype(np.float64)
    xy = cfg.cell_centres()[keep] + o[:, 1:3] * cfg.cell_m
    return Perceived(xy=xy, heading=np.arctan2(o[:, 6], o[:, 5]), velocity=o[:, 7:9] * VEL_SCALE,
                     length=np.exp(o[:, 3]), width=np.exp(o[:, 4]),
                     kind=np.asarray([KINDS[k] for k in o[:, 9:].argmax(1)], dtype=np.int64).reshape(-1),
                     score=prob[keep], light_state=np.asarray(light_logits).argmax(-1).astype(np.int64).reshape(-1))


def perceived_scene(scene: Scene, seen: Perceived) -> Scene:
    """The scene as the slow branch believes it is: the map and the ego are the scene's; the agents are the
    perceived boxes moving at their perceived velocity over the whole time grid (the planner reads t0 and a
    constant-velocity forecast); each light holds its perceived t0 state."""
    if len(seen.light_state) != len(scene.light_xy):
        raise ValueError(f"perceived_scene: {len(seen.light_state)} light states for the {len(scene.light_xy)} "
                         f"lights of scene {scene.scene_id}")
    k = (np.arange(N_STEPS) - HIST) * DT
    m = len(seen.xy)
    xy = seen.xy[:, None, :] + seen.velocity[:, None, :] * k[None, :, None]
    return dataclasses.replace(
        scene, agent_kind=seen.kind.astype(scene.agent_kind.dtype), agent_length=seen.length.astype(np.float64),
        agent_width=seen.width.astype(np.float64), agent_xy=xy.reshape(m, N_STEPS, 2),
        agent_heading=np.repeat(seen.heading[:, None], N_STEPS, 1).reshape(m, N_STEPS),
        agent_velocity=np.repeat(seen.velocity[:, None, :], N_STEPS, 1).reshape(m, N_STEPS, 2),
        light_state=np.repeat(seen.light_state[:, None], N_STEPS, 1).astype(scene.light_state.dtype))


# -- the branch ------------------------------------------------------------------------------------------------

class PerceivePlanBranch:
    """The slow branch: ``plan(scene)`` -> [8, 3] poses = PDM-Closed on :func:`perceived_scene` of what the net
    saw; ``perceive(scene)`` alone gives the :class:`Perceived` boxes and lights."""

    kind = "perceive_plan"

    def __init__(self, net: PerceptionNet):
        self.net = net.eval()
        self.cfg = net.cfg
        self.renderer = Renderer(net.cfg.camera())

    @torch.inference_mode()
    def perceive(self, scene: Scene) -> Perceived:
        images, cell_uv, cell_seen, light_uv, light_seen, _ = batch_inputs(
            [perception_inputs(scene, self.cfg, self.renderer)])
        cells, lights = self.net(images, cell_uv, cell_seen, light_uv, light_seen)
        return decode(cells[0].numpy(), lights[0, :len(scene.light_xy)].numpy(), self.cfg)

    def plan(self, scene: Scene) -> np.ndarray:
        from .pdms import scene_lane_map
        from .planners import pdm_closed

        return pdm_closed(perceived_scene(scene, self.perceive(scene)), scene_lane_map(scene))


def _expected(net: PerceptionNet) -> dict:
    return {k: v for k, v in net.describe().items() if k != "n_params"}


def load_perception(stem) -> PerceivePlanBranch:
    """A trained perceive-and-plan branch; a checkpoint of another architecture raises ``CheckpointMismatch``."""
    from asscg.core.checkpoint import load_checkpoint

    net = PerceptionNet()
    load_checkpoint(stem, net, expected=_expected(net))
    return PerceivePlanBranch(net)


def train_perception(scenes, out_dir, *, epochs: int, batch_size: int = 16, lr: float = 1e-3, seed: int = 0,
                     progress: bool = True, stem_name: str = "slow"):
    """Train (or resume) the perception net on ``scenes`` against their true agents and lights at t0; returns the
    final checkpoint stem ``out_dir/<stem_name>`` (resumable like ``train_branch.train_branch``)."""
    from pathlib import Path

    from .train_branch import fit_epochs, trained

    out = Path(out_dir)
    final = out / stem_name
    if trained(final, epochs):
        return final
    torch.manual_seed(seed)
    net = PerceptionNet()
    renderer = Renderer(net.cfg.camera())
    data = [perception_inputs(s, net.cfg, renderer) for s in scenes]
    images = torch.from_numpy(np.stack([d.images for d in data]))  # uint8 [N, F, H, 3W, 3]
    cell_uv = torch.from_numpy(np.stack([d.cell_uv for d in data]))
    cell_seen = torch.from_numpy(np.stack([d.cell_seen for d in data]))
    light_uv, light_seen, light_state, light_mask = pad_lights(
        [d.light_uv for d in data], [d.light_seen for d in data], [np.asarray(s.light_state[:, HIST]) for s in scenes])
    target = torch.from_numpy(np.stack([perception_targets(s, net.cfg) for s in scenes]))

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        cells, lights = net(images[idx].float().div_(255.0).movedim(-1, -3), cell_uv[idx], cell_seen[idx],
                            light_uv[idx], light_seen[idx])
        return perception_loss(cells, lights, target[idx], light_state[idx], light_mask[idx])

    return fit_epochs(net, len(scenes), batch_loss, out, stem_name, epochs=epochs, batch_size=batch_size, lr=lr,
                      seed=seed, progress=progress, desc="train perception", expected=_expected(net))
