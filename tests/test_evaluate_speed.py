"""What makes ``uanoa-eval`` fast must not change an episode: maps drawn by worker processes
(``sim.world_prefetch``) and row-independent policies acting on the boats still sailing only."""

from __future__ import annotations

import importlib.util
import json
import os

import numpy as np
import pytest

from policies.agents import pretrained_path
from policies.classical import GapFollowerPolicy, PotentialFieldPolicy
from policies.ensemble import load_q_policy
from policies.evaluate import MIN_ACTING_ROWS, acting_rows, evaluate_policy, main as eval_main, run_episodes
from sim.vector_env import USVNavBatch
from sim.world_prefetch import WorldPrefetch, draw_seeded_worlds


def test_prefetched_maps_are_the_ones_the_boats_draw_themselves():
    seeds = [3, 4, 5, 6, 7, 8]
    cache: dict = {}
    with WorldPrefetch("medium", seeds, workers=2) as prefetch:
        prefetch.fill(cache, seeds)
    own = USVNavBatch("medium", len(seeds), seeds=seeds, autoreset=False, with_shortest_path=True)
    own_obs, _ = own.reset(seeds=seeds)
    fed = USVNavBatch("medium", len(seeds), seeds=seeds, autoreset=False, with_shortest_path=True, world_cache=cache)
    fed_obs, _ = fed.reset(seeds=seeds)
    assert len(cache) == len(seeds)
    for a, b in zip(own.worlds.worlds, fed.worlds.worlds):
        assert np.array_equal(a.circles, b.circles)
        assert len(a.polygons) == len(b.polygons) and all(np.array_equal(p, q) for p, q in zip(a.polygons, b.polygons))
        assert a.shortest_path_m == b.shortest_path_m and np.isfinite(a.shortest_path_m)
    # the generators continue from the same state: currents and noise are the same too
    assert np.array_equal(own.current_mean, fed.current_mean)
    assert np.array_equal(own_obs, fed_obs)


PARENT_PID = os.getpid()
DRAWN_HERE: list[int] = []


def recording_draw(scenario, seeds, *options):
    """``draw_seeded_worlds``, noting the seeds that the test's own process draws."""
    DRAWN_HERE.extend(seeds if os.getpid() == PARENT_PID else [])
    return draw_seeded_worlds(scenario, seeds, *options)


def test_a_waiting_process_draws_the_tasks_no_worker_has_started(monkeypatch):
    import sim.world_prefetch as prefetching
    monkeypatch.setattr(prefetching, "draw_seeded_worlds", recording_draw)
    monkeypatch.setattr(prefetching, "SEEDS_PER_TASK", 1)
    DRAWN_HERE.clear()
    seeds = list(range(40))
    cache: dict = {}
    with WorldPrefetch("primary", seeds, workers=1) as prefetch:
        prefetch.fill(cache, seeds)
        prefetch.fill({}, seeds[-3:])  # a task drawn here still hands its maps to another cache
    assert 39 in DRAWN_HERE and 0 not in DRAWN_HERE  # from the last task back; the worker took the first
    own = USVNavBatch("primary", 1, seeds=[39], autoreset=False, with_shortest_path=True)
    own.reset(seeds=[39])
    assert np.array_equal(cache[(prefetch.scenario.source, 39)][0].circles, own.worlds.worlds[0].circles)


def test_a_prefetch_names_a_seed_it_was_not_given():
    with WorldPrefetch("primary", [0, 1], workers=1) as prefetch:
        with pytest.raises(KeyError, match="seed 5"):
            prefetch.fill({}, [5])
    with pytest.raises(ValueError, match="at least 1 worker"):
        WorldPrefetch("primary", [0], workers=0)


def test_acting_rows_keep_the_sailing_boats_and_top_up_to_the_minimum():
    done = np.zeros(40, dtype=bool)
    assert acting_rows(done) is None  # all sailing: all rows
    done[:30] = True
    rows = acting_rows(done)
    assert len(rows) == MIN_ACTING_ROWS and set(range(30, 40)) <= set(rows) and np.all(np.diff(rows) > 0)
    done[:] = True
    done[[2, 39]] = False
    assert len(acting_rows(done)) == MIN_ACTING_ROWS
    done[:5] = False
    done[5:] = True
    assert acting_rows(done[:MIN_ACTING_ROWS]) is None  # a batch this small always acts whole
    assert list(acting_rows(done, minimum=3)) == [0, 1, 2, 3, 4]


