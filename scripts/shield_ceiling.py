#!/usr/bin/env python
"""How much a safety shield on the remembered returns would add to a trained policy: an upper bound.

At each decision the policy (by default the shipped UANOA) ranks the 13 rudder commands by Q. The
shield sails copies of the boat through each command held for ``--first-hold`` decisions, then hard
port, amidships or hard starboard for ``--then-hold`` (the teacher's plan set, ``policies.teacher``),
with the simulator's own dynamics (``USVNavBatch.preview``), against the points where the fan's rays
hit over the last ``--memory-steps`` decisions, each taken as a circle of ``--point-radius-m``. A
command is safe when one of its plans touches nothing; the boat takes the best-ranked safe command
(the greedy one where none is safe). Shielding a learned policy with a model of what can go wrong is
the "shielded RL" of Alshiekh et al. 2018.

It is an upper bound on what the companion could do with the same idea: the copies start from the
true pose, speed, rudder angle and current, and the points are placed from the true pose, where a
boat would have its EKF's estimates and no current. ``--true-chart`` checks the plans against the
whole chart instead, which no boat has: what a perfect map would let such a shield add. Prints success / collision / timeout with and
without the shield on the same maps::

    .venv/bin/python scripts/shield_ceiling.py --scenarios medium advanced --episodes 300 --seed 5000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from policies.agents import QPolicy
from policies.registry import make_policy
from policies.teacher import MPCTeacher
from sim.geometry import PAD_CIRCLE, PAD_SEGMENT
from sim.memory import MemoryConfig, ObstacleMemory
from sim.vector_env import USVNavBatch


def shielded_actions(q: np.ndarray, touched: np.ndarray) -> np.ndarray:
    """The best-ranked command (by Q (M, A)) with a plan that touches nothing, from ``touched`` (M, A·C)
    grouped by first command as ``MPCTeacher`` makes them; the greedy command where none is safe."""
    safe = (~touched).reshape(q.shape[0], q.shape[1], -1).any(axis=2)
    ranked = np.where(safe, q, -np.inf)
    return np.where(safe.any(axis=1), ranked.argmax(axis=1), q.argmax(axis=1))


def sail(policy: QPolicy, scenario: str, seeds: list[int], shield: MPCTeacher | None, memory_steps: int,
         point_radius_m: float, true_chart: bool = False) -> tuple[dict[str, float], float]:
    """Outcome shares of one episode per seed, and the shield's milliseconds per boat-decision."""
    n = len(seeds)
    env = USVNavBatch(scenario, n, seeds=seeds, autoreset=False)
    obs, _ = env.reset(seeds=seeds)
    points = ObstacleMemory(n, MemoryConfig(sectors=1, steps=memory_steps), env.ray_offsets_rad, env.max_range_m)
    state = policy.initial_state(n)
    done = np.zeros(n, dtype=bool)
    outcome = np.full(n, "", dtype=object)
    shield_s, decisions = 0.0, 0
    while not done.all():
        q, state_next = policy.q_values(obs, state)
        actions = q.argmax(axis=1)
        if shield is not None:
            t0 = time.perf_counter()
            live = np.flatnonzero(~done)
            points.update(live, env.ranges_m[live], env.state.eta[live, :2], env.state.eta[live, 2])
            seen = points.points_ne_m[live].reshape(len(live), -1, 2)
            circles = np.tile(PAD_CIRCLE, (len(live), seen.shape[1], 1))
            hit = ~np.isnan(seen[..., 0])
            circles[hit, :2] = seen[hit]
            circles[hit, 2] = point_radius_m
            segments = np.tile(PAD_SEGMENT, (len(live), 1, 1))
            _, touched, _ = env.preview(live, shield.plans_rad, None if true_chart else (circles, segments))
            actions[live] = shielded_actions(q[live], touched)
            # the GRU's previous-action input must see the command actually taken
            state_next = policy.net.with_action(torch.as_tensor(state_next)[None], torch.as_tensor(actions))[0].numpy()
            shield_s += time.perf_counter() - t0
            decisions += len(live)
        obs, _, term, trunc, info = env.step(np.where(done, 6, actions))
        state = state_next
        ended = (term | trunc) & ~done
        outcome[ended] = info["outcome"][ended]
        done |= term | trunc
    shares = {k: float(np.mean(outcome == k)) for k in ("success", "collision", "timeout")}
    return shares, (1e3 * shield_s / decisions if decisions else 0.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default=None, help="a UANOA or DQN checkpoint (default: the shipped UANOA)")
    ap.add_argument("--scenarios", nargs="+", default=["primary", "medium", "advanced"])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=5000, help="first map seed (default: the held-out 5000)")
    ap.add_argument("--memory-steps", type=int, default=40, help="decisions of returns the shield remembers")
    ap.add_argument("--point-radius-m", type=float, default=1.0, help="radius each remembered return stands for")
    ap.add_argument("--true-chart", action="store_true",
                    help="check the plans against the whole true chart instead (privileged: what a perfect map would add)")
    ap.add_argument("--first-hold", type=int, default=2)
    ap.add_argument("--then-hold", type=int, default=6)
    args = ap.parse_args(argv)
    policy = make_policy("uanoa", args.checkpoint)
    if not isinstance(policy, QPolicy) or policy.memory != MemoryConfig():
        raise SystemExit("the shield wraps a Q-network trained on the paper's inputs; give such a checkpoint")
    shield = MPCTeacher(args.first_hold, args.then_hold)
    assert (shield.first_action.reshape(13, -1) == np.arange(13)[:, None]).all()
    seeds = list(range(args.seed, args.seed + args.episodes))
    print("| scenario | success | collision | timeout | shielded: success | collision | timeout | shield ms |")
    print("|---|---|---|---|---|---|---|---|")
    for scenario in args.scenarios:
        plain, _ = sail(policy, scenario, seeds, None, args.memory_steps, args.point_radius_m)
        shielded, ms = sail(policy, scenario, seeds, shield, args.memory_steps, args.point_radius_m, args.true_chart)
        cells = [f"{100 * r[k]:.1f} %" for r in (plain, shielded) for k in ("success", "collision", "timeout")]
        print(f"| {scenario} | " + " | ".join(cells) + f" | {ms:.2f} |", flush=True)
    against = "the whole true chart" if args.true_chart else f"returns of the last {args.memory_steps} decisions"
    print(f"({args.episodes} maps a scenario, seeds {seeds[0]}…{seeds[-1]}; true state in the shield's copies, "
          f"plans checked against {against})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
