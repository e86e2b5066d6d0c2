"""The boat's sensors: a forward laser fan (exact ray casting), GNSS position and compass heading.

Each reading of the fan is either one ideal ray (``laser_beam_width_deg = 0``, the paper's "13 rays")
or the nearest return within a beam of that width centred on the ray. A beam is cast as sub-rays
``BEAM_RESOLUTION_DEG`` apart and reports their minimum, as a scanning lidar binned into MAVLink
OBSTACLE_DISTANCE sectors does: the message gives each element an angular width (``increment``), and
its distance is the nearest obstacle in it (MAVLink common.xml, OBSTACLE_DISTANCE). Ideal rays 15°
apart miss a 1.5 m wall end-on until the hull touches it; 15° beams do not.

Noise models: additive Gaussian range noise with dropouts (a dropped ray reads "no return"),
white Gaussian GNSS position noise (m) and compass noise (deg). Used by the training env and by the
MAVLink simulator alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sim.geometry import cast_rays

BEAM_RESOLUTION_DEG = 1.0
"""Largest spacing of the sub-rays of one beam (deg): 0.52 m apart at the 30 m range."""
LASER_GEOMETRY_KEYS = ("laser_rays", "laser_span_deg", "laser_range_m", "laser_beam_width_deg")
"""The fields that say what a fan reading means (noise aside): a policy is trained for one geometry."""


@dataclass(frozen=True)
class SensorConfig:
    """The ``[sensors]`` table of a scenario."""

    laser_rays: int = 13
    laser_span_deg: float = 180.0
    laser_range_m: float = 30.0
    laser_beam_width_deg: float = 0.0
    laser_noise_std_m: float = 0.0
    laser_dropout_prob: float = 0.0
    gnss_noise_std_m: float = 0.0
    compass_noise_std_deg: float = 0.0

    @classmethod
    def from_table(cls, table: dict) -> "SensorConfig":
        return cls(**{k: table[k] for k in cls.__dataclass_fields__})

    def laser_geometry(self) -> dict[str, float]:
        """The ``LASER_GEOMETRY_KEYS`` of this config: what a trained policy records of its laser."""
        return {k: getattr(self, k) for k in LASER_GEOMETRY_KEYS}

    @cached_property
    def ray_offsets_rad(self) -> np.ndarray:
        """Ray bearings relative to the bow, port to starboard (rad)."""
        span = np.deg2rad(self.laser_span_deg)
        return np.linspace(-span / 2, span / 2, self.laser_rays) if self.laser_rays > 1 else np.zeros(1)

    @cached_property
    def beam_offsets_rad(self) -> np.ndarray:
        """Sub-ray bearings within one beam, relative to its centre (rad); one zero for ideal rays."""
        n = int(np.ceil(self.laser_beam_width_deg / BEAM_RESOLUTION_DEG)) + 1
        half = np.deg2rad(self.laser_beam_width_deg) / 2
        return np.linspace(-half, half, n) if n > 1 else np.zeros(1)

    @cached_property
    def sub_ray_offsets_rad(self) -> np.ndarray:
        """Every sub-ray's bearing relative to the bow (rad), beam by beam: (laser_rays · sub-rays,)."""
        return (self.ray_offsets_rad[:, None] + self.beam_offsets_rad[None, :]).ravel()


def laser_ranges(cfg: SensorConfig, eta: np.ndarray, circles: np.ndarray, segments: np.ndarray,
                 normal: np.ndarray | None = None, uniform: np.ndarray | None = None) -> np.ndarray:
    """Ranges (N, R) in metres, ``inf`` for no return; ``normal``/``uniform`` (N, ≥R) drive the noise."""
    r = cfg.laser_rays
    sub = cfg.beam_offsets_rad
    rays = eta[:, 2:3] + cfg.sub_ray_offsets_rad[None, :]
    ranges = cast_rays(eta[:, :2], rays, circles, segments, cfg.laser_range_m)
    if len(sub) > 1:
        ranges = ranges.reshape(len(eta), r, len(sub)).min(axis=2)
    if cfg.laser_noise_std_m > 0 and normal is not None:
        ranges = ranges + cfg.laser_noise_std_m * normal[:, :r]
        ranges = np.where(ranges > cfg.laser_range_m, np.inf, np.maximum(ranges, 0.0))
    if cfg.laser_dropout_prob > 0 and uniform is not None:
        ranges = np.where(uniform[:, :r] < cfg.laser_dropout_prob, np.inf, ranges)
    return ranges


def gnss_compass(cfg: SensorConfig, eta: np.ndarray, normal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Measured position (N, 2) m and heading (N,) rad; ``normal`` (N, 3) standard normals or None."""
    if normal is None:
        return eta[:, :2].copy(), eta[:, 2].copy()
    pos = eta[:, :2] + cfg.gnss_noise_std_m * normal[:, 0:2]
    heading = eta[:, 2] + np.deg2rad(cfg.compass_noise_std_deg) * normal[:, 2]
    return pos, heading
