"""What a boat ran into, and where on its hull: the failure breakdown of ``uanoa-eval``.

At a collision the hull outline (a length × beam rectangle centred on η, as ``sim.geometry``
collides it) touches an obstacle. ``contact_of`` names the obstacle nearest to the outline by its
kind (``OBSTACLE_KINDS``: as ``sim.scenario`` drew it) and gives the bearing of the touching point
of the outline from the hull's centre, relative to the bow: 0° dead ahead, positive to starboard,
±180° dead astern. A contact more than 90° off the bow is abaft the beam, where a forward fan cannot
see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.geometry import point_segment_distance_m, polygon_segments
from sim.world import World

OBSTACLE_KINDS = ("circle", "polygon", "trap", "breakwater", "fixed", "chart_edge")
"""Procedural circles and polygons, a U trap, a breakwater's pieces, a scenario's fixed obstacles
(pontoon, jetty, buoys) and the chart's edges."""

OUTLINE_STEP_M = 0.1


@dataclass(frozen=True)
class Contact:
    kind: str  # one of OBSTACLE_KINDS
    bearing_deg: float  # of the touching point from the hull centre, clockwise from the bow, (−180, 180]
    gap_m: float  # outline-to-obstacle distance (≈ 0 at a collision)

    @property
    def abaft_beam(self) -> bool:
        return is_abaft_beam(self.bearing_deg)


def is_abaft_beam(bearing_deg: float) -> bool:
    """More than 90° off the bow (bearing clockwise from the bow, degrees)."""
    return abs(bearing_deg) > 90.0


def hull_outline_body_m(length_m: float, beam_m: float, step_m: float = OUTLINE_STEP_M) -> np.ndarray:
    """Points (P, 2) round the rectangular hull outline in the body frame (x forward, y starboard), m."""
    hx, hy = 0.5 * length_m, 0.5 * beam_m
    xs = np.linspace(-hx, hx, max(2, math.ceil(length_m / step_m) + 1))
    ys = np.linspace(-hy, hy, max(2, math.ceil(beam_m / step_m) + 1))
    return np.concatenate([np.stack([xs, np.full_like(xs, hy)], 1), np.stack([xs, np.full_like(xs, -hy)], 1),
                           np.stack([np.full_like(ys, hx), ys], 1), np.stack([np.full_like(ys, -hx), ys], 1)])


def contact_of(world: World, eta: np.ndarray, length_m: float, beam_m: float) -> Contact:
    """The obstacle nearest to the hull outline of a boat at η = [north_m, east_m, psi_rad]."""
    body = hull_outline_body_m(length_m, beam_m)
    c, s = math.cos(eta[2]), math.sin(eta[2])
    points = np.stack([eta[0] + c * body[:, 0] - s * body[:, 1], eta[1] + s * body[:, 0] + c * body[:, 1]], 1)
    candidates: list[tuple[np.ndarray, str]] = []  # per obstacle: distance of every outline point, kind
    for k, (north, east, radius) in enumerate(world.circles.reshape(-1, 3)):
        kind = world.circle_kinds[k] if k < len(world.circle_kinds) else "circle"
        candidates.append((np.hypot(points[:, 0] - north, points[:, 1] - east) - radius, kind))
    for k, poly in enumerate(world.polygons):
        kind = world.polygon_kinds[k] if k < len(world.polygon_kinds) else "polygon"
        candidates.append((point_segment_distance_m(points, polygon_segments(poly)).min(axis=1), kind))
    candidates.append((point_segment_distance_m(points, world.bound_segments()).min(axis=1), "chart_edge"))
    dist, kind = min(candidates, key=lambda item: float(item[0].min()))
    x, y = body[int(np.argmin(dist))]
    return Contact(kind, float(math.degrees(math.atan2(y, x))), float(max(dist.min(), 0.0)))
