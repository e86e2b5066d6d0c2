"""Exact ray casting and hull-outline collision against circles and line segments, batched.

Shapes: N boats, R rays, K circles, S segments. Worlds of different boats are padded to a common K and
S with entries that can never be hit (see ``PAD_CIRCLE`` and ``PAD_SEGMENT``). The kernels are
compiled with numba (one call covers the whole batch; no Python loop per boat).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

FAR_M = 1.0e7
PAD_CIRCLE = np.array([FAR_M, FAR_M, 0.0])
"""A circle (north_m, east_m, radius_m) far away with zero radius: never hit."""
PAD_SEGMENT = np.array([FAR_M, FAR_M, FAR_M, FAR_M])
"""A degenerate segment far away: never hit."""


def cast_rays(origin_ne_m: np.ndarray, ray_heading_rad: np.ndarray, circles: np.ndarray,
              segments: np.ndarray, max_range_m: float) -> np.ndarray:
    """Distance (N, R) along each ray to the first circle or segment, ``inf`` beyond ``max_range_m``.

    origin_ne_m (N, 2); ray_heading_rad (N, R) absolute bearings, clockwise from north;
    circles (N, K, 3) as north, east, radius; segments (N, S, 4) as n0, e0, n1, e1.
    A ray starting inside a circle reads 0.
    """
    return cast_rays_indexed(origin_ne_m, ray_heading_rad, circles, segments, max_range_m)[0]


def cast_rays_indexed(origin_ne_m: np.ndarray, ray_heading_rad: np.ndarray, circles: np.ndarray,
                      segments: np.ndarray, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``cast_rays``'s distances (N, R) and what each ray hit (N, R): circle k as k, segment k as K + k
    (K = circles.shape[1]), −1 where nothing lies within ``max_range_m``."""
    out = np.empty(ray_heading_rad.shape)
    which = np.empty(ray_heading_rad.shape, dtype=np.int64)
    _cast_rays(np.ascontiguousarray(origin_ne_m, dtype=np.float64),
               np.ascontiguousarray(ray_heading_rad, dtype=np.float64),
               np.ascontiguousarray(circles, dtype=np.float64), np.ascontiguousarray(segments, dtype=np.float64),
               float(max_range_m), out, which)
    return out, which


@njit(cache=True)
def _cast_rays(origin, headings, circles, segments, max_range, out, which):  # pragma: no cover - compiled
    n_boats, n_rays = headings.shape
    near_c = np.empty(circles.shape[1], dtype=np.int64)
    near_s = np.empty(segments.shape[1], dtype=np.int64)
    for i in range(n_boats):
        pn, pe = origin[i, 0], origin[i, 1]
        # Cull once per boat: obstacles whose bounding box lies beyond the laser range.
        nc = 0
        for k in range(circles.shape[1]):
            ocn, oce = pn - circles[i, k, 0], pe - circles[i, k, 1]
            if ocn * ocn + oce * oce <= (max_range + circles[i, k, 2]) ** 2:
                near_c[nc] = k
                nc += 1
        ns = 0
        for k in range(segments.shape[1]):
            gap_n = max(min(segments[i, k, 0], segments[i, k, 2]) - pn, pn - max(segments[i, k, 0], segments[i, k, 2]), 0.0)
            gap_e = max(min(segments[i, k, 1], segments[i, k, 3]) - pe, pe - max(segments[i, k, 1], segments[i, k, 3]), 0.0)
            if gap_n * gap_n + gap_e * gap_e <= max_range * max_range:
                near_s[ns] = k
                ns += 1
        for j in range(n_rays):
            dn, de = math.cos(headings[i, j]), math.sin(headings[i, j])
            best = math.inf
            hit = -1
            for q in range(nc):
                k = near_c[q]
                ocn, oce, rad = pn - circles[i, k, 0], pe - circles[i, k, 1], circles[i, k, 2]
                b = dn * ocn + de * oce
                disc = b * b - (ocn * ocn + oce * oce - rad * rad)
                if disc < 0.0:
                    continue
                root = math.sqrt(disc)
                t = -b - root
                if t < 0.0:
                    t = 0.0 if -b + root >= 0.0 else math.inf
                if t < best:
                    best = t
                    hit = k
            for q in range(ns):
                k = near_s[q]
                an, ae = segments[i, k, 0], segments[i, k, 1]
                en, ee = segments[i, k, 2] - an, segments[i, k, 3] - ae
                denom = dn * ee - de * en
                if abs(denom) < 1e-12:
                    continue
                apn, ape = an - pn, ae - pe
                t = (apn * ee - ape * en) / denom
                s = (apn * de - ape * dn) / denom
                if t >= 0.0 and 0.0 <= s <= 1.0 and t < best:
                    best = t
                    hit = circles.shape[1] + k
            out[i, j] = best if best <= max_range else math.inf
            which[i, j] = hit if best <= max_range else -1


