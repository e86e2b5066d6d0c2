"""Rangefinder messages → the policy's fan of ranges (m, ``inf`` = nothing seen).

OBSTACLE_DISTANCE (MAVLink 330; MAVLINK-ROVER.md §8): ``distances[72]`` in cm, element i at
``angle_offset + i·increment`` degrees (clockwise; relative to the bow in MAV_FRAME_BODY_FRD, to north in
MAV_FRAME_GLOBAL/LOCAL_NED); a value in [0, max_distance] is an obstacle, max_distance + 1 means
nothing seen, 65535 an unused element. Ray j of the policy's fan takes the nearest return among the
elements whose bearing lies within half a sector (the larger of the two spacings) of the ray, so the
ArduPilot layout (13 × 15° from −90°) maps one to one and finer or coarser sensors still work.
A ray that no element covers (unused elements, a narrower field of view) is unmeasured, not open water;
so is "nothing seen" from a sensor whose ``max_distance`` is short of the trained fan's range.

DISTANCE_SENSOR (132) is the fallback when no OBSTACLE_DISTANCE is fresh: one reading per 45°
orientation (MAV_SENSOR_ROTATION_NONE … YAW_315); a ray takes the nearest reading of the sensors whose
±22.5° sector contains it. Ranges beyond the fan's trained ``max_range_m`` read ``inf``.

Each ray keeps the time it was last measured, and the fan is fresh only while every ray is: a sensor
that stops, or one that never covers part of the fan, leaves the policy without a fan (the companion
does not engage, or fails safe) instead of showing it clear water there.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from sim.sensors import SensorConfig

log = logging.getLogger(__name__)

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
    """Nearest return per ray among returns within ``half_sector_deg`` of it (m): ``inf`` where the nearest
    lies beyond the fan's range, NaN where no measured return (NaN = unmeasured) lies in the sector."""
    ranges_m = np.asarray(ranges_m, dtype=float)
    if len(ranges_m) == 0:
        return np.full(fan.n_rays, np.nan)
    diff = np.abs(_wrap_deg(fan.bearings_deg[:, None] - np.asarray(bearings_deg)[None, :]))
    inside = diff <= half_sector_deg + 1e-6
    vals = np.fmin.reduce(np.where(inside, ranges_m[None, :], np.nan), axis=1)  # NaN only if all are
    return np.where(vals > fan.max_range_m, np.inf, vals)


def reaches_fan(max_distance_cm: float, fan: FanConfig) -> bool:
    """Does a sensor whose "nothing seen" starts beyond ``max_distance_cm`` see as far as the fan (1 cm slack)?"""
    return max_distance_cm >= fan.max_range_m * 100.0 - 1.0


def ranges_from_obstacle_distance(msg, fan: FanConfig, heading_deg: float | None = None) -> np.ndarray | None:
    """OBSTACLE_DISTANCE → (n_rays,) ranges in m (NaN: unmeasured); None if the frame is malformed, or
    north-aligned while the heading is unknown."""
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
    nothing = np.inf if reaches_fan(msg.max_distance, fan) else np.nan
    ranges = np.where(dist > msg.max_distance, nothing, np.maximum(dist, 0.0) / 100.0)
    return fan_from_returns(fan, angles[used], ranges[used], max(inc, fan.spacing_deg) / 2.0)


