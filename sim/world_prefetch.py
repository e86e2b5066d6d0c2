"""Draw the maps of seeded episodes in worker processes, ahead of the boats that will sail them.

A seeded episode's map is a pure function of the scenario and the seed (``USVNavBatch.reset_boat``),
and drawing one is costly: with the solvability test and the shortest path that path efficiency needs,
tens of milliseconds a map on the advanced scenario, about as much as sailing it (``scripts/bench_maps.py``
times the draw without the shortest path; ``scripts/bench_eval.py`` the evaluation with and without
workers). ``WorldPrefetch`` draws them in a process pool while the caller's process sails the boats, and
hands them over as entries of ``USVNavBatch``'s ``world_cache``, (world, generator state after drawing
it), so the episodes are the same, bit for bit, as when the boats draw their own maps
(tests/test_evaluate_speed.py).
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Iterable

from sim.boat import BoatParams
from sim.scenario import Scenario, generate_world, load_scenario
from sim.vector_env import seed_generator
from sim.world import World

SEEDS_PER_TASK = 25
"""Maps one worker task draws (about a second on the advanced scenario): few enough that the first
boats wait little, many enough that the hand-over costs little."""


def draw_seeded_worlds(scenario: Scenario, seeds: list[int], with_shortest_path: bool,
                       params: BoatParams) -> list[tuple[World, dict]]:
    """The world-cache entries of these seeds: each map as ``reset_boat(seed=…)`` draws it, and the
    state of the seed's generator after drawing it."""
    entries = []
    for seed in seeds:
        g = seed_generator(seed)
        entries.append((generate_world(scenario, g, with_shortest_path, params), g.bit_generator.state))
    return entries


def _start_context() -> multiprocessing.context.BaseContext:
    """fork where the platform has it: a worker starts in milliseconds and needs no ``__main__`` guard
    in the caller's script. The workers run numpy and scipy only, never torch, so the torch thread pool
    a forked child inherits is never entered (the known hazard of forking a torch process)."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if "fork" in methods else "spawn")


class WorldPrefetch:
    """A pool of ``workers`` processes drawing the maps of ``seeds`` (in order) from the moment it is made,
    in tasks of ``SEEDS_PER_TASK`` seeds.

    ``fill(cache, seeds)`` puts those seeds' maps into ``cache`` under the key that ``USVNavBatch`` looks
    up, as soon as they are drawn. Use it as a context manager, so that the workers stop with it.
    """

    def __init__(self, scenario: str | Scenario, seeds: Iterable[int], workers: int,
                 with_shortest_path: bool = True, params: BoatParams = BoatParams()) -> None:
        if workers < 1:
            raise ValueError(f"a prefetch needs at least 1 worker process, got {workers}")
        self.scenario = load_scenario(scenario)
        seeds = [int(s) for s in seeds]
        self._draw_options = (with_shortest_path, params)
        self._pool = ProcessPoolExecutor(workers, mp_context=_start_context())
        self._tasks: list[tuple[list[int], Future]] = []
        self._task_of: dict[int, int] = {}  # seed -> index into _tasks
        for i in range(0, len(seeds), SEEDS_PER_TASK):
            task_seeds = seeds[i:i + SEEDS_PER_TASK]
            self._task_of.update({s: len(self._tasks) for s in task_seeds})
            self._tasks.append((task_seeds, self._pool.submit(draw_seeded_worlds, self.scenario, task_seeds,
                                                              *self._draw_options)))

    def fill(self, cache: dict, seeds: Iterable[int]) -> None:
        """Put the maps of ``seeds`` (all given when the prefetch was made) into ``cache``.

        Rather than wait idle, this process draws the needed tasks that no worker has started yet, from
        the last one back, while the workers go on from the first."""
        seeds = [int(s) for s in seeds]
        unknown = [s for s in seeds if s not in self._task_of and (self.scenario.source, s) not in cache]
        if unknown:
            raise KeyError(f"seed {unknown[0]} is not among the seeds this prefetch draws")
        needed = sorted({self._task_of[s] for s in seeds if (self.scenario.source, s) not in cache})
        for index in reversed(needed):
            task_seeds, task = self._tasks[index]
            if not task.cancel():  # a worker has it, and so all the tasks before it
                break
            drawn: Future = Future()
            drawn.set_result(draw_seeded_worlds(self.scenario, task_seeds, *self._draw_options))
            self._tasks[index] = (task_seeds, drawn)
        for index in needed:
            task_seeds, task = self._tasks[index]
            cache.update({(self.scenario.source, s): entry for s, entry in zip(task_seeds, task.result())})

    def close(self) -> None:
        """Stop the workers, dropping the maps not drawn yet."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "WorldPrefetch":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
