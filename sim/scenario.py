"""Scenario files (TOML): loading, validation with clear errors, and seeded map generation.

The format is documented in ``docs/scenarios.md``. A numeric field may be a number or a ``[low, high]``
pair that is drawn uniformly per episode (integers for counts). Shipped scenarios live in
``sim/scenarios/`` and are named by their file stem.
"""

from __future__ import annotations

import copy
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.boat import BoatParams, wrap_angle_rad
from sim.geometry import hull_collides, point_segment_distance_m, polygon_segments
from sim.sensors import SensorConfig
from sim.planning import is_solvable, shortest_path_m
from sim.world import World

SCENARIO_DIR = Path(__file__).parent / "scenarios"
HULL_CLEARANCE_MARGIN_M = 0.5
"""Clearance kept around obstacles by the shortest-path search, beyond the hull's half-beam (m)."""
SHORTEST_PATH_CELL_M = 1.0
"""Grid cell of the shortest-path search (m): 16-connected moves keep the length within ~3 %."""

@dataclass(frozen=True)
class TableArray:
    """Schema of an array of tables (``[[name]]``): each entry needs every key of ``item``."""

    item: dict


# Every key a scenario may hold, with its default. A nested dict is a table.
SCHEMA: dict[str, Any] = {
    "name": "",
    "description": "",
    "step_limit": 300,
    "bounds": {"north_m": [0.0, 150.0], "east_m": [0.0, 150.0]},
    "start": {"north_m": 20.0, "east_m": 20.0, "heading_deg": "goal", "heading_jitter_deg": 0.0},
    "goal": {"north_m": 119.0, "east_m": 119.0, "radius_m": 10.0,
             "min_distance_m": 0.0, "max_distance_m": 1.0e9},
    "obstacles": {
        "circles": TableArray({"north_m": 0.0, "east_m": 0.0, "radius_m": 1.0}),
        "polygons": TableArray({"vertices_ne_m": []}),
    },
    "procedural": {
        "region_north_m": None,
        "region_east_m": None,
        "clearance_start_m": 15.0,
        "clearance_goal_m": 8.0,
        "check_cell_m": 0.5,
        "passage_width_m": 3.9,
        "circles": {"count": 0, "radius_m": [2.0, 6.0]},
        "polygons": {"count": 0, "radius_m": [3.0, 8.0], "vertices": [3, 6]},
        "walls": {"count": 0, "gap_m": [8.0, 12.0], "thickness_m": 1.5, "along_frac": [0.3, 0.7]},
        "traps": {"count": 0, "width_m": [14.0, 20.0], "depth_m": [8.0, 12.0], "thickness_m": 1.5,
                  "along_frac": [0.35, 0.6], "lateral_m": [-4.0, 4.0]},
    },
    "current": {"speed_mps": 0.0, "direction_deg": [0.0, 360.0], "variation_std_mps": 0.0,
                "time_constant_s": 60.0},
    "disturbance": {"surge_std_n": 0.0, "sway_std_n": 0.0, "yaw_std_nm": 0.0, "time_constant_s": 5.0},
    "sensors": {"laser_rays": 13, "laser_span_deg": 180.0, "laser_range_m": 30.0, "laser_beam_width_deg": 0.0,
                "laser_noise_std_m": 0.0, "laser_dropout_prob": 0.0,
                "gnss_noise_std_m": 0.0, "compass_noise_std_deg": 0.0},
}


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message says what to change."""


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the merged table of values plus where it came from."""

    name: str
    source: str
    spec: dict

    def __getitem__(self, key: str) -> Any:
        return self.spec[key]

    @property
    def step_limit(self) -> int:
        return int(self.spec["step_limit"])

    @property
    def sensors(self) -> SensorConfig:
        """The ``[sensors]`` table as a ``SensorConfig``."""
        return SensorConfig.from_table(self.spec["sensors"])


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """Load a shipped scenario by name (``primary``) or any TOML file by path."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    text = str(name_or_path)
    path = Path(text)
    if not text.endswith(".toml") and not path.exists():
        path = SCENARIO_DIR / f"{text}.toml"
        if not path.exists():
            raise ScenarioError(f"unknown scenario {text!r}: use one of {available_scenarios()} "
                                "or the path of a .toml file")
    if path.is_dir():
        raise ScenarioError(f"scenario {path} is a folder; give a .toml file or one of {available_scenarios()}")
    if not path.is_file():
        raise ScenarioError(f"scenario file {path} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc}); see docs/scenarios.md") from exc
    spec = _merge(SCHEMA, raw, where=str(path))
    spec["name"] = spec["name"] or path.stem
    scenario = Scenario(spec["name"], str(path), spec)
    _validate(scenario)
    return scenario


def _defaults(schema: dict) -> dict:
    return {k: _defaults(v) if isinstance(v, dict) else [] if isinstance(v, TableArray) else copy.deepcopy(v)
            for k, v in schema.items()}


def _merge(schema: dict, raw: dict, where: str, prefix: str = "") -> dict:
    out = _defaults(schema)
    for key, value in raw.items():
        name = f"{prefix}{key}"
        if key not in schema:
            raise ScenarioError(f"{where}: unknown key {name!r}; allowed here: {sorted(schema)}")
        default = schema[key]
        if isinstance(default, dict):
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: {name!r} must be a table ([{name}])")
            out[key] = _merge(default, value, where, f"{name}.")
        elif isinstance(default, TableArray):
            if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
                raise ScenarioError(f"{where}: {name!r} must be an array of tables ([[{name}]])")
            out[key] = [_merge(default.item, v, where, f"{name}[{i}].") for i, v in enumerate(value)]
            for i, given in enumerate(value):
                missing = set(default.item) - set(given)
                if missing:
                    raise ScenarioError(f"{where}: {name}[{i}] lacks {sorted(missing)}")
        else:
            _check_value(value, default, where, name)
            out[key] = value
    return out


# How each key may be written (dotted names, array indices dropped). Unlisted numeric keys take one
# plain number; "draw" keys take a number or a [low, high] pair drawn uniformly per episode.
_DRAWN_KEYS = frozenset({
    "start.north_m", "start.east_m", "start.heading_jitter_deg", "goal.north_m", "goal.east_m",
    "procedural.circles.radius_m", "procedural.polygons.radius_m", "procedural.walls.gap_m",
    "procedural.walls.along_frac", "procedural.traps.width_m", "procedural.traps.depth_m",
    "procedural.traps.along_frac", "procedural.traps.lateral_m", "current.speed_mps", "current.direction_deg",
    "disturbance.surge_std_n", "disturbance.sway_std_n", "disturbance.yaw_std_nm",
})
_DRAWN_INT_KEYS = frozenset({
    "procedural.circles.count", "procedural.polygons.count", "procedural.polygons.vertices",
    "procedural.walls.count", "procedural.traps.count",
})
_INT_KEYS = frozenset({"step_limit", "sensors.laser_rays"})
_PAIR_KEYS = frozenset({"bounds.north_m", "bounds.east_m", "procedural.region_north_m", "procedural.region_east_m"})
_POSITIVE_KEYS = frozenset({
    "step_limit", "goal.radius_m", "obstacles.circles.radius_m", "procedural.circles.radius_m",
    "procedural.polygons.radius_m", "procedural.walls.gap_m", "procedural.walls.thickness_m",
    "procedural.traps.width_m", "procedural.traps.depth_m", "procedural.traps.thickness_m",
    "current.time_constant_s", "disturbance.time_constant_s", "sensors.laser_rays", "sensors.laser_range_m",
    "procedural.check_cell_m", "procedural.passage_width_m",
})
_NON_NEGATIVE_KEYS = frozenset({
    "start.heading_jitter_deg", "goal.min_distance_m", "goal.max_distance_m", "procedural.clearance_start_m",
    "procedural.clearance_goal_m", "current.speed_mps", "current.variation_std_mps", "disturbance.surge_std_n",
    "disturbance.sway_std_n", "disturbance.yaw_std_nm", "sensors.laser_span_deg", "sensors.laser_noise_std_m",
    "sensors.laser_beam_width_deg", "sensors.gnss_noise_std_m", "sensors.compass_noise_std_deg",
} | _DRAWN_INT_KEYS)
_FRACTION_KEYS = frozenset({"sensors.laser_dropout_prob", "procedural.walls.along_frac", "procedural.traps.along_frac"})


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_pair(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value) and value[0] <= value[1]


def _check_value(value: Any, default: Any, where: str, name: str) -> None:
    """Raise ``ScenarioError`` unless ``value`` has the form that key ``name`` takes."""
    key = re.sub(r"\[\d+\]", "", name)
    bad = f"{where}: {name!r}"
    if key in ("name", "description"):
        if not isinstance(value, str):
            raise ScenarioError(f"{bad} must be a string, got {value!r}")
        return
    if key == "start.heading_deg":
        if not (_is_number(value) or value == "goal"):
            raise ScenarioError(f"{bad} must be a number of degrees or \"goal\", got {value!r}")
        return
    if key == "obstacles.polygons.vertices_ne_m":
        if not (isinstance(value, list) and len(value) >= 3 and all(
                isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v) for v in value)):
            raise ScenarioError(f"{bad} must be a list of at least 3 [north_m, east_m] pairs")
        return
    if key in _PAIR_KEYS:
        if not _is_pair(value):
            raise ScenarioError(f"{bad} must be a [low, high] pair of numbers, got {value!r}")
    elif key in _INT_KEYS:
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise ScenarioError(f"{bad} must be an integer, got {value!r}")
    elif key in _DRAWN_INT_KEYS:
        if not (isinstance(value, int) and not isinstance(value, bool)
                or _is_pair(value) and all(isinstance(v, int) for v in value)):
            raise ScenarioError(f"{bad} must be an integer or an integer [low, high] pair (low <= high), "
                                f"got {value!r}")
    elif key in _DRAWN_KEYS:
        if not (_is_number(value) or _is_pair(value)):
            raise ScenarioError(f"{bad} must be a number or a [low, high] pair (low <= high), got {value!r}")
    elif not _is_number(value):
        raise ScenarioError(f"{bad} must be a single number, got {value!r}")
    values = value if isinstance(value, list) else [value]
    if key in _POSITIVE_KEYS and min(values) <= 0:
        raise ScenarioError(f"{bad} must be positive, got {value!r}")
    if key in _NON_NEGATIVE_KEYS and min(values) < 0:
        raise ScenarioError(f"{bad} must not be negative, got {value!r}")
    if key in _FRACTION_KEYS and not (0.0 <= min(values) and max(values) <= 1.0):
        raise ScenarioError(f"{bad} must lie in [0, 1], got {value!r}")
    if key == "procedural.polygons.vertices" and min(values) < 3:
        raise ScenarioError(f"{bad} must be at least 3, got {value!r}")


def _validate(s: Scenario) -> None:
    where = s.source
    sp = s.spec
    for axis in ("north_m", "east_m"):
        lo, hi = sp["bounds"][axis]
        if not hi > lo:
            raise ScenarioError(f"{where}: bounds.{axis} must be [low, high] with high > low")
    if sp["step_limit"] <= 0:
        raise ScenarioError(f"{where}: step_limit must be positive")
    if sp["sensors"]["laser_rays"] < 1 or sp["sensors"]["laser_range_m"] <= 0:
        raise ScenarioError(f"{where}: sensors need laser_rays >= 1 and laser_range_m > 0")
    for i, poly in enumerate(sp["obstacles"]["polygons"]):
        v = np.asarray(poly["vertices_ne_m"], dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise ScenarioError(f"{where}: obstacles.polygons[{i}].vertices_ne_m needs >= 3 [north, east] pairs")
    start = _fixed_point(sp["start"])
    if start is not None:
        fixed = _fixed_world(sp, start, 0.0, np.array(start))
        half = 0.5 * np.hypot(BoatParams().length_m, BoatParams().beam_m)
        clear = _distance_to_obstacles(fixed, np.array(start))
        if any(_inside(np.array([start]), p) for p in fixed.polygons):
            clear = -clear
        if clear < half:
            raise ScenarioError(f"{where}: the start pose {start} overlaps a fixed obstacle "
                                f"(clearance {clear:.1f} m < hull half-diagonal {half:.1f} m); move the start "
                                "or the obstacle")
        (n0, n1), (e0, e1) = sp["bounds"]["north_m"], sp["bounds"]["east_m"]
        if not (n0 + half <= start[0] <= n1 - half and e0 + half <= start[1] <= e1 - half):
            raise ScenarioError(f"{where}: the start {start} lies outside the bounds or too close to them")
    goal = _fixed_point(sp["goal"])
    if goal is not None:
        fixed = _fixed_world(sp, goal, 0.0, np.array(goal))
        clear = _distance_to_obstacles(fixed, np.array(goal))
        if clear < sp["goal"]["radius_m"] or any(_inside(np.array([goal]), p) for p in fixed.polygons):
            raise ScenarioError(f"{where}: the goal {goal} lies within goal.radius_m of a fixed obstacle; move "
                                "the goal or the obstacle")
    if sp["goal"]["min_distance_m"] > sp["goal"]["max_distance_m"]:
        raise ScenarioError(f"{where}: goal.min_distance_m exceeds goal.max_distance_m")


def _fixed_point(table: dict) -> tuple[float, float] | None:
    n, e = table["north_m"], table["east_m"]
    if isinstance(n, list) or isinstance(e, list):
        return None
    return float(n), float(e)


def draw_value(rng: np.random.Generator, value: Any) -> float:
    """A number as given, or a uniform draw from a ``[low, high]`` pair."""
    if isinstance(value, list):
        return float(rng.uniform(value[0], value[1]))
    return float(value)


def _draw_int(rng: np.random.Generator, value: Any) -> int:
    if isinstance(value, list):
        return int(rng.integers(int(value[0]), int(value[1]) + 1))
    return int(value)


def _fixed_world(sp: dict, start: tuple[float, float], heading: float, goal: np.ndarray) -> World:
    circles = np.array([[c["north_m"], c["east_m"], c["radius_m"]] for c in sp["obstacles"]["circles"]],
                       dtype=float).reshape(-1, 3)
    polys = [np.asarray(p["vertices_ne_m"], dtype=float) for p in sp["obstacles"]["polygons"]]
    return World(tuple(sp["bounds"]["north_m"]), tuple(sp["bounds"]["east_m"]), circles, polys,
                 np.array(start, dtype=float), heading, goal, float(sp["goal"]["radius_m"]),
                 circle_kinds=["fixed"] * len(circles), polygon_kinds=["fixed"] * len(polys))


def _distance_to_obstacles(world: World, point: np.ndarray) -> float:
    d = np.inf
    if len(world.circles):
        d = min(d, float((np.linalg.norm(world.circles[:, :2] - point, axis=1) - world.circles[:, 2]).min()))
    if world.polygons:
        segs = np.concatenate([polygon_segments(p) for p in world.polygons])
        d = min(d, float(point_segment_distance_m(point[None], segs).min()))
    return d


def _rect(center: np.ndarray, along: np.ndarray, half_len: float, half_thick: float) -> np.ndarray:
    """Rectangle polygon (4, 2) centred on ``center``, long axis ``along`` (unit)."""
    side = np.array([-along[1], along[0]])
    return np.array([center + a * half_len * along + b * half_thick * side
                     for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def _procedural(sp: dict, rng: np.random.Generator, start: np.ndarray, goal: np.ndarray,
                bounds: tuple) -> tuple[list[list[float]], list[np.ndarray], list[str]]:
    """Draw the procedural obstacles: circles, polygons and what each polygon is (a breakwater's two
    pieces, a trap, or a plain "polygon")."""
    pr = sp["procedural"]
    (n0, n1), (e0, e1) = bounds
    rn = pr["region_north_m"] or [n0, n1]
    re = pr["region_east_m"] or [e0, e1]
    axis = (goal - start) / max(np.linalg.norm(goal - start), 1e-9)
    side = np.array([-axis[1], axis[0]])
    length = float(np.linalg.norm(goal - start))
    circles: list[list[float]] = []
    polys: list[np.ndarray] = []
    kinds: list[str] = []
    for _ in range(_draw_int(rng, pr["walls"]["count"])):
        # A wall across the start→goal line with one gap: a narrow passage.
        w = pr["walls"]
        center = start + draw_value(rng, w["along_frac"]) * length * axis
        gap = draw_value(rng, w["gap_m"])
        gap_at = rng.uniform(-20.0, 20.0)
        half_t = 0.5 * w["thickness_m"]
        for lo, hi in ((-200.0, gap_at - gap / 2), (gap_at + gap / 2, 200.0)):
            mid = center + 0.5 * (lo + hi) * side
            polys.append(_rect(mid, side, 0.5 * (hi - lo), half_t))
            kinds.append("breakwater")
    for _ in range(_draw_int(rng, pr["traps"]["count"])):
        # A U open towards the start, across the direct line: a greedy heading sails into it.
        t = pr["traps"]
        width, depth, th = draw_value(rng, t["width_m"]), draw_value(rng, t["depth_m"]), t["thickness_m"]
        base = start + draw_value(rng, t["along_frac"]) * length * axis + draw_value(rng, t["lateral_m"]) * side
        back = base + depth * axis
        hw = 0.5 * width
        pts = [base + hw * side, back + hw * side, back - hw * side, base - hw * side,
               base - (hw - th) * side, back - (hw - th) * side - th * axis,
               back + (hw - th) * side - th * axis, base + (hw - th) * side]
        polys.append(np.array(pts))
        kinds.append("trap")
    for _ in range(_draw_int(rng, pr["circles"]["count"])):
        r = draw_value(rng, pr["circles"]["radius_m"])
        circles.append([rng.uniform(*rn), rng.uniform(*re), r])
    for _ in range(_draw_int(rng, pr["polygons"]["count"])):
        p = pr["polygons"]
        r = draw_value(rng, p["radius_m"])
        k = _draw_int(rng, p["vertices"])
        center = np.array([rng.uniform(*rn), rng.uniform(*re)])
        # Vertices spread round the centre (jittered) so that no polygon degenerates into a sliver
        # thinner than the gaps between laser rays.
        ang = 2 * np.pi * (np.arange(k) + rng.uniform(-0.3, 0.3, k)) / k + rng.uniform(0, 2 * np.pi)
        rad = r * rng.uniform(0.7, 1.0, k)
        polys.append(center + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1))
        kinds.append("polygon")
    return circles, polys, kinds


def _clear_of(points: np.ndarray, circles: list[list[float]], polys: list[np.ndarray], kinds: list[str],
              clearance_m: float) -> tuple[list[list[float]], list[np.ndarray], list[str]]:
    """Drop procedural obstacles closer than ``clearance_m`` to any of ``points`` (P, 2); ``kinds``
    (one per polygon) follows its polygons."""
    centres = np.array(circles, dtype=float).reshape(-1, 3)
    gap_c = (np.linalg.norm(points[None] - centres[:, None, :2], axis=2) - centres[:, 2:3]).min(axis=1, initial=np.inf)
    keep_c = [c for c, gap in zip(circles, gap_c) if gap > clearance_m]
    if polys:  # every polygon's edges in one distance call, then the nearest edge of each polygon
        firsts = np.cumsum([0] + [len(p) for p in polys[:-1]])
        edge_gap = point_segment_distance_m(points, np.concatenate([polygon_segments(p) for p in polys])).min(axis=0)
        gap_p = np.minimum.reduceat(edge_gap, firsts)
    keep_p = [i for i, p in enumerate(polys) if gap_p[i] > clearance_m and not _inside(points, p)]
    return keep_c, [polys[i] for i in keep_p], [kinds[i] for i in keep_p]


def _inside(points: np.ndarray, poly: np.ndarray) -> bool:
    from matplotlib.path import Path as MplPath
    return bool(MplPath(poly).contains_points(points).any())


def hull_clearance_m(params: BoatParams = BoatParams()) -> float:
    """Clearance (m) a path keeps from obstacles: the hull's half-beam and ``HULL_CLEARANCE_MARGIN_M``
    (the shortest path that path efficiency divides by)."""
    return 0.5 * params.beam_m + HULL_CLEARANCE_MARGIN_M


def solvability_clearance_m(scenario: Scenario, params: BoatParams = BoatParams()) -> float:
    """Clearance (m) the solvability test keeps from obstacles: the hull's half-beam and a margin, or half
    the scenario's ``passage_width_m`` where that is more (the narrowest gap a map keeps open)."""
    return max(hull_clearance_m(params), 0.5 * scenario.spec["procedural"]["passage_width_m"])


