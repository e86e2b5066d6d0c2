"""The observation encoder, shared by training (``sim.env``) and the companion (``companion``).

Version 3 layout (float32, length n_rays + 3 + memory sectors + 3 with the route hint):

| index        | meaning                                   | range   |
|--------------|-------------------------------------------|---------|
| 0 … n_rays−1 | proximity per ray: 1 − range/max_range,    | [0, 1]  |
|              | 0 where nothing is hit within max_range    |         |
| n_rays       | distance to goal / ``GOAL_DISTANCE_SCALE_M``, clipped to 1 | [0, 1] |
| n_rays + 1   | sin(bearing to goal − heading)            | [−1, 1] |
| n_rays + 2   | cos(bearing to goal − heading)            | [−1, 1] |
| n_rays + 3 … | remembered returns per sector round the   | [0, 1]  |
|              | boat (``sim.memory``), when it is on      |         |
| last 3       | route hint (``sim.route``), when it is on: | [−1, 1] |
|              | sin, cos of the route's bearing − heading, |         |
|              | detour                                     | [0, 1]  |

Version 2 is version 3 without the route hint, version 1 is version 2 without memory sectors (the
paper's inputs); a checkpoint's net config says how many sectors it was trained with and whether it
reads the route hint. ``ObservationEncoder`` keeps what the encoding remembers between decisions, so
the batched env and the companion's runtime build the observation with the same code.

The paper (Yan et al. 2021, §4.1) feeds ranges with 0 where no obstacle is seen and a normalised
3-vector from the position sensor. Raw ranges with 0 for "nothing" would make "touching" and "clear"
neighbours; the proximity form keeps the paper's 0-for-nothing and is continuous. The position input is
expressed relative to the goal and the heading so that one policy works anywhere on the chart.
"""

from __future__ import annotations

import numpy as np

from sim.memory import MemoryConfig, ObstacleMemory
from sim.route import ROUTE_FEATURES, SeenRoute

OBS_ENCODING_VERSION = 3
READABLE_OBS_ENCODING_VERSIONS = (1, 2, 3)
"""Encodings a checkpoint may have been trained on: v1 and v2 are v3 without the parts they lack."""
GOAL_DISTANCE_SCALE_M = 200.0


def observation_size(n_rays: int, memory_sectors: int = 0, route: bool = False) -> int:
    return n_rays + 3 + memory_sectors + (ROUTE_FEATURES if route else 0)


def encode_observation(ranges_m: np.ndarray, max_range_m: float, position_ne_m: np.ndarray,
                       heading_rad: np.ndarray, goal_ne_m: np.ndarray,
                       memory: np.ndarray | None = None, route: np.ndarray | None = None) -> np.ndarray:
    """Encode (N, R) ranges (inf = no return), (N, 2) position, (N,) heading, (N, 2) goal, the
    (N, S) sectors of ``sim.memory.ObstacleMemory.update`` and the (N, 3) hints of
    ``sim.route.SeenRoute.update`` (either None where off) → (N, R+3+S[+3])."""
    ranges_m = np.atleast_2d(ranges_m)
    prox = np.where(np.isfinite(ranges_m), 1.0 - np.clip(ranges_m, 0.0, max_range_m) / max_range_m, 0.0)
    delta = np.atleast_2d(goal_ne_m) - np.atleast_2d(position_ne_m)
    dist = np.hypot(delta[:, 0], delta[:, 1])
    rel = np.arctan2(delta[:, 1], delta[:, 0]) - np.atleast_1d(heading_rad)
    pos = np.stack([np.minimum(dist / GOAL_DISTANCE_SCALE_M, 1.0), np.sin(rel), np.cos(rel)], axis=1)
    parts = [prox, pos] + [np.atleast_2d(x) for x in (memory, route) if x is not None]
    return np.concatenate(parts, axis=1).astype(np.float32)


class ObservationEncoder:
    """``encode_observation`` for ``n`` boats with what it remembers between decisions (``cfg``)."""

    def __init__(self, n: int, cfg: MemoryConfig, ray_offsets_rad: np.ndarray, max_range_m: float) -> None:
        self.max_range_m = float(max_range_m)
        self.size = observation_size(len(ray_offsets_rad), cfg.sectors, cfg.route)
        self.returns = ObstacleMemory(n, cfg, ray_offsets_rad, max_range_m) if cfg.sectors else None
        self.route = SeenRoute(n, ray_offsets_rad, max_range_m) if cfg.route else None

    @property
    def remembers(self) -> bool:
        return self.returns is not None or self.route is not None

    def reset(self, idx: np.ndarray) -> None:
        """Forget what boats ``idx`` have seen (a new episode or a new goal)."""
        for part in (self.returns, self.route):
            if part is not None:
                part.reset(idx)

    def encode(self, idx: np.ndarray, ranges_m: np.ndarray, position_ne_m: np.ndarray, heading_rad: np.ndarray,
               goal_ne_m: np.ndarray) -> np.ndarray:
        """This decision of boats ``idx``: ranges (M, R) m, measured position (M, 2) m, heading (M,) rad,
        goal (M, 2) m → observations (M, size)."""
        memory = None if self.returns is None else self.returns.update(idx, ranges_m, position_ne_m, heading_rad)
        route = None if self.route is None else self.route.update(idx, ranges_m, position_ne_m, heading_rad,
                                                                  goal_ne_m)
        return encode_observation(ranges_m, self.max_range_m, position_ne_m, heading_rad, goal_ne_m, memory, route)
