"""What a boat ran into and where on its hull (sim.contact), and uanoa-eval's failure breakdown."""

from __future__ import annotations

import math

import numpy as np
import pytest

from policies.base import RandomPolicy
from policies.evaluate import run_episodes, summarise
from sim.boat import BoatParams
from sim.contact import OBSTACLE_KINDS, contact_of, hull_outline_body_m
from sim.scenario import generate_world, load_scenario
from sim.vector_env import seed_generator
from sim.world import World

P = BoatParams()
HX, HY = 0.5 * P.length_m, 0.5 * P.beam_m


def world(circles=(), polygons=(), polygon_kinds=()) -> World:
    return World((0.0, 150.0), (0.0, 150.0), np.asarray(circles, float).reshape(-1, 3),
                 [np.asarray(p, float) for p in polygons], np.array([10.0, 10.0]), 0.0,
                 np.array([140.0, 140.0]), 10.0, polygon_kinds=list(polygon_kinds))


def contact(w: World, north: float, east: float, heading_deg: float):
    return contact_of(w, np.array([north, east, math.radians(heading_deg)]), P.length_m, P.beam_m)


def test_outline_runs_round_the_hull_box():
    pts = hull_outline_body_m(P.length_m, P.beam_m)
    assert np.abs(pts[:, 0]).max() == pytest.approx(HX) and np.abs(pts[:, 1]).max() == pytest.approx(HY)
    on_edge = np.isclose(np.abs(pts[:, 0]), HX) | np.isclose(np.abs(pts[:, 1]), HY)
    assert on_edge.all()


@pytest.mark.parametrize("heading_deg", [0.0, 90.0, -135.0])
def test_bow_stern_and_sides_from_the_boats_heading(heading_deg):
    psi = math.radians(heading_deg)
    fwd, stbd = np.array([math.cos(psi), math.sin(psi)]), np.array([-math.sin(psi), math.cos(psi)])
    centre = np.array([75.0, 75.0])
    side_deg = math.degrees(math.atan2(HY, 2.0))  # a point of the side 2 m from amidships
    cases = {0.0: centre + (HX + 1.0) * fwd, 180.0: centre - (HX + 1.0) * fwd,
             side_deg: centre + 2.0 * fwd + (HY + 1.0) * stbd, side_deg - 180.0: centre - 2.0 * fwd - (HY + 1.0) * stbd}
    for bearing_deg, at in cases.items():
        c = contact(world([[at[0], at[1], 1.0]]), centre[0], centre[1], heading_deg)
        assert c.kind == "circle" and c.gap_m == pytest.approx(0.0, abs=0.01)
        assert abs((c.bearing_deg - bearing_deg + 180.0) % 360.0 - 180.0) < 1.0
        assert c.abaft_beam == (abs(bearing_deg) > 90.0)


def test_the_nearest_obstacle_is_named_by_its_kind():
    trap = [[60.0, 70.0], [60.0, 80.0], [61.0, 80.0], [61.0, 70.0]]
    wall = [[90.0, 0.0], [90.0, 150.0], [91.0, 150.0], [91.0, 0.0]]
    w = world(circles=[[40.0, 75.0, 2.0]], polygons=[trap, wall], polygon_kinds=["trap", "breakwater"])
    assert contact(w, 60.0 - HX, 75.0, 0.0).kind == "trap"
    assert contact(w, 90.0 - HX - 0.05, 20.0, 0.0).kind == "breakwater"
    assert contact(w, 40.0 + 2.0 + HX, 75.0, 0.0).kind == "circle"
    assert contact(w, 75.0, 150.0 - HY, 0.0).kind == "chart_edge"
    untagged = world(polygons=[trap])
    assert contact(untagged, 60.0 - HX, 75.0, 0.0).kind == "polygon"


def test_generated_worlds_tag_every_obstacle():
    adv = generate_world(load_scenario("advanced"), seed_generator(3))
    assert len(adv.polygon_kinds) == len(adv.polygons) and len(adv.circle_kinds) == len(adv.circles)
    assert adv.polygon_kinds.count("trap") == 1 and adv.polygon_kinds.count("breakwater") == 2
    assert set(adv.circle_kinds) == {"circle"}
    primary = generate_world(load_scenario("primary"), seed_generator(3))
    assert primary.polygon_kinds[0] == "fixed" and primary.circle_kinds[:2] == ["fixed", "fixed"]
    assert set(primary.polygon_kinds[1:]) <= {"polygon"} and set(primary.circle_kinds[2:]) == {"circle"}


def test_eval_breaks_collisions_down_by_what_was_hit():
    records, _, _ = run_episodes(RandomPolicy(0), "advanced", list(range(40)))
    hits = [r for r in records if r["outcome"] == "collision"]
    assert len(hits) > 30 and all(r["contact_obstacle"] in OBSTACLE_KINDS for r in hits)
    summary = summarise(records)
    assert sum(summary["collision_rate_by_obstacle"].values()) == pytest.approx(summary["collision_rate"])
    assert 0.0 <= summary["collisions_abaft_beam"] <= 1.0
    assert {r["contact_obstacle"] for r in hits} - {"chart_edge"}, "a random boat hits more than the edge"
    without = [{k: v for k, v in r.items() if not k.startswith("contact_")} for r in records]
    assert "collision_rate_by_obstacle" not in summarise(without)  # uanoa-sitl's records name no contact


def test_results_markdown_tables_what_the_boats_ran_into(tmp_path):
    from policies.results import write_markdown

    records, _, _ = run_episodes(RandomPolicy(0), "advanced", list(range(20)))
    metrics = summarise(records)
    table = {"advanced": {"uanoa": metrics, "random": metrics}}
    write_markdown(table, 20, 0, {}, tmp_path / "RESULTS.md", tmp_path / "figures")
    section = (tmp_path / "RESULTS.md").read_text().split("## What the boats ran into")[1].split("##")[0]
    rows = [line for line in section.splitlines() if line.startswith("| advanced |")]
    assert len(rows) == 1 and rows[0].startswith("| advanced | uanoa |")  # random is left out
    by = metrics["collision_rate_by_obstacle"]
    cells = [f"{100 * by[k]:.1f} %" for k in OBSTACLE_KINDS] + [f"{100 * metrics['collisions_abaft_beam']:.0f} %"]
    assert rows[0] == "| advanced | uanoa | " + " | ".join(cells) + " |"
