"""A world: rectangular bounds, circular and polygonal obstacles, a start pose and a goal."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.geometry import PAD_CIRCLE, PAD_SEGMENT, polygon_segments


@dataclass
class World:
    """One map. Coordinates are local north/east metres (NED), headings clockwise from north."""

    north_bounds_m: tuple[float, float]
    east_bounds_m: tuple[float, float]
    circles: np.ndarray  # (K, 3): north_m, east_m, radius_m
    polygons: list[np.ndarray]  # each (V, 2): vertices north_m, east_m
    start_ne_m: np.ndarray  # (2,)
    start_heading_rad: float
    goal_ne_m: np.ndarray  # (2,)
    goal_radius_m: float
    shortest_path_m: float = float("nan")  # hull-clearance shortest path start → goal, if computed
    goal_field: Any = None  # sim.planning.GoalDistanceField, if computed (training's geodesic reward)
    circle_kinds: list[str] = field(default_factory=list)  # what each circle is (sim.contact.OBSTACLE_KINDS);
    polygon_kinds: list[str] = field(default_factory=list)  # empty = plain "circle" / "polygon"
    meta: dict = field(default_factory=dict)

    def bound_segments(self) -> np.ndarray:
        (n0, n1), (e0, e1) = self.north_bounds_m, self.east_bounds_m
        return polygon_segments(np.array([[n0, e0], [n1, e0], [n1, e1], [n0, e1]]))

    def segments(self) -> np.ndarray:
        """All line segments (S, 4): polygon edges and the four world bounds (cached until the
        polygon list is replaced or grows)."""
        key = (id(self.polygons), len(self.polygons), self.north_bounds_m, self.east_bounds_m)
        cached = self.meta.get("_segments")
        if cached is None or cached[0] != key:
            parts = [polygon_segments(p) for p in self.polygons] + [self.bound_segments()]
            cached = (key, np.concatenate(parts, axis=0))
            self.meta["_segments"] = cached
        return cached[1]

    @property
    def start_goal_distance_m(self) -> float:
        return float(np.hypot(*(self.goal_ne_m - self.start_ne_m)))


class WorldBatch:
    """Obstacles of N worlds padded into dense arrays for batched ray casting and collision."""

    def __init__(self, n: int, max_circles: int = 8, max_segments: int = 16) -> None:
        self.worlds: list[World | None] = [None] * n
        self.circles = np.tile(PAD_CIRCLE, (n, max_circles, 1))
        self.segments = np.tile(PAD_SEGMENT, (n, max_segments, 1))
        self.goal_ne_m = np.zeros((n, 2))
        self.goal_radius_m = np.zeros(n)
        self.shortest_path_m = np.full(n, np.nan)
        self.start_goal_distance_m = np.full(n, np.nan)

    def set(self, i: int, world: World) -> None:
        circles, segments = world.circles.reshape(-1, 3), world.segments()
        self.circles = _fit(self.circles, len(circles), PAD_CIRCLE)
        self.segments = _fit(self.segments, len(segments), PAD_SEGMENT)
        self.circles[i] = PAD_CIRCLE
        self.circles[i, : len(circles)] = circles
        self.segments[i] = PAD_SEGMENT
        self.segments[i, : len(segments)] = segments
        self.goal_ne_m[i] = world.goal_ne_m
        self.goal_radius_m[i] = world.goal_radius_m
        self.shortest_path_m[i] = world.shortest_path_m
        self.start_goal_distance_m[i] = world.start_goal_distance_m
        self.worlds[i] = world


def _fit(arr: np.ndarray, needed: int, pad: np.ndarray) -> np.ndarray:
    """Grow the padded axis of ``arr`` (N, K, C) so that it holds ``needed`` entries."""
    if needed <= arr.shape[1]:
        return arr
    extra = np.tile(pad, (arr.shape[0], needed - arr.shape[1], 1))
    return np.concatenate([arr, extra], axis=1)
