#!/usr/bin/env python
"""Map drawing: milliseconds per ``sim.scenario.generate_world``, and its clearance step two ways.

Training draws a new map at the start of every episode (about 64,000 in a shipped run of 3.0M boat-steps), so map
drawing is part of training's wall time. For each scenario the script prints

* the median time of one ``generate_world`` over ``--maps`` draws (the procedural draw, the obstacle
  clearance checks and the solvability test; unsolvable draws are redrawn inside the call), and
* the median time of the shortest collision-free path on those maps (``sim.planning.shortest_path_m``
  at ``SHORTEST_PATH_CELL_M``, what evaluation adds to each map for path efficiency), and
* on the solvability grids of those maps (the scenario's ``check_cell_m`` and passage clearance), the
  median time of the clearance step as ``sim.planning.dilate_disk`` does it and as thresholding scipy's
  Euclidean distance transform did it before, with a check that both mark the same cells.

    .venv/bin/python scripts/bench_maps.py [--scenarios train primary medium advanced] [--maps 300]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy import ndimage

from sim.planning import dilate_disk, occupancy_grid, shortest_path_m
from sim.scenario import (SHORTEST_PATH_CELL_M, generate_world, hull_clearance_m, load_scenario,
                          solvability_clearance_m)


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def padded_occupancy(world, cell_m: float) -> np.ndarray:
    """The grid that the clearance step works on: the obstacles' cells, with the bounds round them."""
    return np.pad(occupancy_grid(world, cell_m)[0], 1, constant_values=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["train", "primary", "medium", "advanced"])
    ap.add_argument("--maps", type=int, default=300, help="maps drawn per scenario (default 300)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(f"{'scenario':10s} {'map ms':>8s} {'shortest path ms':>17s} {'clearance: disk ms':>19s} {'EDT ms':>8s}"
          "  same cells")
    for name in args.scenarios:
        scenario = load_scenario(name)
        cell_m = scenario.spec["procedural"]["check_cell_m"]
        clearance_m = solvability_clearance_m(scenario)
        rng = np.random.default_rng(args.seed)
        generate_world(scenario, rng)  # warm-up: numba kernels, imports
        worlds, times = [], []
        for _ in range(args.maps):
            t0 = time.perf_counter()
            worlds.append(generate_world(scenario, rng))
            times.append(time.perf_counter() - t0)
        path = [median_ms(lambda w=w: shortest_path_m(w, hull_clearance_m(), SHORTEST_PATH_CELL_M), 1)
                for w in worlds]
        grids = [padded_occupancy(w, cell_m) for w in worlds[:50]]
        same = all(np.array_equal(dilate_disk(g, clearance_m, cell_m),
                                  ndimage.distance_transform_edt(~g) * cell_m <= clearance_m) for g in grids)
        disk = statistics.median(median_ms(lambda g=g: dilate_disk(g, clearance_m, cell_m), 5) for g in grids)
        edt = statistics.median(median_ms(lambda g=g: ndimage.distance_transform_edt(~g) * cell_m <= clearance_m, 5)
                                for g in grids)
        print(f"{name:10s} {1e3 * statistics.median(times):8.2f} {statistics.median(path):17.2f} {disk:19.3f} "
              f"{edt:8.3f}  {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
