"""``uanoa-eval``: run a policy on seeded episodes of a scenario, batched, and report the paper's metrics.

Episode i of a run with ``--seed S`` is the map and noise of seed S + i, so every policy meets the
same 1000 maps. Metrics (JSON keys): ``success_rate``, ``collision_rate``, ``timeout_rate``,
``mean_distance_sailed_m``, ``mean_closest_distance_to_goal_m``, ``rudder_switch_rate`` (rudder
command changes per decision), ``path_efficiency`` (shortest collision-free path over the length
sailed, mean over successes), ``episodes`` (one record per episode).

Two things keep it fast without changing an episode: worker processes draw the maps while the boats
sail (``--map-workers``, ``sim.world_prefetch``), and a policy whose rows are independent
(``policies.base``) acts on the boats still sailing only, not on every boat of the chunk.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import time
from typing import Iterator

import numpy as np
import torch

from policies.base import Policy, decision_periods, laser_mismatch, observation_memory
from policies.checkpoint import CheckpointError
from policies.registry import POLICY_NAMES, make_policy
from sim.atomic_file import write_text_atomic
from sim.cli_paths import output_file
from sim.contact import OBSTACLE_KINDS, contact_of, is_abaft_beam
from sim.scenario import ScenarioError, load_scenario
from sim.vector_env import USVNavBatch
from sim.world_prefetch import WorldPrefetch

log = logging.getLogger("uanoa.eval")
CHUNK = 250


def contact_fields(env: USVNavBatch, boat: int) -> dict:
    """The record fields of a collision of boat ``boat``: the obstacle kind touched and its bearing off
    the bow (deg), as ``sim.contact.contact_of`` finds them."""
    contact = contact_of(env.worlds.worlds[boat], env.state.eta[boat], env.params.length_m, env.params.beam_m)
    return {"contact_obstacle": contact.kind, "contact_bearing_deg": round(contact.bearing_deg, 1)}


HOLD_ACTION = 6
"""Rudder amidships (``sim.vector_env.RUDDER_ACTIONS_DEG``), the command a finished boat is given."""
MIN_ACTING_ROWS = 16
"""Fewest rows a row-independent policy acts on in one call. With 1 to 3 rows the CPU's matrix kernels
take another path and the shipped nets' Q-values move in their 7th digit (measured on an AVX2 host;
tests/test_evaluate_speed.py checks that 16 rows and more give every row the same bits as the whole
batch), which would make an episode's outcome depend on how many boats still sail beside it."""


def acting_rows(done: np.ndarray, minimum: int = MIN_ACTING_ROWS) -> np.ndarray | None:
    """The rows to act on while some boats have finished: those still sailing, topped up with the first
    finished ones to ``minimum`` rows; None (act on all) where that would be every row."""
    sailing = np.flatnonzero(~done)
    if len(sailing) == len(done) or len(done) <= minimum:
        return None
    if len(sailing) < minimum:
        sailing = np.sort(np.concatenate([sailing, np.flatnonzero(done)[: minimum - len(sailing)]]))
    return sailing


