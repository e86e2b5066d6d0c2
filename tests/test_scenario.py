"""Scenario files (sim.scenario): shipped scenarios, clear loading errors, solvability and shortest path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from sim.boat import BoatParams
from sim.geometry import hull_collides
from sim.planning import (MAX_SEARCH_CELLS, _grid_graph, dilate_disk, goal_distance_field, is_solvable,
                          search_cell_m, shortest_path_m)
from sim.scenario import (SCHEMA, Scenario, ScenarioError, available_scenarios, _clear_of, draw_value,
                          generate_world, hull_clearance_m, load_scenario)
from sim.world import World

SHIPPED = ("primary", "medium", "advanced", "train")
P = BoatParams()
CLEARANCE_M = hull_clearance_m(P)


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def open_world(start=(20.0, 20.0), goal=(120.0, 120.0), polygons=(), circles=()) -> World:
    return World((0.0, 150.0), (0.0, 150.0), np.asarray(circles, float).reshape(-1, 3),
                 [np.asarray(p, float) for p in polygons], np.asarray(start, float), 0.0,
                 np.asarray(goal, float), 5.0)


def rect(n0, n1, e0, e1) -> np.ndarray:
    return np.array([[n0, e0], [n1, e0], [n1, e1], [n0, e1]], float)


# ------------------------------------------------------------------------------------ shipped scenarios
def test_shipped_scenarios_are_listed():
    assert set(SHIPPED) <= set(available_scenarios())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_loads_and_generates_solvable_maps(name):
    sc = load_scenario(name)
    assert sc.name == name and sc.step_limit > 0
    assert Path(sc.source).is_file()
    sp = sc.spec
    worlds = [generate_world(sc, np.random.default_rng(seed)) for seed in range(4)]
    for w in worlds:
        assert is_solvable(w, max(CLEARANCE_M, 0.5 * sp["procedural"]["passage_width_m"]))
        # Start and goal drawn from the file's ranges, inside the bounds.
        for point, table in ((w.start_ne_m, sp["start"]), (w.goal_ne_m, sp["goal"])):
            for value, key in zip(point, ("north_m", "east_m")):
                lo, hi = table[key] if isinstance(table[key], list) else (table[key], table[key])
                assert lo <= value <= hi
        assert sp["goal"]["min_distance_m"] <= w.start_goal_distance_m <= sp["goal"]["max_distance_m"]
        # Heading: towards the goal within the jitter, wrapped to [-pi, pi).
        assert -np.pi <= w.start_heading_rad < np.pi
        to_goal = np.arctan2(*(w.goal_ne_m - w.start_ne_m)[::-1])
        off = (w.start_heading_rad - to_goal + np.pi) % (2 * np.pi) - np.pi
        assert abs(off) <= np.deg2rad(sp["start"]["heading_jitter_deg"]) + 1e-9
        # The boat does not start in contact with anything.
        assert not hull_collides(np.array([[*w.start_ne_m, w.start_heading_rad]]), P.length_m, P.beam_m,
                                 w.circles[None], w.segments()[None])[0]
        # Fixed obstacles of the file are in every map.
        for c in sp["obstacles"]["circles"]:
            assert any(np.allclose(row, [c["north_m"], c["east_m"], c["radius_m"]]) for row in w.circles)
        n_fixed_polys = len(sp["obstacles"]["polygons"])
        for k, poly in enumerate(sp["obstacles"]["polygons"]):
            np.testing.assert_allclose(w.polygons[k], poly["vertices_ne_m"])
        assert len(w.circles) + len(w.polygons) > len(sp["obstacles"]["circles"]) + n_fixed_polys or \
            name == "train"  # procedural obstacles on top (train may draw zero)
    # Different seeds, different maps; the same seed, the same map.
    assert not np.array_equal(worlds[0].start_ne_m, worlds[1].start_ne_m)
    again = generate_world(sc, np.random.default_rng(0))
    np.testing.assert_array_equal(again.circles, worlds[0].circles)
    np.testing.assert_array_equal(again.start_ne_m, worlds[0].start_ne_m)


def test_primary_start_goal_about_140_m():
    # Paper §4.2: about 140 m from start to goal (start [17, 23]², goal [116, 122]² in the file).
    sc = load_scenario("primary")
    d = [generate_world(sc, np.random.default_rng(s)).start_goal_distance_m for s in range(6)]
    assert all(93 * math.sqrt(2) <= x <= 105 * math.sqrt(2) for x in d)


def test_shortest_path_of_generated_map_at_least_straight_line():
    sc = load_scenario("advanced")  # a trap and a wall across the direct line
    w = generate_world(sc, np.random.default_rng(2), with_shortest_path=True)
    assert math.isfinite(w.shortest_path_m)
    assert w.shortest_path_m > 0.97 * (w.start_goal_distance_m - w.goal_radius_m)


def test_a_large_chart_is_searched_on_coarser_cells_and_keeps_its_length():
    """A 3 km chart at 0.5 m would be 36 million cells (tens of GB, seconds of GIL held by the
    simulator's background search): it is searched on cells that keep the grid under the cap, and the
    open-water path still comes out at the straight line into the goal circle."""
    big = World((0.0, 3000.0), (0.0, 3000.0), np.zeros((0, 3)), [], np.array([1500.0, 1500.0]), 0.0,
                np.array([2900.0, 2900.0]), 5.0)
    cell = search_cell_m(big, 0.5)
    assert cell > 0.5 and math.ceil(3000.0 / cell) ** 2 <= MAX_SEARCH_CELLS * 1.01
    assert search_cell_m(open_world(), 0.5) == 0.5  # the shipped scenarios' 150 m charts keep 0.5 m cells
    straight = math.hypot(1400.0, 1400.0) - 5.0
    assert straight <= shortest_path_m(big, CLEARANCE_M) <= 1.01 * straight
    assert is_solvable(big, CLEARANCE_M)


def test_load_by_path_and_by_scenario_object(tmp_path):
    path = write(tmp_path, 'name = "mine"\nstep_limit = 42\n')
    sc = load_scenario(path)
    assert sc.name == "mine" and sc.step_limit == 42 and sc.source == str(path)
    assert load_scenario(str(path)).step_limit == 42
    assert load_scenario(sc) is sc
    unnamed = load_scenario(write(tmp_path, "step_limit = 7\n", "harbour.toml"))
    assert unnamed.name == "harbour"  # named after the file
    # Defaults from SCHEMA fill what the file leaves out.
    assert unnamed["sensors"]["laser_rays"] == SCHEMA["sensors"]["laser_rays"]
    assert unnamed["goal"]["radius_m"] == SCHEMA["goal"]["radius_m"]


def test_shipped_file_by_path_equals_by_name():
    by_name = load_scenario("medium")
    by_path = load_scenario(Path(by_name.source))
    assert by_name.spec == by_path.spec


def test_draw_value():
    rng = np.random.default_rng(0)
    assert draw_value(rng, 3) == 3.0
    draws = [draw_value(rng, [2.0, 4.0]) for _ in range(200)]
    assert 2.0 <= min(draws) and max(draws) <= 4.0 and max(draws) - min(draws) > 1.5


# ------------------------------------------------------------------------------------ errors
def test_unknown_scenario_name_lists_available():
    with pytest.raises(ScenarioError) as exc:
        load_scenario("primery")
    msg = str(exc.value)
    assert "primery" in msg
    for name in available_scenarios():
        assert name in msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="is a folder; give a .toml file"):
        load_scenario(tmp_path)


def test_bad_toml(tmp_path):
    path = write(tmp_path, "[bounds\nnorth_m = [0, 10]\n")
    with pytest.raises(ScenarioError, match="not valid TOML") as exc:
        load_scenario(path)
    assert str(path) in str(exc.value)


@pytest.mark.parametrize("text, key", [
    ("step_limt = 10\n", "step_limt"),
    ("[current]\nspeeed_mps = 0.3\n", "current.speeed_mps"),
    ("[procedural.circles]\ncount = 3\nradius = 2\n", "procedural.circles.radius"),
    ("[[obstacles.circles]]\nnorth_m = 5\neast_m = 5\nradius_m = 1\ncolour = 'red'\n", "colour"),
    ("[weather]\nwind = 3\n", "weather"),
])
def test_unknown_key_is_named(tmp_path, text, key):
    with pytest.raises(ScenarioError, match="unknown key") as exc:
        load_scenario(write(tmp_path, text))
    assert repr(key) in str(exc.value) or key in str(exc.value)


@pytest.mark.parametrize("text, key, hint", [
    ('step_limit = "long"\n', "step_limit", "integer"),
    ("step_limit = [100, 200]\n", "step_limit", "integer"),
    ("[sensors]\nlaser_rays = 12.5\n", "sensors.laser_rays", "integer"),
    ('[goal]\nradius_m = "big"\n', "goal.radius_m", "number"),
    ("[goal]\nradius_m = [3.0, 5.0]\n", "goal.radius_m", "single number"),
    ("[goal]\nnorth_m = [120.0, 110.0]\n", "goal.north_m", "low <= high"),
    ("[goal]\nnorth_m = [1, 2, 3]\n", "goal.north_m", "pair"),
    ('[start]\nheading_deg = "north"\n', "start.heading_deg", "goal"),
    ("[bounds]\nnorth_m = 100\n", "bounds.north_m", "pair"),
    ("[current]\ntime_constant_s = 0\n", "current.time_constant_s", "positive"),
    ("[procedural]\ncheck_cell_m = 0.0\n", "procedural.check_cell_m", "positive"),
    ("[procedural.circles]\ncount = -2\n", "procedural.circles.count", "negative"),
    ("[procedural.circles]\ncount = 2.5\n", "procedural.circles.count", "integer"),
    ("[sensors]\nlaser_dropout_prob = 1.5\n", "sensors.laser_dropout_prob", "[0, 1]"),
    ("name = 3\n", "name", "string"),
    ("[goal]\nradius_m = true\n", "goal.radius_m", "number"),
    ("current = 0.3\n", "current", "table"),
    ("[obstacles]\ncircles = { north_m = 1 }\n", "obstacles.circles", "array of tables"),
    ("[[obstacles.polygons]]\nvertices_ne_m = [[0, 0], [1, 1]]\n", "obstacles.polygons[0].vertices_ne_m", "3"),
])
def test_wrong_type_is_named(tmp_path, text, key, hint):
    with pytest.raises(ScenarioError) as exc:
        load_scenario(write(tmp_path, text))
    msg = str(exc.value)
    assert key in msg and hint in msg


def test_circle_missing_a_key(tmp_path):
    with pytest.raises(ScenarioError, match=r"obstacles.circles\[1\] lacks \['radius_m'\]"):
        load_scenario(write(tmp_path, "[[obstacles.circles]]\nnorth_m = 5\neast_m = 5\nradius_m = 1\n"
                                      "[[obstacles.circles]]\nnorth_m = 50\neast_m = 50\n"))


def test_start_overlapping_fixed_obstacle(tmp_path):
    text = ("[start]\nnorth_m = 20.0\neast_m = 20.0\n"
            "[[obstacles.circles]]\nnorth_m = 24.0\neast_m = 21.0\nradius_m = 2.0\n")
    with pytest.raises(ScenarioError, match="overlaps a fixed obstacle"):
        load_scenario(write(tmp_path, text))
    # Inside a large polygon, far from its edges, is an overlap too.
    text = "[start]\nnorth_m = 50.0\neast_m = 50.0\n[[obstacles.polygons]]\n" \
           "vertices_ne_m = [[20.0, 20.0], [80.0, 20.0], [80.0, 80.0], [20.0, 80.0]]\n"
    with pytest.raises(ScenarioError, match="overlaps a fixed obstacle"):
        load_scenario(write(tmp_path, text))
    # Clear of it by more than the hull's half-diagonal: fine.
    text = ("[start]\nnorth_m = 20.0\neast_m = 20.0\n"
            "[[obstacles.circles]]\nnorth_m = 30.0\neast_m = 20.0\nradius_m = 2.0\n")
    assert isinstance(load_scenario(write(tmp_path, text)), Scenario)


def test_start_outside_bounds(tmp_path):
    with pytest.raises(ScenarioError, match="outside the bounds"):
        load_scenario(write(tmp_path, "[start]\nnorth_m = 200.0\neast_m = 20.0\n"))


def test_fixed_goal_inside_obstacle(tmp_path):
    text = "[goal]\nnorth_m = 119.0\neast_m = 119.0\n[[obstacles.circles]]\nnorth_m = 120.0\neast_m = 119.0\n" \
           "radius_m = 3.0\n"
    with pytest.raises(ScenarioError, match="goal"):
        load_scenario(write(tmp_path, text))


def test_unsolvable_scenario_fails_with_advice(tmp_path):
    # A fixed wall from bound to bound between start and goal: no draw can be solved.
    text = "[[obstacles.polygons]]\nvertices_ne_m = [[70.0, -1.0], [72.0, -1.0], [72.0, 151.0], [70.0, 151.0]]\n"
    sc = load_scenario(write(tmp_path, text))
    with pytest.raises(ScenarioError, match="no solvable map"):
        generate_world(sc, np.random.default_rng(0), max_attempts=3)


def test_passage_width_rejects_gaps_the_boat_cannot_turn_through(tmp_path):
    # A breakwater across the line with a 7 m gap: wide enough for the hull, narrower than the passage
    # the scenario asks for, so no map is kept.
    wall = "[procedural]\nwalls = { count = 1, gap_m = 7.0, thickness_m = 1.5, along_frac = 0.5 }\n"
    hull_only = load_scenario(write(tmp_path, wall))
    w = generate_world(hull_only, np.random.default_rng(0), max_attempts=3)
    assert is_solvable(w, CLEARANCE_M) and not is_solvable(w, 5.0)
    narrow = load_scenario(write(tmp_path, wall + "passage_width_m = 10.0\n"))
    with pytest.raises(ScenarioError, match="no solvable map"):
        generate_world(narrow, np.random.default_rng(0), max_attempts=3)
    wide = load_scenario(write(tmp_path, wall.replace("7.0", "14.0") + "passage_width_m = 10.0\n"))
    assert is_solvable(generate_world(wide, np.random.default_rng(0), max_attempts=3), 5.0)


# ------------------------------------------------------------------------------------ solvability
def test_empty_map_solvable_and_straight():
    # The path ends on entering the goal circle (where the episode ends): straight line minus its radius.
    w = open_world()
    assert is_solvable(w, CLEARANCE_M)
    straight = w.start_goal_distance_m - w.goal_radius_m
    assert shortest_path_m(w, CLEARANCE_M) == pytest.approx(straight, rel=0.03)
    w = open_world(start=(20.0, 130.0), goal=(100.0, 40.0))  # a direction off the grid's moves
    assert shortest_path_m(w, CLEARANCE_M) == pytest.approx(w.start_goal_distance_m - w.goal_radius_m, rel=0.03)
    w.goal_radius_m = 0.1  # a point goal: the full straight distance
    assert shortest_path_m(w, CLEARANCE_M) == pytest.approx(w.start_goal_distance_m, rel=0.03)


def test_wall_across_the_world_is_unsolvable():
    w = open_world(polygons=[rect(69.0, 71.0, -1.0, 151.0)])
    assert not is_solvable(w, CLEARANCE_M)
    assert shortest_path_m(w, CLEARANCE_M) == math.inf


def test_gap_narrower_than_the_hull_is_unsolvable():
    # Wall across the world with a gap of 3 m: the hull (beam 2.9 m) plus margins does not fit.
    gap = (73.5, 76.5)
    polys = [rect(69.0, 71.0, -1.0, gap[0]), rect(69.0, 71.0, gap[1], 151.0)]
    assert not is_solvable(open_world(polygons=polys), CLEARANCE_M)
    gap = (70.0, 80.0)  # 10 m: fits
    polys = [rect(69.0, 71.0, -1.0, gap[0]), rect(69.0, 71.0, gap[1], 151.0)]
    assert is_solvable(open_world(polygons=polys), CLEARANCE_M)


def test_wall_with_gap_gives_longer_path():
    # Start and goal on one meridian, a wall across it from the west bound to east = 100; the gap is
    # east of it. The path must round the wall's end (70, 100) with the clearance.
    start, goal = np.array([20.0, 20.0]), np.array([120.0, 20.0])
    w = open_world(start=start, goal=goal, polygons=[rect(69.25, 70.75, -1.0, 100.0)])
    assert is_solvable(w, CLEARANCE_M)
    length = shortest_path_m(w, CLEARANCE_M)
    a, b = np.array([69.25, 100.0 + CLEARANCE_M]), np.array([70.75, 100.0 + CLEARANCE_M])
    hand = np.linalg.norm(a - start) + np.linalg.norm(b - a) + np.linalg.norm(goal - b) - w.goal_radius_m
    assert length > 1.5 * w.start_goal_distance_m
    assert length == pytest.approx(hand, rel=0.03)


def test_circle_on_the_line_costs_a_little():
    w = open_world(circles=[(70.0, 70.0, 10.0)])
    assert is_solvable(w, CLEARANCE_M)
    straight = w.start_goal_distance_m
    length = shortest_path_m(w, CLEARANCE_M)
    # Around a disc of radius R + clearance centred on the line: tangent legs and an arc, by hand.
    r, d = 10.0 + CLEARANCE_M, straight / 2
    leg = math.sqrt(d * d - r * r)
    arc = r * (math.pi - 2 * math.atan2(leg, r))
    assert length == pytest.approx(2 * leg + arc - w.goal_radius_m, rel=0.03)
    assert length > straight - w.goal_radius_m + 1.0


def test_goal_distance_field_is_the_way_still_to_sail():
    # Open water: the straight distance to the goal circle's edge, anywhere on the chart.
    w = open_world()
    field = goal_distance_field(w)
    points = np.array([w.start_ne_m, [60.0, 120.0], [130.0, 20.0]])
    straight = np.linalg.norm(points - w.goal_ne_m, axis=1) - w.goal_radius_m
    np.testing.assert_allclose(field.at(points), straight, rtol=0.05)
    assert field.at(w.goal_ne_m[None])[0] == 0.0
    # A wall from the west bound to east = 100 between start and goal: south of the wall the way rounds
    # its end, as the shortest-path search from there finds; north of it the way is straight.
    wall = [rect(69.25, 70.75, -1.0, 100.0)]
    goal = np.array([120.0, 20.0])
    field = goal_distance_field(open_world(start=np.array([20.0, 20.0]), goal=goal, polygons=wall))
    south, north = np.array([60.0, 20.0]), np.array([80.0, 20.0])
    way_round = shortest_path_m(open_world(start=south, goal=goal, polygons=wall), 3.0)
    assert way_round > 2 * np.linalg.norm(goal - south)
    assert field.at(south[None])[0] == pytest.approx(way_round, rel=0.05)
    assert field.at(north[None])[0] == pytest.approx(np.linalg.norm(goal - north) - w.goal_radius_m, abs=2.5)  # ~a cell
    assert field.at(np.array([[68.5, 20.0]]))[0] > field.at(np.array([[65.0, 20.0]]))[0]  # rises into the wall
    assert np.isfinite(field.distance_m).all()


def test_goal_distance_field_stays_finite_when_the_goal_lies_within_the_clearance():
    """A goal 2 m off a circle, inside the field's 3 m clearance: the field grows from the goal's own
    cell as the straight way there, finite everywhere (a shaping reward on it never meets inf)."""
    w = World((0.0, 150.0), (0.0, 150.0), np.array([[121.0, 129.0, 6.0]]), [], np.array([20.0, 20.0]), 0.0,
              np.array([121.0, 121.0]), 0.5)
    field = goal_distance_field(w)
    assert np.isfinite(field.distance_m).all()
    assert field.at(np.array([[121.0, 101.0]]))[0] == pytest.approx(20.0, abs=2.5)


def test_goal_enclosed_is_unsolvable():
    ring = [rect(100.0, 102.0, 100.0, 140.0), rect(138.0, 140.0, 100.0, 140.0),
            rect(100.0, 140.0, 100.0, 102.0), rect(100.0, 140.0, 138.0, 140.0)]
    w = open_world(polygons=ring)
    assert not is_solvable(w, CLEARANCE_M)
    assert shortest_path_m(w, CLEARANCE_M) == math.inf


# ------------------------------------------------------------------------------------ docs
DOC = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"


def _leaf_paths(schema: dict, prefix: str = "") -> list[str]:
    out = []
    for key, value in schema.items():
        if isinstance(value, dict):
            out += _leaf_paths(value, f"{prefix}{key}.")
        elif hasattr(value, "item"):  # an array of tables
            out += _leaf_paths(value.item, f"{prefix}{key}.")
        else:
            out.append(f"{prefix}{key}")
    return out


def test_docs_name_every_schema_key():
    import re
    text = DOC.read_text()
    for path in _leaf_paths(SCHEMA):
        parts = path.split(".")
        # procedural.circles.count is written circles.count; current.speed_mps is written speed_mps.
        shown = ".".join(parts[1:]) if len(parts) >= 3 else parts[-1]
        assert re.search(rf"`[^`\n]*\b{re.escape(shown)}\b[^`\n]*`", text), f"{path} is not documented"


def test_docs_toml_examples_load(tmp_path):
    import re
    blocks = re.findall(r"```toml\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 2
    for k, block in enumerate(blocks):
        sc = load_scenario(write(tmp_path, block, f"example{k}.toml"))
        for seed in range(3):
            assert is_solvable(generate_world(sc, np.random.default_rng(seed)), CLEARANCE_M)


def _scenario_variant_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("scenario_variant", "scripts/scenario_variant.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_scenario_variant_changes_only_the_laser_it_is_told(tmp_path, capsys):
    tool = _scenario_variant_module()
    out = tmp_path / "advanced_r50.toml"
    assert tool.main(["advanced", "--set", "laser_range_m=50.0", "--set", "laser_beam_width_deg=5.0",
                      "--suffix", "r50", "--out", str(out)]) == 0
    base, copy = load_scenario("advanced"), load_scenario(str(out))
    assert copy.name == "advanced_r50" and copy.sensors.laser_range_m == 50.0
    assert copy.sensors.laser_beam_width_deg == 5.0  # the source's own 15° line was replaced, not doubled
    assert {k: v for k, v in copy.spec.items() if k not in ("sensors", "name")} == \
        {k: v for k, v in base.spec.items() if k not in ("sensors", "name")}
    assert tool.main(["advanced", "--set", "laser_rays=0", "--suffix", "x", "--out", str(tmp_path / "bad.toml")]) == 2
    assert "laser_rays" in capsys.readouterr().err and not (tmp_path / "bad.toml").exists()


@pytest.mark.parametrize("shape,radius_m,cell_m", [((60, 80), 5.0, 1.0), ((90, 70), 5.0, 0.5), ((40, 40), 3.0, 2.0),
                                                   ((30, 50), 2.2, 0.5), ((20, 20), 0.4, 1.0), ((3, 40), 4.0, 1.0)])
def test_disk_dilation_marks_the_cells_the_distance_transform_puts_within_the_radius(shape, radius_m, cell_m):
    """The solvability grid's clearance by prefix sums marks exactly the cells whose centre lies within
    the radius of an occupied centre, as thresholding scipy's Euclidean distance transform does."""
    rng = np.random.default_rng(7)
    for density in (0.002, 0.03, 0.3):
        occ = rng.random(shape) < density
        occ[0, 0] = True
        expected = ndimage.distance_transform_edt(~occ) * cell_m <= radius_m
        assert np.array_equal(dilate_disk(occ, radius_m, cell_m), expected)


def test_search_graph_joins_exactly_the_free_cells_a_move_may_pass_between():
    """Each of the 16 moves joins two free cells, both ways with one length; a knight move (2, 1)
    also needs free the cell it passes over, (1, 0) from its start, whichever end it starts from."""
    rng = np.random.default_rng(11)
    for density in (0.0, 0.2, 0.5):
        free = rng.random((9, 12)) >= density
        graph, node = _grid_graph(free, 0.5)
        assert np.array_equal(node >= 0, free) and sorted(node[free]) == list(range(free.sum()))
        expected = {}
        cells = [(r, c) for r in range(9) for c in range(12) if free[r, c]]
        for r, c in cells:
            for dr, dc in [(1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2)]:
                r2, c2 = r + dr, c + dc
                if not (0 <= r2 < 9 and 0 <= c2 < 12 and free[r2, c2]):
                    continue
                if abs(dr) + abs(dc) == 3 and not free[(r + 1, c) if dr == 2 else (r, c + (1 if dc > 0 else -1))]:
                    continue
                length = 0.5 * math.hypot(dr, dc)
                expected[node[r, c], node[r2, c2]] = expected[node[r2, c2], node[r, c]] = length
        coo = graph.tocoo()
        assert dict(zip(zip(coo.row.tolist(), coo.col.tolist()), coo.data.tolist())) == expected


def test_clear_of_drops_exactly_the_obstacles_within_the_clearance():
    """Obstacles nearer than the clearance to the point, or around it, go; the rest stay, in order."""
    point = np.array([[50.0, 50.0]])
    circles = [[50.0, 58.0, 2.0], [50.0, 62.0, 2.0], [80.0, 80.0, 3.0]]  # gaps 6, 10, ~39 m
    square = np.array([[30.0, 30.0], [70.0, 30.0], [70.0, 70.0], [30.0, 70.0]])  # round the point, edges 20 m off
    near = np.array([[50.0, 41.0], [40.0, 41.0], [40.0, 30.0]])  # 9 m away
    far = np.array([[50.0, 30.0], [40.0, 30.0], [40.0, 20.0]])  # 20 m away
    kept_c, kept_p, kinds = _clear_of(point, circles, [square, near, far], ["a", "b", "c"], 8.0)
    assert kept_c == circles[1:]
    assert kinds == ["b", "c"] and kept_p[0] is near and kept_p[1] is far
    assert _clear_of(point, [], [], [], 8.0) == ([], [], [])
