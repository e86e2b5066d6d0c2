#!/usr/bin/env python
"""How well does a net trained with ``--aux-seen-rays`` hold the chart its target describes?

The checkpoint's auxiliary head predicts, from the GRU, the proximities all round the boat of the
seen chart (or, for ``--aux-true-chart`` runs, of the whole chart; ``policies.seen_chart``). This
sails the checkpoint greedily on ``--episodes`` seeded maps of each scenario and prints the head's mean
squared error against the targets over every step, beside that of the best constant guess (each ray's
mean target over the same steps) and of the present fan alone (each ray's reading where the fan covers
it, 0 elsewhere)::

    .venv/bin/python scripts/aux_probe.py runs/aux3/final.pt --episodes 50 --seed 5000
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from policies.agents import QPolicy
from policies.checkpoint import load_checkpoint
from policies.seen_chart import SeenChart, auxiliary_ring
from sim.vector_env import USVNavBatch


def probe(policy: QPolicy, train: dict, scenario: str, seeds: list[int]) -> dict[str, float]:
    """Mean squared errors (head, constant guess, present fan) over every step of ``seeds``."""
    k = policy.net_config.aux_outputs
    env = USVNavBatch(scenario, len(seeds), seeds=seeds, autoreset=False, memory=policy.memory)
    obs, _ = env.reset(seeds=seeds)
    range_m = train.get("aux_range_m") or env.max_range_m
    true_chart = bool(train.get("aux_true_chart"))
    chart = None if true_chart else SeenChart(env.n)
    everyone = np.arange(env.n)
    state = policy.net.initial_hidden(env.n)
    active = np.ones(env.n, dtype=bool)
    bearings = np.arange(k) * 2.0 * np.pi / k
    fan = np.abs(np.angle(np.exp(1j * (bearings[:, None] - env.ray_offsets_rad[None, :])))).argmin(axis=1)
    in_fan = np.abs(np.angle(np.exp(1j * (bearings - env.ray_offsets_rad[fan])))) < 1e-6
    predicted, targets, present = [], [], []
    while active.any():
        target = auxiliary_ring(env, chart, everyone, k, range_m, true_chart)
        with torch.no_grad():
            q, aux, state = policy.net.q_and_aux(torch.as_tensor(obs)[:, None, :], state)
        ranges = env.ranges_m[:, fan]
        view = np.where(in_fan & np.isfinite(ranges) & (ranges <= range_m), 1.0 - ranges / range_m, 0.0)
        predicted.append(aux[active, 0].numpy())
        targets.append(target[active])
        present.append(view[active])
        obs, _, term, trunc, _ = env.step(q[:, 0].argmax(dim=1).numpy())
        active &= ~(term | trunc)
    predicted, targets, present = (np.concatenate(x) for x in (predicted, targets, present))
    return {"head": float(((predicted - targets) ** 2).mean()),
            "constant": float(((targets.mean(axis=0) - targets) ** 2).mean()),
            "present fan": float(((present - targets) ** 2).mean()), "steps": len(targets)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--scenarios", nargs="+", default=["primary", "medium", "advanced"])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=5000)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    policy = QPolicy.load(args.checkpoint)
    if not policy.net_config.aux_outputs:
        raise SystemExit(f"{args.checkpoint} has no auxiliary head: train with --aux-seen-rays K")
    config = load_checkpoint(args.checkpoint)["config"]
    train = config.get("train", {}) if isinstance(config, dict) else {}
    print("| scenario | steps | head MSE | constant guess MSE | present fan MSE |\n|---|---|---|---|---|")
    for scenario in args.scenarios:
        r = probe(policy, train, scenario, list(range(args.seed, args.seed + args.episodes)))
        print(f"| {scenario} | {r['steps']} | {r['head']:.4f} | {r['constant']:.4f} | {r['present fan']:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
