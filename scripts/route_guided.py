#!/usr/bin/env python
"""Is the route hint (``sim.route``) a course a trained policy can sail? Steer it at the hint, untrained.

A policy trained on the paper's inputs (by default the shipped UANOA) sails the same held-out maps
twice: once as trained, and once with the goal bearing of its observation replaced by the route hint's
bearing (the goal distance stays). Where the guided runs arrive more often, the hint leads where the
policy cannot see; where they arrive less, the hint is a course the boat cannot hold. Prints the
success and collision rates of both on every scenario::

    .venv/bin/python scripts/route_guided.py --scenarios medium advanced --episodes 200 --seed 5000
"""

from __future__ import annotations

import argparse

import numpy as np

from policies.base import Policy, observation_memory
from policies.evaluate import run_episodes
from policies.registry import make_policy
from sim.memory import MemoryConfig
from sim.route import ROUTE_FEATURES


class RouteGuided:
    """``inner`` (a policy on the paper's inputs) with its goal bearing replaced by the route hint's."""

    def __init__(self, inner: Policy) -> None:
        if observation_memory(inner) != MemoryConfig():
            raise ValueError("route guidance wraps a policy trained on the paper's inputs only (no memory, no hint)")
        self.inner = inner
        self.name = f"{getattr(inner, 'name', 'policy')}+route"
        self.memory = MemoryConfig(route=True)
        self.trained_laser = getattr(inner, "trained_laser", None)
        self.n_rays = getattr(inner, "n_rays", None)

    def initial_state(self, n: int) -> np.ndarray:
        return self.inner.initial_state(n)

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return self.inner.reset_state(state, mask)

    def act(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = np.array(np.atleast_2d(observation), copy=True)
        paper_width = obs.shape[1] - ROUTE_FEATURES
        # the goal's sin, cos (columns paper_width − 2, − 1) ← the route's sin, cos
        obs[:, paper_width - 2:paper_width] = obs[:, paper_width:paper_width + 2]
        return self.inner.act(obs[:, :paper_width], state)


def rates(policy: Policy, scenario: str, seeds: list[int]) -> tuple[float, float]:
    records, _, _ = run_episodes(policy, scenario, seeds)
    outcomes = [r["outcome"] for r in records]
    return outcomes.count("success") / len(outcomes), outcomes.count("collision") / len(outcomes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="uanoa", help="a policy name of uanoa-eval (default: the shipped UANOA)")
    ap.add_argument("--checkpoint", default=None, help="its checkpoint (default: the shipped one)")
    ap.add_argument("--scenarios", nargs="+", default=["medium", "advanced"])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=5000, help="first map seed (default: the held-out 5000)")
    args = ap.parse_args(argv)
    inner = make_policy(args.policy, args.checkpoint)
    guided = RouteGuided(inner)
    seeds = list(range(args.seed, args.seed + args.episodes))
    print(f"| scenario | {args.policy} success | collision | guided by the route hint: success | collision |")
    print("|---|---|---|---|---|")
    for scenario in args.scenarios:
        (s0, c0), (s1, c1) = rates(inner, scenario, seeds), rates(guided, scenario, seeds)
        print(f"| {scenario} | {100 * s0:.1f} % | {100 * c0:.1f} % | {100 * s1:.1f} % | {100 * c1:.1f} % |", flush=True)
    print(f"({args.episodes} maps a scenario, seeds {seeds[0]}…{seeds[-1]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