def run_episodes(policy: Policy, scenario: str, seeds: list[int], world_cache: dict | None = None,
                 keep_tracks: int = 0, noise_salt: int | None = None) -> tuple[list[dict], list[np.ndarray], list]:
    """One episode per seed, all boats stepped together. Returns per-episode records, the first
    ``keep_tracks`` trajectories (T, 3) and their worlds. ``noise_salt``: ``USVNavBatch``'s (the same
    maps with the noise drawn anew)."""
    env = USVNavBatch(scenario, len(seeds), seeds=seeds, autoreset=False, with_shortest_path=True,
                      world_cache=world_cache, memory=observation_memory(policy), noise_salt=noise_salt,
                      decision_periods=decision_periods(policy))
    obs, _ = env.reset(seeds=seeds)
    state = policy.initial_state(len(seeds))
    done = np.zeros(len(seeds), dtype=bool)
    records: list[dict | None] = [None] * len(seeds)
    tracks = [[env.state.eta[i].copy()] for i in range(min(keep_tracks, len(seeds)))]
    row_wise = getattr(policy, "rows_independent", False)
    while not done.all():
        rows = acting_rows(done) if row_wise else None
        if rows is None:
            actions, state = policy.act(obs, state)
        else:  # the finished boats' commands are thrown away below: leave most of them out
            sub_actions, state[rows] = policy.act(obs[rows], state[rows])
            actions = np.full(len(seeds), HOLD_ACTION)
            actions[rows] = sub_actions
        actions = np.where(done, HOLD_ACTION, actions)
        obs, _, term, trunc, info = env.step(actions)
        for i in range(len(tracks)):
            if not done[i]:
                tracks[i].append(env.state.eta[i].copy())
        for i in np.flatnonzero((term | trunc) & ~done):
            records[i] = {
                "seed": int(seeds[i]), "outcome": info["outcome"][i], "steps": int(info["steps"][i]),
                "distance_sailed_m": float(info["distance_sailed_m"][i]),
                "closest_distance_to_goal_m": float(info["closest_distance_to_goal_m"][i]),
                "rudder_switches": int(info["rudder_switches"][i]),
                "shortest_path_m": float(info["shortest_path_m"][i]),
            }
            if info["outcome"][i] == "collision":
                records[i].update(contact_fields(env, i))
        done |= term | trunc
    return records, [np.array(t) for t in tracks], env.worlds.worlds[: len(tracks)]


def outcome_rates(records: list[dict]) -> dict:
    """Success, collision and timeout rates of episode records, and, where every collision names the
    obstacle it touched (``uanoa-sitl``'s records do not), the collision rate per obstacle kind and
    the share of collisions touched abaft the beam."""
    n = len(records)
    outcomes = [r["outcome"] for r in records]
    out = {f"{o}_rate": outcomes.count(o) / n for o in ("success", "collision", "timeout")}
    hits = [r for r in records if r["outcome"] == "collision"]
    if all("contact_obstacle" in r for r in hits):
        out["collision_rate_by_obstacle"] = {k: sum(r["contact_obstacle"] == k for r in hits) / n
                                             for k in OBSTACLE_KINDS}
        out["collisions_abaft_beam"] = (float(np.mean([is_abaft_beam(r["contact_bearing_deg"]) for r in hits]))
                                        if hits else float("nan"))
    return out


def summarise(records: list[dict]) -> dict:
    """The metrics of a list of episode records (see module docstring)."""
    succ = [r for r in records if r["outcome"] == "success"]
    eff = [r["shortest_path_m"] / r["distance_sailed_m"] for r in succ
           if np.isfinite(r["shortest_path_m"]) and r["distance_sailed_m"] > 0]
    rates = outcome_rates(records)
    by_obstacle = {k: rates.pop(k) for k in ("collision_rate_by_obstacle", "collisions_abaft_beam") if k in rates}
    return {
        **rates,
        "mean_distance_sailed_m": float(np.mean([r["distance_sailed_m"] for r in records])),
        "mean_closest_distance_to_goal_m": float(np.mean([r["closest_distance_to_goal_m"] for r in records])),
        "rudder_switch_rate": float(np.mean([r["rudder_switches"] / max(1, r["steps"]) for r in records])),
        "path_efficiency": float(np.mean(eff)) if eff else float("nan"),
        "n_episodes": len(records),
        **by_obstacle,
    }


def seed_chunks(episodes: int, seed: int) -> list[list[int]]:
    """The seeds seed … seed+episodes−1 in the chunks of ``CHUNK`` boats that sail together."""
    return [list(range(seed + start, seed + min(episodes, start + CHUNK))) for start in range(0, episodes, CHUNK)]


