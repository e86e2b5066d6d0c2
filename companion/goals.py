"""Goals: the vehicle's mission waypoints (downloaded over the mission protocol) or one given goal.

Download (MAVLink mission protocol, ArduPilot GCS_MAVLink/MissionItemProtocol.cpp):
MISSION_REQUEST_LIST → MISSION_COUNT → MISSION_REQUEST_INT(seq) → MISSION_ITEM_INT(seq) … →
MISSION_ACK; a request unanswered for ``retry_s`` is sent again, ``max_retries`` times. Item 0 is home
and is skipped; every navigation item with a global position becomes a waypoint, its acceptance
radius from param2 of NAV_WAYPOINT (or the default radius when 0).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

log = logging.getLogger(__name__)

# MAV_CMD navigation items that carry a position to sail to
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_SPLINE_WAYPOINT = 16, 17, 18, 19, 82
NAV_POSITION_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_SPLINE_WAYPOINT)
GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)
MAV_MISSION_ACCEPTED = 0
MAX_RADIUS_M = 1000.0  # acceptance radii beyond this (or NaN/inf) are not believed: the default is used


@dataclass(frozen=True)
class Waypoint:
    """A goal: mission sequence number (0 for a goal given on the command line), lat/lon (deg), radius (m)."""

    seq: int
    lat_deg: float
    lon_deg: float
    radius_m: float


def waypoints_from_items(items: list, default_radius_m: float) -> list[Waypoint]:
    """MISSION_ITEM_INT / MISSION_ITEM messages (seq order) → the waypoints to sail, home skipped."""
    out = []
    for it in items:
        if it.seq == 0 or it.command not in NAV_POSITION_COMMANDS or it.frame not in GLOBAL_FRAMES:
            continue
        if it.get_type() == "MISSION_ITEM_INT":
            lat, lon = it.x * 1e-7, it.y * 1e-7
        else:
            lat, lon = float(it.x), float(it.y)
        if lat == 0.0 and lon == 0.0:
            continue
        if not (np.isfinite(lat) and np.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0):
            log.warning("mission item %d has no usable position (%r, %r): skipped", it.seq, lat, lon)
            continue
        radius = float(it.param2) if it.command == NAV_WAYPOINT and 0 < it.param2 <= MAX_RADIUS_M \
            else default_radius_m
        out.append(Waypoint(int(it.seq), lat, lon, radius))
    return out


class MissionDownload:
    """One download transaction; ``send`` is called with the messages to transmit."""

    def __init__(self, builder, target_system: int, target_component: int, send: Callable,
                 now_s: float, retry_s: float = 1.0, max_retries: int = 5) -> None:
        self.builder = builder
        self.target = (target_system, target_component)
        self.send = send
        self.retry_s = retry_s
        self.max_retries = max_retries
        self.count: int | None = None
        self.items: list = []
        self.done = False
        self.failed = False
        self._retries = 0
        self._request(now_s)

    def _request(self, now_s: float) -> None:
        if self.count is None:
            self.send(self.builder.mission_request_list(*self.target))
        else:
            self.send(self.builder.mission_request_int(*self.target, len(self.items)))
        self._sent_s = now_s

    def handle(self, msg, now_s: float) -> None:
        if self.done or self.failed:
            return
        kind = msg.get_type()
        if kind == "MISSION_COUNT" and getattr(msg, "mission_type", 0) == 0 and self.count is None:
            self.count = int(msg.count)
            self._retries = 0
            if self.count == 0:
                self._finish()
            else:
                self._request(now_s)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.count is not None \
                and getattr(msg, "mission_type", 0) == 0 and msg.seq == len(self.items):
            self.items.append(msg)
            self._retries = 0
            if len(self.items) == self.count:
                self._finish()
            else:
                self._request(now_s)

    def _finish(self) -> None:
        self.send(self.builder.mission_ack(*self.target, MAV_MISSION_ACCEPTED))
        self.done = True

    def tick(self, now_s: float) -> None:
        if self.done or self.failed or now_s - self._sent_s < self.retry_s:
            return
        self._retries += 1
        if self._retries > self.max_retries:
            log.warning("mission download failed: no answer after %d retries", self.max_retries)
            self.failed = True
            return
        self._request(now_s)


class GoalSequence:
    """The waypoints in order and which one is being sailed; positions in local NED metres."""

    def __init__(self, waypoints: list[Waypoint], to_ne: Callable[[float, float], tuple[float, float]]) -> None:
        self.waypoints = list(waypoints)
        self.ne_m = np.array([to_ne(w.lat_deg, w.lon_deg) for w in self.waypoints], dtype=float).reshape(-1, 2)
        self.index = 0

    def __len__(self) -> int:
        return len(self.waypoints)

    @property
    def finished(self) -> bool:
        return self.index >= len(self.waypoints)

    @property
    def current(self) -> Waypoint | None:
        return None if self.finished else self.waypoints[self.index]

    def current_ne(self) -> np.ndarray | None:
        return None if self.finished else self.ne_m[self.index].copy()

    def reached(self, position_ne_m: np.ndarray) -> bool:
        wp = self.current
        return wp is not None and float(np.hypot(*(self.ne_m[self.index] - position_ne_m))) <= wp.radius_m

    def advance(self) -> None:
        self.index += 1

    def resume_after(self, previous: "GoalSequence") -> None:
        """Carry ``previous``'s progress into this edited mission: the waypoints it had reached are skipped
        while this one starts with them in the same order (by position, 1e-7° apart at most)."""
        done = 0
        for old, new in zip(previous.waypoints[:previous.index], self.waypoints):
            if abs(old.lat_deg - new.lat_deg) > 1e-7 or abs(old.lon_deg - new.lon_deg) > 1e-7:
                break
            done += 1
        self.index = done
