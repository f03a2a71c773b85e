"""OpenCV pinhole rendering of a scene: ground, road surface, lane markings, road edges, shaded 3-D boxes for
vehicles and pedestrians, traffic lights with their state; occlusion by depth order (painter's algorithm).

Camera: at the ego's rear axle + ``forward_m``, ``height_m`` above ground, looking along +x; intrinsics from the
horizontal field of view. With ``stitch`` a left and right camera (yawed by +-fov) are rendered and concatenated.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .scene import HIST, KIND_PEDESTRIAN, Scene

SKY, GROUND, ROAD = (200, 170, 135), (70, 110, 80), (85, 85, 85)  # BGR
LIGHT_BGR = {0: (60, 200, 60), 1: (40, 200, 230), 2: (50, 50, 230)}
NEAR = 0.5  # [m] near clipping plane


class ImageSizeError(ValueError):
    """An image of the wrong size was passed to a branch."""


@dataclass(frozen=True)
class CameraConfig:
    """width, height [px]; fov_deg: horizontal field of view [deg]; height_m, forward_m: mount [m];
    stitch: add left/right cameras (output width = 3 * width)."""

    width: int = 128
    height: int = 64
    fov_deg: float = 90.0
    height_m: float = 1.6
    forward_m: float = 1.5
    stitch: bool = False


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon [K, 3] against z >= NEAR."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


class Renderer:
    def __init__(self, cfg: CameraConfig = CameraConfig()):
        self.cfg = cfg
        self.f = 0.5 * cfg.width / np.tan(np.radians(cfg.fov_deg) / 2)

    def _to_cam(self, pts: np.ndarray, yaw: float) -> np.ndarray:
        """Ego-frame points [K, 3] (x fwd, y left, z up) -> camera frame (x right, y down, z forward)."""
        c = self.cfg
        p = pts - np.array([c.forward_m, 0.0, c.height_m])
        cy, sy = np.cos(-yaw), np.sin(-yaw)
        x = cy * p[:, 0] - sy * p[:, 1]
        y = sy * p[:, 0] + cy * p[:, 1]
        return np.stack([-y, -p[:, 2], x], -1)

    def _proj(self, cam: np.ndarray) -> np.ndarray:
        c = self.cfg
        u = self.f * cam[:, 0] / cam[:, 2] + c.width / 2
        v = self.f * cam[:, 1] / cam[:, 2] + c.height / 2
        return np.round(np.stack([u, v], -1) * 4).astype(np.int32)  # 2 bits of sub-pixel precision

    def render(self, scene: Scene, step: int = HIST) -> np.ndarray:
        """[H, W(,x3), 3] uint8 BGR image of the scene at agent-array index ``step`` (HIST = t0), seen from the
        ego pose of that time (the history poses for earlier steps)."""
        yaws = (0.0, np.radians(self.cfg.fov_deg), -np.radians(self.cfg.fov_deg)) if self.cfg.stitch else (0.0,)
        imgs = [self._render_view(scene, step, yaw) for yaw in yaws]
        return imgs[0] if len(imgs) == 1 else np.concatenate([imgs[1], imgs[0], imgs[2]], 1)

    def project(self, scene: Scene, pts: np.ndarray, step: int = HIST) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions in :meth:`render`'s image of ``pts`` [K, 3] (t0 ego frame: x fwd, y left, z up [m]),
        seen from the ego pose of agent-array index ``step``: (uv [K, 2] float px, in view [K] bool). With
        ``stitch`` a point is placed in the camera that sees it nearest its centre (left | front | right)."""
        c = self.cfg
        ox, oy, oh = self._ego_pose(scene, step)
        co, so = np.cos(oh), np.sin(oh)
        p = np.asarray(pts, np.float64).reshape(-1, 3)
        d = p[:, :2] - np.array([ox, oy])
        local = np.stack([co * d[:, 0] + so * d[:, 1], -so * d[:, 0] + co * d[:, 1], p[:, 2]], -1)
        views = ((1, np.radians(c.fov_deg)), (0, 0.0), (2, -np.radians(c.fov_deg))) if c.stitch else ((0, 0.0),)
        order = {1: 0, 0: 1, 2: 2} if c.stitch else {0: 0}  # image position of each camera: left, front, right
        uv = np.zeros((len(p), 2))
        seen = np.zeros(len(p), bool)
        best = np.full(len(p), np.inf)
        for cam_i, yaw in views:
            cam = self._to_cam(local, yaw)
            ok = cam[:, 2] >= NEAR
            z = np.where(ok, cam[:, 2], 1.0)
            u = self.f * cam[:, 0] / z + c.width / 2
            v = self.f * cam[:, 1] / z + c.height / 2
            inside = ok & (u >= 0) & (u < c.width) & (v >= 0) & (v < c.height)
            centre = np.abs(u - c.width / 2)
            take = inside & (centre < best)
            uv[take] = np.stack([u + order[cam_i] * c.width, v], -1)[take]
            best[take] = centre[take]
            seen |= inside
        return uv, seen

    def _ego_pose(self, scene: Scene, step: int) -> np.ndarray:
        k = (HIST - step) // 5
        return scene.ego_history[3 - k] if 0 <= k <= 3 else np.zeros(3)

    def _render_view(self, scene: Scene, step: int, yaw: float) -> np.ndarray:
        c = self.cfg
        img = np.empty((c.height, c.width, 3), np.uint8)
        img[: c.height // 2] = SKY
        img[c.height // 2:] = GROUND
        ox, oy, oh = self._ego_pose(scene, step)
        co, so = np.cos(oh), np.sin(oh)

        def local(xy):  # scene frame -> frame of the viewing pose
            d = np.asarray(xy, float) - np.array([ox, oy])
            return np.stack([co * d[..., 0] + so * d[..., 1], -so * d[..., 0] + co * d[..., 1]], -1)

        polys = []  # (depth, pts3 [K,3] ego frame, colour, is_line)
        marks = []
        for _, xy, width, _ in scene.lanes():
            p = local(xy)
            sel = (p[:, 0] > -5) & (p[:, 0] < 70) & (np.abs(p[:, 1]) < 40)
            if sel.sum() < 2:
                continue
            p = p[sel][::2] if sel.sum() > 4 else p[sel]
            d = np.gradient(p, axis=0)
            n = np.stack([-d[:, 1], d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
            left, right = p + 0.5 * width * n, p - 0.5 * width * n
            strip = np.concatenate([left, right[::-1]])
            polys.append((1e4, np.c_[strip, np.zeros(len(strip))], ROAD, False))  # road first, under everything
            for edge in (left, right):  # dashed markings on the lane boundaries
                marks.append(np.c_[edge, np.full(len(edge), 0.01)])
        for j in range(scene.n_agents):
            xy = local(scene.agent_xy[j, step])
            if xy[0] < -5 or np.hypot(*xy) > 90:
                continue
            h = scene.agent_heading[j, step] - oh
            ped = scene.agent_kind[j] == KIND_PEDESTRIAN
            ln, wd, ht = (0.6, 0.6, 1.8) if ped else (scene.agent_length[j], scene.agent_width[j], 1.6)
            dvec, nvec = np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])
            base = np.array([xy + 0.5 * ln * dvec + 0.5 * wd * nvec, xy + 0.5 * ln * dvec - 0.5 * wd * nvec,
                             xy - 0.5 * ln * dvec - 0.5 * wd * nvec, xy - 0.5 * ln * dvec + 0.5 * wd * nvec])
            colour = np.array((60, 140, 230) if ped else (180, 80, 40), float)
            for a, b in ((0, 1), (1, 2), (2, 3), (3, 0)):
                face = np.array([[*base[a], 0], [*base[b], 0], [*base[b], ht], [*base[a], ht]])
                normal = np.array([base[b][1] - base[a][1], -(base[b][0] - base[a][0])])
                shade = 0.55 + 0.45 * abs(normal[1]) / max(np.linalg.norm(normal), 1e-6)
                polys.append((float(np.linalg.norm(face[:, :2].mean(0))), face, tuple(colour * shade), False))
            polys.append((float(np.hypot(*xy)) - 0.01, np.c_[base, np.full(4, ht)], tuple(colour * 1.1), False))
        for k in range(len(scene.light_xy)):
            xy = local(scene.light_xy[k])
            state = int(scene.light_state[k, step])
            pole = np.array([[*xy, 0], [*xy + [0, 0.2], 0], [*xy + [0, 0.2], 3.5], [*xy, 3.5]])
            polys.append((float(np.hypot(*xy)), pole, (40, 40, 40), False))
            lamp = np.array([[*xy + [0, -0.3], 3.2], [*xy + [0, 0.5], 3.2], [*xy + [0, 0.5], 4.0], [*xy + [0, -0.3], 4.0]])
            polys.append((float(np.hypot(*xy)) - 0.01, lamp, LIGHT_BGR[state], False))
        polys.sort(key=lambda p: -p[0])  # far to near
        road = [p for p in polys if p[0] >= 1e4]
        polys = [p for p in polys if p[0] < 1e4]
        for _, pts, colour, _ in road:
            self._fill(img, pts, colour, yaw)
        if marks:  # markings lie on the road, under every object
            segs = []
            for edge in marks:
                cam = self._to_cam(edge, yaw)
                ok = cam[:, 2] >= NEAR
                uv = self._proj(np.where(ok[:, None], cam, 1.0))
                segs += [uv[i:i + 2] for i in range(0, len(uv) - 1, 2) if ok[i] and ok[i + 1]]
            if segs:
                cv2.polylines(img, segs, False, (230, 230, 230), 1, cv2.LINE_AA, shift=2)
        for _, pts, colour, _ in polys:
            self._fill(img, pts, colour, yaw)
        return img

    def _fill(self, img, pts, colour, yaw) -> None:
        cam = _clip_near(self._to_cam(pts, yaw))
        if len(cam) < 3:
            return
        uv = self._proj(cam)
        w4 = 4 * self.cfg.width
        if np.all(uv[:, 0] < 0) or np.all(uv[:, 0] > w4) or np.all(uv[:, 1] < 0):
            return
        uv = np.clip(uv, -50 * w4, 50 * w4)  # keep far-off-screen vertices inside OpenCV's int range
        cv2.fillPoly(img, [uv], colour, cv2.LINE_AA, shift=2)
