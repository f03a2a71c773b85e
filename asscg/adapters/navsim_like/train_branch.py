"""Imitation training of a branch on navtrain: the head's loss against the expert's 8 poses (L1, or the diffusion
head's L1 + focal), AdamW + cosine schedule, one checkpoint per epoch (safetensors + JSON via
``asscg.core.checkpoint``) with the optimiser's state beside it, so a resumed run continues exactly where it
stopped (weights, AdamW moments, learning-rate schedule, shuffling); tqdm progress. Camera images are rendered once
and kept as uint8."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from asscg.core.checkpoint import load_checkpoint, load_optimizer, read_checkpoint_meta, save_checkpoint, save_optimizer

from .camera import CameraConfig, Renderer
from .models import FAST, POSE_SCALE, SLOW, Branch, BranchConfig
from .scene import HISTORY_IDX, Scene

CONFIGS = {"fast": FAST, "slow": SLOW}


def status_vector(scene: Scene, cfg: BranchConfig) -> np.ndarray:
    """Branch input status: NAVSIM ego status (8); the slow branch adds the 4 history poses (12)."""
    s = scene.ego_status()
    return np.concatenate([s, scene.ego_history.reshape(-1)]).astype(np.float32) if cfg.frames > 1 else s


def branch_inputs(scene: Scene, cfg: BranchConfig, renderer: Renderer | None = None):
    """(images uint8 [F, H, W, 3], status [S]) of one scene for a branch (rendering is part of its input path)."""
    r = renderer or Renderer(CameraConfig(cfg.img_w, cfg.img_h))
    steps = HISTORY_IDX[-cfg.frames:]
    return np.stack([r.render(scene, k) for k in steps]), status_vector(scene, cfg)


def build_branch(name: str, head: str = "mlp") -> Branch:
    if name not in CONFIGS:
        raise ValueError(f"navsim_like: branch must be one of {sorted(CONFIGS)}, got {name!r}")
    cfg = dataclasses.replace(CONFIGS[name], head=head)
    return Branch(cfg, 20 if cfg.frames > 1 else 8)


def _expected(model: Branch) -> dict:
    return {k: v for k, v in model.describe().items() if k != "n_params"}


def load_branch(stem: str | Path, name: str) -> Branch:
    """Load a trained branch (its head type is read from the checkpoint); a checkpoint of another branch or
    architecture raises ``CheckpointMismatch``."""
    model = build_branch(name, read_checkpoint_meta(stem).get("head", "mlp"))
    load_checkpoint(stem, model, expected=_expected(model))
    return model.eval()


class ViTSlowBranch:
    """The end-to-end slow ViT as the slow branch: ``plan(scene)`` -> [8, 3] poses."""

    kind = "vit"

    def __init__(self, model: Branch):
        self.model = model
        self.renderer = Renderer(CameraConfig(model.cfg.img_w, model.cfg.img_h))

    def plan(self, scene: Scene) -> np.ndarray:
        return run_branch(self.model, self.renderer, scene)[0]


@torch.inference_mode()
def run_branch(model: Branch, renderer: Renderer, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """One end-to-end branch on one scene: (poses [8, 3] float64, tokens [N, D])."""
    from .models import to_tensor

    images, status = branch_inputs(scene, model.cfg, renderer)
    poses, tokens = model(to_tensor(images)[None], torch.from_numpy(status)[None])
    return poses[0].double().numpy(), tokens[0].numpy()


def slow_kind_of(stem: str | Path) -> str:
    """The kind of a trained slow branch, as its checkpoint declares it (checkpoints before the kinds existed are
    end-to-end ViTs)."""
    return read_checkpoint_meta(stem).get("branch_kind", "vit")


def load_slow_branch(stem: str | Path):
    """The trained slow branch at ``stem``, of the kind its checkpoint declares: ``ViTSlowBranch`` or
    ``perception.PerceivePlanBranch`` (both ``plan(scene) -> poses``)."""
    kind = slow_kind_of(stem)
    if kind == "perceive_plan":
        from .perception import load_perception

        return load_perception(stem)
    return ViTSlowBranch(load_branch(stem, "slow"))


def train_branch(name: str, scenes: Sequence[Scene], out_dir: str | Path, *, epochs: int, batch_size: int = 16,
                 lr: float = 1e-3, seed: int = 0, progress: bool = True, head: str = "mlp",
                 stem_name: str | None = None) -> Path:
    """Train (or resume) branch ``name``; returns the final checkpoint stem ``out_dir/<stem_name or name>``."""
    out = Path(out_dir)
    stem_name = stem_name or name
    final = out / stem_name
    if trained(final, epochs):
        return final
    torch.manual_seed(seed)
    model = build_branch(name, head)
    cfg = model.cfg
    target = torch.from_numpy(np.stack([s.expert_poses for s in scenes])).float()
    if head == "diffusion":
        model.head.set_anchors((target / POSE_SCALE).numpy())
    renderer = Renderer(CameraConfig(cfg.img_w, cfg.img_h))
    data = [branch_inputs(s, cfg, renderer) for s in scenes]
    images = torch.from_numpy(np.stack([d[0] for d in data]))  # uint8 [N, F, H, W, 3]
    status = torch.from_numpy(np.stack([d[1] for d in data]))

    def batch_loss(idx: torch.Tensor) -> torch.Tensor:
        return model.loss(images[idx].float().div_(255.0).movedim(-1, -3), status[idx], target[idx])

    return fit_epochs(model, len(scenes), batch_loss, out, stem_name, epochs=epochs, batch_size=batch_size, lr=lr,
                      seed=seed, progress=progress, desc=f"train {name}", expected=_expected(model))


def trained(stem: Path, epochs: int) -> bool:
    """Whether the final checkpoint ``stem`` exists with at least ``epochs`` epochs done."""
    return stem.with_suffix(".json").exists() and read_checkpoint_meta(stem).get("epochs_done", 0) >= epochs


def fit_epochs(model: torch.nn.Module, n_items: int, batch_loss, out: Path, stem_name: str, *, epochs: int,
               batch_size: int, lr: float, seed: int, progress: bool, desc: str, expected: dict) -> Path:
    """The epochs of a branch's training, resumable: AdamW + cosine schedule over shuffled batches of
    ``batch_loss(indices)``, one checkpoint per epoch (``stem_name_last``, ``expected`` = the architecture it
    must load into) with the optimiser's state beside it; the final weights go to ``out/stem_name``."""
    start = 0
    last = out / f"{stem_name}_last"
    optim_stem = out / f"{stem_name}_last_optim"
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    if last.with_suffix(".json").exists():  # resume: weights (and anchors) of the last finished epoch
        meta = load_checkpoint(last, model, expected=expected)
        start = int(meta["epochs_done"])
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(epochs, 1))
    for _ in range(start):
        sched.step()
    if start:
        # The optimiser file is written before the weights, so it is of the same epoch unless a run was killed
        # in between; then the moments restart (said, not hidden). Loaded after the schedule has been advanced,
        # so the restored learning rate is the one the schedule would have set.
        if optim_stem.with_suffix(".json").exists() and \
                read_checkpoint_meta(optim_stem).get("epochs_done") == start:
            state = load_optimizer(optim_stem, opt)
            torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))  # the diffusion head's noise
        else:
            import warnings

            warnings.warn(f"{optim_stem}: no optimizer state of epoch {start}; AdamW moments restart", stacklevel=2)
    rng = np.random.default_rng(seed)
    for _ in range(start):  # the shuffles of the finished epochs
        rng.permutation(n_items)
    bar = range(start, epochs)
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(bar, desc=desc, unit="epoch", initial=start, total=epochs)
    model.train()
    history = []
    for epoch in bar:
        order = rng.permutation(n_items)
        tot = 0.0
        for i in range(0, len(order), batch_size):
            idx = torch.from_numpy(order[i:i + batch_size])
            loss = batch_loss(idx)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            tot += float(loss.detach()) * len(idx)
        sched.step()
        history.append(tot / n_items)
        if progress:
            bar.set_postfix(loss=f"{history[-1]:.4f}")
        save_optimizer(optim_stem, opt, {"epochs_done": epoch + 1, "torch_rng": torch.get_rng_state().tolist()})
        save_checkpoint(last, model, {**model.describe(), "epochs_done": epoch + 1, "loss": history[-1]})
    meta = read_checkpoint_meta(last)
    model.eval()
    final = out / stem_name
    save_checkpoint(final, model, {k: v for k, v in meta.items() if k not in
                                   ("format_version", "package_version", "tensors", "safetensors_sha256")})
    return final
