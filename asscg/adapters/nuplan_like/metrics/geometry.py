"""Vectorised geometry for the metrics: oriented-rectangle intersection by the separating-axis theorem.

Shapely's ``intersects`` (what the devkit's ``in_collision`` ends with) counts touching shapes as intersecting;
so do these tests (closed sets: separated only by a strictly positive gap).
"""

from __future__ import annotations

import numpy as np


def _rect_axes(corners: np.ndarray) -> np.ndarray:
    """[..., 2, 2] the two edge directions of rectangles [..., 4, 2] (normals of the other two edges)."""
    return np.stack([corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 1, :]], axis=-2)


def _separated(axes: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    proj_a = np.einsum("...kj,...aj->...ak", pa, axes)
    proj_b = np.einsum("...kj,...aj->...ak", pb, axes)
    gap = (proj_a.max(-1) < proj_b.min(-1)) | (proj_b.max(-1) < proj_a.min(-1))
    return gap.any(-1)


def oriented_boxes_overlap(center_a, heading_a, length_a, width_a, center_b, heading_b, length_b,
                           width_b) -> np.ndarray:
    """Whether oriented rectangles intersect (touching counts), from centres [..., 2] [m], headings [...] [rad],
    lengths and widths [...] [m]; all arguments broadcast.

    Separating-axis test on the four edge normals: boxes are apart iff along some axis n the centre distance
    exceeds the sum of the projected half extents, |d . n| > r_a(n) + r_b(n).
    """
    d = np.asarray(center_b, float) - np.asarray(center_a, float)
    ca, sa, cb, sb = np.cos(heading_a), np.sin(heading_a), np.cos(heading_b), np.sin(heading_b)
    la, wa = np.asarray(length_a, float) / 2, np.asarray(width_a, float) / 2
    lb, wb = np.asarray(length_b, float) / 2, np.asarray(width_b, float) / 2
    return overlap_from_parts(d[..., 0], d[..., 1], ca, sa, la, wa, cb, sb, lb, wb)


def overlap_from_parts(dx, dy, ca, sa, la, wa, cb, sb, lb, wb) -> np.ndarray:
    """:func:`oriented_boxes_overlap` from its parts: centre offsets b - a (``dx``, ``dy``), the cosines and sines
    of the headings and the half lengths / widths (all broadcast), for callers that reuse some of them."""
    cos_ab = np.abs(ca * cb + sa * sb)  # |u_a . u_b| = |v_a . v_b|
    sin_ab = np.abs(ca * sb - sa * cb)  # |u_a . v_b| = |v_a . u_b|
    apart = np.abs(dx * ca + dy * sa) > la + lb * cos_ab + wb * sin_ab  # axis u_a
    apart |= np.abs(-dx * sa + dy * ca) > wa + lb * sin_ab + wb * cos_ab  # axis v_a
    apart |= np.abs(dx * cb + dy * sb) > lb + la * cos_ab + wa * sin_ab  # axis u_b
    apart |= np.abs(-dx * sb + dy * cb) > wb + la * sin_ab + wa * cos_ab  # axis v_b
    return ~apart


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether rectangles given by corners intersect (touching counts).

    Args:
        a: [..., 4, 2] rectangle corners in cyclic order (e.g. FL, RL, RR, FR) [m].
        b: [..., 4, 2] rectangle corners; broadcast against ``a``.

    Returns:
        [...] bool.
    """
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    axes = np.concatenate([_rect_axes(a), _rect_axes(b)], axis=-2)
    return ~_separated(axes, a, b)


def segment_intersects_box(p: np.ndarray, q: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Whether segments p-q ([..., 2] each) intersect rectangles [..., 4, 2] (touching counts)."""
    seg = np.stack(np.broadcast_arrays(np.asarray(p, float), np.asarray(q, float)), axis=-2)
    box = np.asarray(box, float)
    shape = np.broadcast_shapes(seg.shape[:-2], box.shape[:-2])
    seg, box = np.broadcast_to(seg, shape + (2, 2)), np.broadcast_to(box, shape + (4, 2))
    d = seg[..., 1, :] - seg[..., 0, :]
    normal = np.stack([-d[..., 1], d[..., 0]], -1)[..., None, :]
    return ~_separated(np.concatenate([_rect_axes(box), normal], axis=-2), seg, box)


def relative_angle(origin_xy: np.ndarray, heading: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Angle [rad] between a heading and the vector origin -> target (devkit ``get_agent_relative_angle``).

    NaN where the points coincide (the devkit divides by zero there; every comparison with NaN is False).
    """
    vec = np.asarray(target_xy, float) - np.asarray(origin_xy, float)
    norm = np.linalg.norm(vec, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        dot = (np.cos(heading) * vec[..., 0] + np.sin(heading) * vec[..., 1]) / norm
    return np.arccos(np.clip(dot, -1.0, 1.0))