def generate_world(scenario: Scenario, rng: np.random.Generator, with_shortest_path: bool = False,
                   params: BoatParams = BoatParams(), max_attempts: int = 200) -> World:
    """Draw one solvable map of ``scenario`` from ``rng`` (resampling unsolvable draws)."""
    sp = scenario.spec
    bounds = (tuple(sp["bounds"]["north_m"]), tuple(sp["bounds"]["east_m"]))
    clearance = hull_clearance_m(params)
    passage_clearance = solvability_clearance_m(scenario, params)
    margin = 0.5 * params.length_m + 2.0
    pr = sp["procedural"]
    for _ in range(max_attempts):
        start = np.array([draw_value(rng, sp["start"]["north_m"]), draw_value(rng, sp["start"]["east_m"])])
        goal = np.array([draw_value(rng, sp["goal"]["north_m"]), draw_value(rng, sp["goal"]["east_m"])])
        dist = float(np.linalg.norm(goal - start))
        if not sp["goal"]["min_distance_m"] <= dist <= sp["goal"]["max_distance_m"]:
            continue
        if not all(b[0] + margin <= p[i] <= b[1] - margin for p in (start, goal) for i, b in enumerate(bounds)):
            continue
        heading = sp["start"]["heading_deg"]
        base = np.arctan2(goal[1] - start[1], goal[0] - start[0]) if heading == "goal" else np.deg2rad(heading)
        jitter = np.deg2rad(draw_value(rng, [-1, 1]) * draw_value(rng, sp["start"]["heading_jitter_deg"]))
        psi = float(wrap_angle_rad(base + jitter))
        world = _fixed_world(sp, tuple(start), psi, goal)
        circles, polys, kinds = _procedural(sp, rng, start, goal, bounds)
        circles, polys, kinds = _clear_of(start[None], circles, polys, kinds, pr["clearance_start_m"])
        circles, polys, kinds = _clear_of(goal[None], circles, polys, kinds, pr["clearance_goal_m"])
        world.circles = np.concatenate([world.circles, np.array(circles).reshape(-1, 3)])
        world.polygons = world.polygons + polys
        world.circle_kinds = world.circle_kinds + ["circle"] * len(circles)
        world.polygon_kinds = world.polygon_kinds + kinds
        eta = np.array([[start[0], start[1], psi]])
        if hull_collides(eta, params.length_m + 2, params.beam_m + 2, world.circles[None],
                         world.segments()[None])[0]:
            continue
        if _distance_to_obstacles(world, goal) < world.goal_radius_m:
            continue
        if not is_solvable(world, passage_clearance, pr["check_cell_m"]):
            continue
        if with_shortest_path:
            world.shortest_path_m = shortest_path_m(world, clearance, SHORTEST_PATH_CELL_M)
        return world
    raise ScenarioError(f"{scenario.source}: no solvable map in {max_attempts} draws; lower the obstacle "
                        "counts or sizes, or widen the gaps")
