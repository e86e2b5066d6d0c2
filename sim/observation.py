"""The observation encoder, shared by training (``sim.env``) and the companion (``companion``).

Version 2 layout (float32, length n_rays + 3 + memory sectors):

| index        | meaning                                   | range   |
|--------------|-------------------------------------------|---------|
| 0 … n_rays−1 | proximity per ray: 1 − range/max_range,    | [0, 1]  |
|              | 0 where nothing is hit within max_range    |         |
| n_rays       | distance to goal / ``GOAL_DISTANCE_SCALE_M``, clipped to 1 | [0, 1] |
| n_rays + 1   | sin(bearing to goal − heading)            | [−1, 1] |
| n_rays + 2   | cos(bearing to goal − heading)            | [−1, 1] |
| n_rays + 3 … | remembered returns per sector round the   | [0, 1]  |
|              | boat (``sim.memory``), when it is on      |         |

Version 1 is version 2 without memory sectors (the paper's inputs); a checkpoint's net config says
how many sectors it was trained with.

The paper (Yan et al. 2021, §4.1) feeds ranges with 0 where no obstacle is seen and a normalised
3-vector from the position sensor. Raw ranges with 0 for "nothing" would make "touching" and "clear"
neighbours; the proximity form keeps the paper's 0-for-nothing and is continuous. The position input is
expressed relative to the goal and the heading so that one policy works anywhere on the chart.
"""

from __future__ import annotations

import numpy as np

OBS_ENCODING_VERSION = 2
READABLE_OBS_ENCODING_VERSIONS = (1, 2)
"""Encodings a checkpoint may have been trained on: v1 is v2 with no memory sectors."""
GOAL_DISTANCE_SCALE_M = 200.0


def observation_size(n_rays: int, memory_sectors: int = 0) -> int:
    return n_rays + 3 + memory_sectors


def encode_observation(ranges_m: np.ndarray, max_range_m: float, position_ne_m: np.ndarray,
                       heading_rad: np.ndarray, goal_ne_m: np.ndarray,
                       memory: np.ndarray | None = None) -> np.ndarray:
    """Encode (N, R) ranges (inf = no return), (N, 2) position, (N,) heading, (N, 2) goal and the
    (N, S) sectors of ``sim.memory.ObstacleMemory.update`` (or None) → (N, R+3+S)."""
    ranges_m = np.atleast_2d(ranges_m)
    prox = np.where(np.isfinite(ranges_m), 1.0 - np.clip(ranges_m, 0.0, max_range_m) / max_range_m, 0.0)
    delta = np.atleast_2d(goal_ne_m) - np.atleast_2d(position_ne_m)
    dist = np.hypot(delta[:, 0], delta[:, 1])
    rel = np.arctan2(delta[:, 1], delta[:, 0]) - np.atleast_1d(heading_rad)
    pos = np.stack([np.minimum(dist / GOAL_DISTANCE_SCALE_M, 1.0), np.sin(rel), np.cos(rel)], axis=1)
    parts = [prox, pos] if memory is None else [prox, pos, np.atleast_2d(memory)]
    return np.concatenate(parts, axis=1).astype(np.float32)
