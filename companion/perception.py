"""Rangefinder messages → the policy's fan of ranges (m, ``inf`` = nothing seen).

OBSTACLE_DISTANCE (MAVLink 330; MAVLINK-ROVER.md §8): ``distances[72]`` in cm, element i at
``angle_offset + i·increment`` degrees (clockwise; relative to the bow in MAV_FRAME_BODY_FRD, to north in
MAV_FRAME_GLOBAL/LOCAL_NED); a value in [0, max_distance] is an obstacle, max_distance + 1 means
nothing seen, 65535 an unused element. Ray j of the policy's fan takes the nearest return among the
elements whose bearing lies within half a sector (the larger of the two spacings) of the ray, so the
ArduPilot layout (13 × 15° from −90°) maps one to one and finer or coarser sensors still work.

DISTANCE_SENSOR (132) is the fallback when no OBSTACLE_DISTANCE is fresh: one reading per 45°
orientation (MAV_SENSOR_ROTATION_NONE … YAW_315); a ray takes the nearest reading of the sensors whose
±22.5° sector contains it. Ranges beyond the fan's trained ``max_range_m`` read ``inf``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.sensors import SensorConfig

UNUSED = 65535
BODY_FRAMES = (8, 12)  # MAV_FRAME_BODY_NED, MAV_FRAME_BODY_FRD: bearings relative to the bow
DISTANCE_SENSOR_HALF_SECTOR_DEG = 22.5


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, dtype=float) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class FanConfig:
    """The fan the policy was trained on (defaults: ``sim.sensors.SensorConfig``: 13 rays, 180°, 30 m)."""

    n_rays: int = SensorConfig.laser_rays
    span_deg: float = SensorConfig.laser_span_deg
    max_range_m: float = SensorConfig.laser_range_m

    @property
    def bearings_deg(self) -> np.ndarray:
        """Ray bearings relative to the bow, port to starboard (deg), as ``SensorConfig.ray_offsets_rad``."""
        cfg = SensorConfig(laser_rays=self.n_rays, laser_span_deg=self.span_deg, laser_range_m=self.max_range_m)
        return np.rad2deg(cfg.ray_offsets_rad)

    @property
    def spacing_deg(self) -> float:
        return self.span_deg / (self.n_rays - 1) if self.n_rays > 1 else 360.0


def fan_from_returns(fan: FanConfig, bearings_deg: np.ndarray, ranges_m: np.ndarray,
                     half_sector_deg: float) -> np.ndarray:
    """Nearest return per ray among returns within ``half_sector_deg`` of it; ``inf`` elsewhere."""
    out = np.full(fan.n_rays, np.inf)
    if len(bearings_deg) == 0:
        return out
    diff = np.abs(_wrap_deg(fan.bearings_deg[:, None] - np.asarray(bearings_deg)[None, :]))
    inside = diff <= half_sector_deg + 1e-6
    vals = np.where(inside, np.asarray(ranges_m, dtype=float)[None, :], np.inf).min(axis=1)
    return np.where(vals > fan.max_range_m, np.inf, vals)


def ranges_from_obstacle_distance(msg, fan: FanConfig, heading_deg: float | None = None) -> np.ndarray | None:
    """OBSTACLE_DISTANCE → (n_rays,) ranges in m; None if north-aligned and the heading is unknown."""
    dist = np.asarray(msg.distances, dtype=float)
    inc = float(msg.increment_f) if msg.increment_f > 0 else float(msg.increment)
    offset = float(msg.angle_offset)
    # a malformed frame says nothing: it must not read as "nothing seen" (NaN angles would match no ray)
    if not (0 < inc <= 360.0 and np.isfinite(offset) and abs(offset) <= 360.0):
        return None
    if msg.max_distance == 0 or msg.max_distance < msg.min_distance or not np.any(dist != UNUSED):
        return None
    angles = offset + inc * np.arange(len(dist))
    if msg.frame not in BODY_FRAMES:
        if heading_deg is None:
            return None
        angles = angles - heading_deg
    used = dist != UNUSED
    ranges = np.where(dist > msg.max_distance, np.inf, np.maximum(dist, 0.0) / 100.0)
    return fan_from_returns(fan, angles[used], ranges[used], max(inc, fan.spacing_deg) / 2.0)


@dataclass
class DistanceSensorBank:
    """Latest DISTANCE_SENSOR reading per horizontal orientation: {orientation: (range_m, time_s)}."""

    readings: dict[int, tuple[float, float]] = field(default_factory=dict)

    def add(self, msg, now_s: float) -> bool:
        if not 0 <= msg.orientation <= 7:  # only the eight horizontal yaw orientations
            return False
        rng = np.inf if msg.current_distance >= msg.max_distance else max(msg.current_distance, 0) / 100.0
        self.readings[int(msg.orientation)] = (float(rng), now_s)
        return True

    def ranges(self, fan: FanConfig, now_s: float, max_age_s: float) -> np.ndarray | None:
        fresh = {o: r for o, (r, t) in self.readings.items() if now_s - t <= max_age_s}
        if not fresh:
            return None
        bearings = _wrap_deg(45.0 * np.array(list(fresh)))
        return fan_from_returns(fan, bearings, np.array(list(fresh.values())), DISTANCE_SENSOR_HALF_SECTOR_DEG)

    def newest_s(self) -> float:
        return max((t for _, t in self.readings.values()), default=-np.inf)


class Perception:
    """Keeps the freshest fan: OBSTACLE_DISTANCE first, DISTANCE_SENSOR when that is stale."""

    def __init__(self, fan: FanConfig = FanConfig(), max_age_s: float = 0.5) -> None:
        self.fan = fan
        self.max_age_s = max_age_s
        self.obstacle_ranges: np.ndarray | None = None
        self.obstacle_time_s = -np.inf
        self.bank = DistanceSensorBank()

    def handle_obstacle_distance(self, msg, now_s: float, heading_deg: float | None) -> bool:
        ranges = ranges_from_obstacle_distance(msg, self.fan, heading_deg)
        if ranges is None:
            return False
        self.obstacle_ranges, self.obstacle_time_s = ranges, now_s
        return True

    def handle_distance_sensor(self, msg, now_s: float) -> bool:
        return self.bank.add(msg, now_s)

    def last_update_s(self) -> float:
        return max(self.obstacle_time_s, self.bank.newest_s())

    def age_s(self, now_s: float) -> float:
        return now_s - self.last_update_s()

    def ranges(self, now_s: float) -> np.ndarray | None:
        """The current fan (n_rays,) in m, or None when no rangefinder is fresh."""
        if self.obstacle_ranges is not None and now_s - self.obstacle_time_s <= self.max_age_s:
            return self.obstacle_ranges.copy()
        return self.bank.ranges(self.fan, now_s, self.max_age_s)