def _observations(n: int) -> tuple[np.ndarray, USVNavBatch]:
    env = USVNavBatch("medium", n, seeds=list(range(n)), autoreset=False)
    obs, _ = env.reset(seeds=list(range(n)))
    rng = np.random.default_rng(0)
    for _ in range(15):  # some steps, so that ranges and states are not those of the start
        obs, *_ = env.step(rng.integers(0, 13, n))
    return obs, env


@pytest.mark.parametrize("make", [lambda: load_q_policy(pretrained_path("uanoa")),
                                  lambda: load_q_policy(pretrained_path("dqn")),
                                  PotentialFieldPolicy, GapFollowerPolicy], ids=["uanoa", "dqn", "apf", "gap"])
def test_a_row_independent_policy_gives_a_row_the_same_bits_in_any_batch_of_16_or_more(make):
    policy = make()
    assert policy.rows_independent
    obs, _ = _observations(120)
    state = policy.initial_state(len(obs))
    for _ in range(3):  # a few decisions, so that recurrent states are not zero
        actions, state = policy.act(obs, state)
    rng = np.random.default_rng(1)
    for size in (MIN_ACTING_ROWS, MIN_ACTING_ROWS + 1, 37, 119):
        rows = np.sort(rng.choice(len(obs), size, replace=False))
        sub_actions, sub_state = policy.act(obs[rows], state[rows])
        all_actions, all_state = policy.act(obs, state)
        assert np.array_equal(sub_actions, all_actions[rows])
        assert np.array_equal(sub_state, all_state[rows])  # bit for bit, not close


def test_an_exploring_net_does_not_claim_independent_rows():
    policy = load_q_policy(pretrained_path("dqn"))
    policy.epsilon = 0.1
    assert not policy.rows_independent


def bench_eval():
    spec = importlib.util.spec_from_file_location("bench_eval", "scripts/bench_eval.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_leaving_finished_boats_out_and_drawing_maps_ahead_change_no_episode(tmp_path):
    policy = load_q_policy(pretrained_path("uanoa"))
    seeds = list(range(200, 240))  # advanced maps: boats finish at very different times
    plain, _, _ = run_episodes(bench_eval().WholeBatch(policy), "advanced", seeds)
    fast = evaluate_policy(policy, "advanced", len(seeds), seeds[0], map_workers=1)["episodes"]
    assert {r["outcome"] for r in plain} >= {"success", "collision"}
    assert json.dumps(fast) == json.dumps(plain)
    out = tmp_path / "eval.json"
    assert eval_main(["--scenario", "advanced", "--episodes", "40", "--seed", "200", "--map-workers", "2",
                      "--json", str(out)]) == 0
    assert json.dumps(json.loads(out.read_text())["episodes"]) == json.dumps(plain)


def test_uanoa_eval_rejects_a_negative_worker_count(capsys):
    with pytest.raises(SystemExit):
        eval_main(["--map-workers", "-1"])
    assert "whole number of processes" in capsys.readouterr().err


def test_the_benchmark_times_every_mode_and_finds_the_same_episodes(capsys):
    bench_eval().main(["--policy", "gap", "--scenarios", "primary", "--episodes", "30", "--workers", "1"])
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("primary")]
    assert len(rows) == 3 and all(row.endswith("yes") for row in rows)


def test_uanoa_results_evaluates_every_policy_on_shared_maps_and_says_so(tmp_path, caplog):
    import logging

    from policies.evaluate import summarise
    from policies.results import main as results_main

    out = tmp_path / "RESULTS.md"
    with caplog.at_level(logging.INFO, logger="uanoa.results"):
        assert results_main(["--episodes", "6", "--policies", "gap,random", "--map-workers", "1",
                             "--out", str(out)]) == 0
    progress = [r.getMessage() for r in caplog.records if ": success " in r.getMessage()]
    assert [m.split(":")[0] for m in progress] == [f"{s} {p}" for s in ("primary", "medium", "advanced")
                                                    for p in ("gap", "random")]
    table = json.loads((tmp_path / "results.json").read_text())
    alone = summarise(run_episodes(GapFollowerPolicy(), "medium", list(range(6)))[0])
    assert table["medium"]["gap"]["success_rate"] == alone["success_rate"]
    assert table["medium"]["gap"]["mean_distance_sailed_m"] == alone["mean_distance_sailed_m"]
    assert "| medium | gap |" in out.read_text()