def evaluate_policy(policy: Policy, scenario: str, episodes: int, seed: int = 0,
                    world_cache: dict | None = None, noise_salt: int | None = None, map_workers: int = 0) -> dict:
    """Metrics over ``episodes`` seeded episodes (seeds seed … seed+episodes−1), in chunks of boats.

    With ``map_workers`` > 0 that many processes draw the maps ahead of the boats (``WorldPrefetch``):
    the same episodes, in less time where a core is free."""
    chunks = seed_chunks(episodes, seed)
    cache = {} if world_cache is None and map_workers > 0 else world_cache  # ours: a chunk's maps go once sailed
    records: list[dict] = []
    with prefetch_maps(scenario, chunks, cache, map_workers) as prefetch:
        for seeds in chunks:
            if prefetch is not None:
                prefetch.fill(cache, seeds)
            records += run_episodes(policy, scenario, seeds, cache, noise_salt=noise_salt)[0]
            if world_cache is None and cache is not None:
                cache.clear()
    return {**summarise(records), "episodes": records}


@contextlib.contextmanager
def prefetch_maps(scenario: str, chunks: list[list[int]], cache: dict | None,
                  workers: int) -> Iterator[WorldPrefetch | None]:
    """A ``WorldPrefetch`` of the chunks' seeds whose maps ``cache`` lacks, or None with no workers or none lacking."""
    if workers < 1 or cache is None:
        yield None
        return
    source = load_scenario(scenario).source
    missing = [s for seeds in chunks for s in seeds if (source, s) not in cache]
    if not missing:
        yield None
        return
    with WorldPrefetch(scenario, missing, workers) as prefetch:
        yield prefetch


def default_map_workers() -> int:
    """Map-drawing processes beside the one that sails the boats: the CPUs less one, at most 4."""
    return min(4, max(0, (os.cpu_count() or 1) - 1))


def add_map_workers_argument(ap: argparse.ArgumentParser) -> None:
    """The ``--map-workers`` option of the commands that evaluate (``evaluate_policy``'s ``map_workers``)."""
    def count(text: str) -> int:
        if not text.isdigit():
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of processes (0 or more)")
        return int(text)
    ap.add_argument("--map-workers", type=count, default=default_map_workers(),
                    help="processes that draw the maps while the boats sail; 0 draws them in this one. The "
                         "episodes are the same either way (default: the CPUs less one, at most 4: "
                         f"{default_map_workers()} here)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="uanoa-eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", choices=POLICY_NAMES, default="uanoa", help="(default: uanoa)")
    ap.add_argument("--checkpoint", help="checkpoint for uanoa/dqn (default: policies/pretrained/ALGO.pt)")
    ap.add_argument("--scenario", default="primary", help="scenario name or .toml path (default: primary)")
    ap.add_argument("--episodes", type=int, default=1000, help="(default: 1000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the first episode (default: 0)")
    ap.add_argument("--json", type=output_file(), help="write the metrics and per-episode records here")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    add_map_workers_argument(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if args.seed < 0:
        ap.error("--seed must be 0 or more")
    if args.threads < 1:
        ap.error("--threads must be at least 1")
    torch.set_num_threads(args.threads)
    try:
        scenario = load_scenario(args.scenario)
        policy = make_policy(args.policy, args.checkpoint, args.seed)
        warning = laser_mismatch(policy, scenario.sensors)
    except (ScenarioError, CheckpointError, ValueError, OSError) as exc:
        print(f"uanoa-eval: {exc}", file=sys.stderr)
        return 2
    if warning:
        print(f"uanoa-eval: warning: {warning}", file=sys.stderr)
    t0 = time.time()
    result = evaluate_policy(policy, args.scenario, args.episodes, args.seed, map_workers=args.map_workers)
    result = {"policy": args.policy, "scenario": args.scenario, "seed": args.seed,
              "wall_s": round(time.time() - t0, 2), **result}
    short = {k: v for k, v in result.items() if k != "episodes"}
    print(json.dumps(short, indent=2))
    if args.json:
        write_text_atomic(args.json, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
