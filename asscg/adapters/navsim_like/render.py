"""``asscg navsim-like render --scene ID --out FILE.png``: the front camera beside a top-down view with the expert
(green), PDM-Closed (yellow) and, given a folder of trained branches, the fast (blue) and slow (red)
trajectories."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from asscg.core.io import atomic_write_bytes

from .camera import CameraConfig, Renderer
from .planners import pdm_closed
from .scene import HIST
from .store import SceneStore

PX_PER_M, SIZE = 4.0, 384


def _find(scene_id: str, store: SceneStore):
    for split in ("navtest", "navtrain", "navval"):
        if not store.manifest_path(split).exists():  # not generated: look in the next split
            continue
        scenes = store.load(split)  # a corrupt or stale split still fails loudly
        if scene_id in scenes:
            return scenes[scene_id]
    raise KeyError(f"navsim_like: scene {scene_id!r} is in no generated split (ids look like TYPE/SEED/T0)")


def topdown(scene, trajectories: dict) -> np.ndarray:
    img = np.full((SIZE, SIZE, 3), 40, np.uint8)

    def px(xy):  # ego frame -> pixels, ego at the bottom centre looking up
        xy = np.asarray(xy, float)
        return np.stack([SIZE / 2 - xy[..., 1] * PX_PER_M, SIZE * 0.8 - xy[..., 0] * PX_PER_M], -1).astype(np.int32)

    for _, xy, width, _ in scene.lanes():
        cv2.polylines(img, [px(xy)], False, (90, 90, 90), max(1, int(width * PX_PER_M)))
        cv2.polylines(img, [px(xy)], False, (200, 200, 200), 1)
    for j in range(scene.n_agents):
        c, h = scene.agent_xy[j, HIST], scene.agent_heading[j, HIST]
        box = cv2.boxPoints(((0, 0), (scene.agent_length[j], scene.agent_width[j]), np.degrees(h)))
        cv2.fillPoly(img, [px(box + c)], (180, 80, 40))
    cv2.fillPoly(img, [px(cv2.boxPoints(((1.46, 0), (5.18, 2.3), 0)))], (255, 255, 255))
    for colour, poses in trajectories.values():
        cv2.polylines(img, [px(np.vstack([[0, 0], poses[:, :2]]))], False, colour, 2)
    return img


def render_scene(scene_id: str, out: str | Path, models: Path | None = None, store: SceneStore | None = None) -> Path:
    scene = _find(scene_id, store or SceneStore())
    trajs = {"expert": ((60, 200, 60), scene.expert_poses), "pdm_closed": ((40, 220, 230), pdm_closed(scene))}
    if models is not None:
        from .adapter import NavsimAdapter

        ad = NavsimAdapter(Path(models))
        trajs["fast"] = ((230, 120, 40), ad.run_fast(scene)[0])
        trajs["slow"] = ((50, 50, 230), ad.run_slow(scene))
    cam = Renderer(CameraConfig(512, 256, fov_deg=90)).render(scene)
    cam = cv2.resize(cam, (SIZE * 2, SIZE))
    img = np.concatenate([cam, topdown(scene, trajs)], 1)
    ok, buf = cv2.imencode(".png", img)
    return atomic_write_bytes(Path(out), buf.tobytes())