def hull_collides(eta: np.ndarray, length_m: float, beam_m: float, circles: np.ndarray,
                  segments: np.ndarray) -> np.ndarray:
    """True (N,) where the rectangular hull outline (length × beam, centred on η) touches an obstacle."""
    out = np.zeros(eta.shape[0], dtype=np.bool_)
    _hull_collides(np.ascontiguousarray(eta, dtype=np.float64), 0.5 * length_m, 0.5 * beam_m,
                   np.ascontiguousarray(circles, dtype=np.float64), np.ascontiguousarray(segments, dtype=np.float64),
                   out)
    return out


@njit(cache=True)
def _hull_collides(eta, hx, hy, circles, segments, out):  # pragma: no cover - compiled
    for i in range(eta.shape[0]):
        out[i] = hull_touches(i, eta, hx, hy, circles, segments)


@njit(cache=True)
def hull_touches(i, eta, hx, hy, circles, segments):  # pragma: no cover - compiled
    """True if boat ``i``'s hull box (half-length ``hx``, half-beam ``hy``, m) touches one of its
    circles (N, C, 3) or segments (N, S, 4) (compiled; ``hull_collides`` for all boats)."""
    c, s = math.cos(eta[i, 2]), math.sin(eta[i, 2])
    n0, e0 = eta[i, 0], eta[i, 1]
    for k in range(circles.shape[1]):
        dn, de = circles[i, k, 0] - n0, circles[i, k, 1] - e0
        x, y = c * dn + s * de, -s * dn + c * de
        qx, qy = max(abs(x) - hx, 0.0), max(abs(y) - hy, 0.0)
        if qx * qx + qy * qy < circles[i, k, 2] ** 2:
            return True
    for k in range(segments.shape[1]):
        dn, de = segments[i, k, 0] - n0, segments[i, k, 1] - e0
        ax, ay = c * dn + s * de, -s * dn + c * de
        dn, de = segments[i, k, 2] - n0, segments[i, k, 3] - e0
        dx, dy = c * dn + s * de - ax, -s * dn + c * de - ay
        # Liang-Barsky: clip the segment a + t d, t in [0, 1], to the box |x| <= hx, |y| <= hy.
        lo, hi = 0.0, 1.0
        ok = True
        for a, d, h in ((ax, dx, hx), (ay, dy, hy)):
            if abs(d) < 1e-12:
                if abs(a) > h:
                    ok = False
            else:
                s1, s2 = (-h - a) / d, (h - a) / d
                lo = max(lo, min(s1, s2))
                hi = min(hi, max(s1, s2))
        if ok and lo <= hi:
            return True
    return False


def polygon_segments(vertices_ne_m: np.ndarray) -> np.ndarray:
    """Closed polygon (V, 2) → its V edges (V, 4)."""
    v = np.asarray(vertices_ne_m, dtype=float)
    return np.concatenate([v, np.concatenate([v[1:], v[:1]])], axis=1)


def point_segment_distance_m(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance (P, S) from points (P, 2) to segments (S, 4)."""
    a, b = segments[None, :, 0:2], segments[None, :, 2:4]
    p = points[:, None, :]
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    t = np.clip(((p - a) * ab).sum(-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(p - closest, axis=-1)
