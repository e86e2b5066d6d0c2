"""How crowded is the way from start to goal? Obstacles near the direct line, per 100 m of it.

For each scenario, draws maps from a fixed seed and counts the obstacles (circles and polygons; a
breakwater counts as its two pieces) whose edge comes within ``--half-width-m`` of the straight
start→goal line, per 100 m of that line. It is a rough measure of difficulty, used to check that the
training scenario covers the evaluation scenarios (docs/scenarios.md).

    python scripts/scenario_density.py train primary medium advanced --maps 300
"""

from __future__ import annotations

import argparse

import numpy as np

from sim.geometry import point_segment_distance_m, polygon_segments
from sim.scenario import generate_world, load_scenario
from sim.world import World


def obstacles_near_line_per_100m(world: World, half_width_m: float) -> float:
    """Obstacles whose edge is within ``half_width_m`` of the start→goal segment, per 100 m of it."""
    start, goal = np.asarray(world.start_ne_m, dtype=float), np.asarray(world.goal_ne_m, dtype=float)
    length_m = float(np.linalg.norm(goal - start))
    line = start + np.linspace(0.0, 1.0, int(length_m) + 2)[:, None] * (goal - start)  # points ≤ 1 m apart
    near = sum(int((np.linalg.norm(line - c[:2], axis=1) - c[2]).min() < half_width_m) for c in world.circles)
    near += sum(int(point_segment_distance_m(line, polygon_segments(p)).min() < half_width_m)
                for p in world.polygons)
    return 100.0 * near / length_m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenarios", nargs="+", help="scenario names or .toml paths")
    ap.add_argument("--maps", type=int, default=300, help="maps drawn per scenario (default 300)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--half-width-m", type=float, default=15.0, help="half-width of the corridor (default 15 m)")
    args = ap.parse_args()
    print(f"obstacles within {args.half_width_m:g} m of the start→goal line, per 100 m ({args.maps} maps, "
          f"seed {args.seed})")
    print(f"{'scenario':<12} {'mean':>6} {'p10':>6} {'p50':>6} {'p90':>6}")
    for name in args.scenarios:
        scenario = load_scenario(name)
        rng = np.random.default_rng(args.seed)
        d = np.array([obstacles_near_line_per_100m(generate_world(scenario, rng), args.half_width_m)
                      for _ in range(args.maps)])
        p10, p50, p90 = np.percentile(d, [10, 50, 90])
        print(f"{scenario['name'] or name:<12} {d.mean():6.2f} {p10:6.2f} {p50:6.2f} {p90:6.2f}")


if __name__ == "__main__":
    main()
