"""A short memory of laser returns, seen from where the boat is now: what the fan has shown lately.

The fan has 13 rays 15° apart over the bow, so a thin obstacle end-on (the 1.5 m arm of a U trap, a
breakwater's end) falls between two rays until the boat is close, and whatever slides abeam or astern
while the boat turns is out of view. The memory keeps the chart-frame points where the rays hit over
the last ``steps`` decisions (from the measured position and heading, so the companion builds it from
the same inputs) and encodes them around the boat as ``sectors`` proximities over the full circle:
sector k covers the bearings within half a sector of k·360°/sectors, clockwise from the bow, and
reads 1 − d/range for the nearest remembered point in it at distance d (0 where none lies within the
fan's range). As the boat moves, the rays sweep across what they pass, so the sectors also fill the
gaps between rays. Occupancy from past range readings is the oldest idea in mobile-robot mapping
(Moravec & Elfes 1985); this is its smallest egocentric form, as the polar histogram of VFH
(Borenstein & Koren 1991). With beams (``laser_beam_width_deg`` > 0, ``sim.sensors``) a return may lie
anywhere in its sector; the memory places it on the sector's centre line, as a boat's companion must.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class MemoryConfig:
    """``sectors`` = 0 switches the memory off (the paper's observation); ``route`` adds the route hint of
    ``sim.route`` (observation v3), which remembers the whole episode."""

    sectors: int = 0
    steps: int = 40  # decisions remembered (× 0.5 s)
    route: bool = False

    def __post_init__(self) -> None:
        if self.sectors < 0 or self.steps < 1:
            raise ValueError(f"memory needs sectors ≥ 0 and steps ≥ 1, got {self.sectors} and {self.steps}")


@njit(cache=True)
def _encode_sectors(points_ne_m, position_ne_m, heading_rad, max_range_m, out):  # pragma: no cover - compiled
    """``out`` (M, S) ← nearest-point proximity per sector for points (M, P, 2) (NaN = empty slot)."""
    n_sectors = out.shape[1]
    width = 2.0 * math.pi / n_sectors
    for i in range(points_ne_m.shape[0]):
        for s in range(n_sectors):
            out[i, s] = 0.0
        for p in range(points_ne_m.shape[1]):
            dn = points_ne_m[i, p, 0] - position_ne_m[i, 0]
            if math.isnan(dn):
                continue
            de = points_ne_m[i, p, 1] - position_ne_m[i, 1]
            d = math.hypot(dn, de)
            if d >= max_range_m:
                continue
            rel = (math.atan2(de, dn) - heading_rad[i] + 0.5 * width) % (2.0 * math.pi)
            s = min(int(rel / width), n_sectors - 1)
            out[i, s] = max(out[i, s], 1.0 - d / max_range_m)


class ObstacleMemory:
    """The remembered returns of ``n`` boats; rows are boats, as in ``USVNavBatch``."""

    def __init__(self, n: int, cfg: MemoryConfig, ray_offsets_rad: np.ndarray, max_range_m: float) -> None:
        self.cfg = cfg
        self.ray_offsets_rad = np.asarray(ray_offsets_rad, dtype=float)
        self.max_range_m = float(max_range_m)
        self.points_ne_m = np.full((n, cfg.steps, len(self.ray_offsets_rad), 2), np.nan)
        self.cursor = np.zeros(n, dtype=int)

    def reset(self, idx: np.ndarray) -> None:
        """Forget everything boats ``idx`` have seen (a new episode or a new goal)."""
        self.points_ne_m[idx] = np.nan
        self.cursor[idx] = 0

    def update(self, idx: np.ndarray, ranges_m: np.ndarray, position_ne_m: np.ndarray,
               heading_rad: np.ndarray) -> np.ndarray:
        """Remember this decision's ranges (len(idx), R) m (inf = no return) seen from the measured
        position (len(idx), 2) m and heading (len(idx),) rad; return the sectors (len(idx), S)."""
        idx = np.atleast_1d(idx)
        position_ne_m = np.atleast_2d(position_ne_m).astype(float)
        heading_rad = np.atleast_1d(heading_rad).astype(float)
        bearing = heading_rad[:, None] + self.ray_offsets_rad[None, :]
        ranges_m = np.atleast_2d(ranges_m)
        hit = np.isfinite(ranges_m) & (ranges_m < self.max_range_m)
        r = np.where(hit, ranges_m, np.nan)
        points = np.stack([position_ne_m[:, 0:1] + r * np.cos(bearing),
                           position_ne_m[:, 1:2] + r * np.sin(bearing)], axis=-1)
        self.points_ne_m[idx, self.cursor[idx]] = points
        self.cursor[idx] = (self.cursor[idx] + 1) % self.cfg.steps
        out = np.empty((len(idx), self.cfg.sectors))
        remembered = self.points_ne_m[idx].reshape(len(idx), -1, 2)
        _encode_sectors(remembered, np.ascontiguousarray(position_ne_m), np.ascontiguousarray(heading_rad),
                        self.max_range_m, out)
        return out
