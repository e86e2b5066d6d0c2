#!/usr/bin/env python
"""Wall time of ``uanoa-eval``'s episodes, the plain way and the fast ways, on the same seeds.

For each scenario it times ``policies.evaluate.evaluate_policy`` on ``--episodes`` seeded episodes of
a policy (default: the shipped UANOA):

* ``whole batch, maps here``: every boat of a chunk in every call to the policy, the maps drawn in this
  process (the evaluator before the two speed-ups; the batched env leaves finished boats unsailed in
  every mode, ``sim.vector_env.USVNavBatch``);
* ``sailing boats, maps here``: finished boats left out of a row-independent policy's batch;
* ``sailing boats, W map workers``: also W worker processes drawing the maps (``--map-workers``).

It prints the seconds of each and whether every episode record is the same as the plain run's (it
must be: the speed-ups change no episode). The modes run one after another in one process, so they
meet the same machine; repeat the script and quote medians.

    .venv/bin/python scripts/bench_eval.py [--scenarios primary medium advanced] [--episodes 1000] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch

from policies.evaluate import evaluate_policy
from policies.registry import POLICY_NAMES, make_policy


class WholeBatch:
    """A policy with its ``rows_independent`` flag hidden: every call gets every boat."""

    def __init__(self, policy) -> None:
        self.policy, self.name = policy, policy.name

    def initial_state(self, n):
        return self.policy.initial_state(n)

    def reset_state(self, state, mask):
        return self.policy.reset_state(state, mask)

    def act(self, observation, state):
        return self.policy.act(observation, state)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", choices=POLICY_NAMES, default="uanoa")
    ap.add_argument("--scenarios", nargs="+", default=["primary", "medium", "advanced"])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="map-worker counts to time")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    policy = make_policy(args.policy, None, args.seed)
    modes = [("whole batch, maps here", WholeBatch(policy), 0), ("sailing boats, maps here", policy, 0)]
    modes += [(f"sailing boats, {w} map worker{'s' if w > 1 else ''}", policy, w) for w in args.workers]
    print(f"{args.policy}, {args.episodes} episodes from seed {args.seed}; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}, CPU capability {torch.backends.cpu.get_cpu_capability()}")
    print(f"{'scenario':10s} {'mode':32s} {'wall s':>7s} {'success':>8s}  same episodes")
    for scenario in args.scenarios:
        plain = None
        for label, acting, workers in modes:
            t0 = time.perf_counter()
            result = evaluate_policy(acting, scenario, args.episodes, args.seed, map_workers=workers)
            wall_s = time.perf_counter() - t0
            records = json.dumps(result["episodes"])
            plain = plain or records
            print(f"{scenario:10s} {label:32s} {wall_s:7.1f} {100 * result['success_rate']:7.1f} %  "
                  f"{'yes' if records == plain else 'NO'}", flush=True)


if __name__ == "__main__":
    main()