@dataclass
class DistanceSensorBank:
    """Latest DISTANCE_SENSOR reading per horizontal orientation: {orientation: (current_cm, max_cm, time_s)}."""

    readings: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    version: int = 0  # grows with every reading taken

    def add(self, msg, now_s: float) -> bool:
        if not 0 <= msg.orientation <= 7:  # only the eight horizontal yaw orientations
            return False
        self.readings[int(msg.orientation)] = (float(msg.current_distance), float(msg.max_distance), now_s)
        self.version += 1
        return True

    def rays(self, fan: FanConfig, now_s: float, max_age_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Per ray of the fan: the nearest fresh reading (m, NaN: none) and when it was last measured (s)."""
        if not self.readings:
            return np.full(fan.n_rays, np.nan), np.full(fan.n_rays, -np.inf)
        orientation, (current_cm, max_cm, time_s) = np.array(list(self.readings)), np.array(list(self.readings.values())).T
        nothing = np.where([reaches_fan(m, fan) for m in max_cm], np.inf, np.nan)
        range_m = np.where(current_cm >= max_cm, nothing, np.maximum(current_cm, 0.0) / 100.0)
        bearings = _wrap_deg(45.0 * orientation)
        fresh = now_s - time_s <= max_age_s
        ranges = fan_from_returns(fan, bearings[fresh], range_m[fresh], DISTANCE_SENSOR_HALF_SECTOR_DEG)
        inside = np.abs(_wrap_deg(fan.bearings_deg[:, None] - bearings[None, :])) <= DISTANCE_SENSOR_HALF_SECTOR_DEG + 1e-6
        measured_s = np.where(inside & ~np.isnan(range_m)[None, :], time_s[None, :], -np.inf).max(axis=1)
        return ranges, measured_s

    def newest_s(self) -> float:
        return max((t for *_, t in self.readings.values()), default=-np.inf)


class Perception:
    """Keeps the freshest fan, ray by ray: OBSTACLE_DISTANCE first, DISTANCE_SENSOR where that is stale."""

    def __init__(self, fan: FanConfig = FanConfig(), max_age_s: float = 0.5) -> None:
        self.fan = fan
        self.max_age_s = max_age_s
        self.obstacle_ranges = np.full(fan.n_rays, np.nan)  # the latest OBSTACLE_DISTANCE reading per ray (m)
        self.obstacle_ray_s = np.full(fan.n_rays, -np.inf)  # when OBSTACLE_DISTANCE last measured each ray (s)
        self.obstacle_time_s = -np.inf  # the newest OBSTACLE_DISTANCE frame (s)
        self.short_reach_m: float | None = None  # the last frame's reach when short of the fan's range (m)
        self.bank = DistanceSensorBank()
        self._obstacle_frames = 0  # OBSTACLE_DISTANCE frames taken
        self._last_update = (None, -np.inf)  # (the readings it was worked out from, last_update_s)

    def handle_obstacle_distance(self, msg, now_s: float, heading_deg: float | None) -> bool:
        ranges = ranges_from_obstacle_distance(msg, self.fan, heading_deg)
        if ranges is None:
            return False
        measured = ~np.isnan(ranges)
        self.obstacle_ranges[measured], self.obstacle_ray_s[measured] = ranges[measured], now_s
        self.obstacle_time_s = now_s
        self._obstacle_frames += 1
        short = None if reaches_fan(msg.max_distance, self.fan) else msg.max_distance / 100.0
        if short is not None and short != self.short_reach_m:
            log.warning("OBSTACLE_DISTANCE reaches %g m (max_distance), the policy's fan %g m: its open water "
                        "beyond %g m is unmeasured, so the companion will not steer; --max-range %g accepts the "
                        "shorter fan (readings the policy never saw in training), or retrain on laser_range_m = %g",
                        short, self.fan.max_range_m, short, short, short)
        self.short_reach_m = short
        return True

    def handle_distance_sensor(self, msg, now_s: float) -> bool:
        return self.bank.add(msg, now_s)

    def _rays(self, now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Per ray: the current range (m, NaN: none fresh) and when it was last measured (s)."""
        sensor_m, sensor_s = self.bank.rays(self.fan, now_s, self.max_age_s)
        fresh = now_s - self.obstacle_ray_s <= self.max_age_s
        return np.where(fresh, self.obstacle_ranges, sensor_m), np.maximum(self.obstacle_ray_s, sensor_s)

    def _key(self) -> tuple[int, int]:
        return self._obstacle_frames, self.bank.version

    def last_update_s(self) -> float:
        """When the whole fan was last measured: the stalest ray's newest reading (s). Worked out once per
        new reading: the event loop asks for it after every message."""
        if self._last_update[0] != self._key():
            self._last_update = (self._key(), float(self._rays(np.inf)[1].min()))
        return self._last_update[1]

    def age_s(self, now_s: float) -> float:
        return now_s - self.last_update_s()

    def ranges(self, now_s: float) -> np.ndarray | None:
        """The current fan (n_rays,) in m, or None unless every ray has a fresh reading."""
        if np.all(now_s - self.obstacle_ray_s <= self.max_age_s):  # the usual case: OBSTACLE_DISTANCE alone
            return self.obstacle_ranges.copy()
        ranges, _ = self._rays(now_s)
        return None if np.isnan(ranges).any() else ranges

    def problem(self, now_s: float) -> str | None:
        """Why there is no fan now (None: there is one), short enough for a STATUSTEXT."""
        if np.all(now_s - self.obstacle_ray_s <= self.max_age_s):
            return None
        ranges, measured_s = self._rays(now_s)
        missing = np.isnan(ranges)
        if not missing.any():
            return None
        if self.short_reach_m is not None and now_s - self.obstacle_time_s <= self.max_age_s:
            return f"fan max {self.short_reach_m:.0f} m < {self.fan.max_range_m:.0f} m"
        never = missing & np.isinf(measured_s)
        if never.all():
            return "no rangefinder"
        if never.any():
            return f"fan lacks {int(never.sum())}/{self.fan.n_rays} rays"
        return f"rangefinder {now_s - measured_s[missing].min():.1f}s old"
