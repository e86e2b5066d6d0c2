#!/usr/bin/env python
"""Score an ensemble of quantile nets under other rules for choosing the command than the mean Q.

The shipped vote (``policies.ensemble.QEnsemble``) takes the command whose Q-value, averaged over the
members, is highest; a member's Q is the mean of its quantiles. A net with a quantile head (``uanoa-train
--quantiles``) also says how the return spreads, so a vote can be risk-averse or risk-seeking instead
(Dabney et al. 2018 act on such distortions of the return's quantiles in IQN). Rules, given as
``--rules`` items:

- ``mean``: the shipped vote (the members' mean Q).
- ``cvar:F``: the mean of each member's lowest fraction F of quantiles (the CVaR at F), averaged over
  the members: F < 1 fears bad outcomes.
- ``upper:F``: the mean of the highest fraction F instead: hopes for good ones.
- ``spread:B``: the members' mean Q minus B times their standard deviation (B < 0 rewards disagreement).

Every rule meets the same maps (``--episodes`` from ``--seed`` on each evaluation scenario); keep them
apart from RESULTS.md's seeds 0–999::

    python scripts/vote_rules.py policies/pretrained/uanoa.pt --rules mean cvar:0.75 cvar:0.5 spread:0.5
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from policies.checkpoint import CheckpointError
from policies.ensemble import QEnsemble, load_q_policy
from policies.evaluate import default_map_workers, evaluate_policy
from policies.results import SCENARIOS
from policies.stacked import StackedQuantileMean


def parse_rule(text: str) -> tuple[str, float]:
    """``kind:value`` (or ``mean``) → (kind, value); ValueError naming the forms that work."""
    kind, _, value = text.partition(":")
    if kind == "mean" and not value:
        return kind, 0.0
    try:
        number = float(value)
    except ValueError:
        number = float("nan")
    if kind in ("cvar", "upper") and 0.0 < number <= 1.0 or kind == "spread" and np.isfinite(number):
        return kind, number
    raise ValueError(f"{text!r} is not a rule: give mean, cvar:F or upper:F with F in (0, 1], or spread:B")


def score(z: torch.Tensor, kind: str, value: float) -> torch.Tensor:
    """Per-command scores (B, A) from the members' quantiles z (M, B, A, N)."""
    q = z.mean(dim=-1)
    if kind == "mean":
        return q.mean(dim=0)
    if kind == "spread":
        return q.mean(dim=0) - value * q.std(dim=0)
    k = max(1, round(value * z.shape[-1]))
    ordered = z.sort(dim=-1).values
    part = ordered[..., :k] if kind == "cvar" else ordered[..., -k:]
    return part.mean(dim=-1).mean(dim=0)


class RuleVote:
    """An ensemble of quantile nets acting by ``score`` of one rule; otherwise the ensemble itself."""

    def __init__(self, ensemble: QEnsemble, kind: str, value: float) -> None:
        stacked = ensemble.stacked
        if stacked is None or not isinstance(stacked.head[-1], StackedQuantileMean):
            raise ValueError("the vote rules need an ensemble of nets with a quantile head (uanoa-train --quantiles)")
        self.ensemble, self.kind, self.value = ensemble, kind, value
        for name in ("algo", "name", "net_config", "memory", "trained_laser", "n_rays", "decision_periods"):
            setattr(self, name, getattr(ensemble, name))
        self.features = torch.nn.Sequential(*stacked.head[:-1])
        self.quantile_layer = stacked.head[-1]

    def initial_state(self, n: int) -> np.ndarray:
        return self.ensemble.initial_state(n)

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return self.ensemble.reset_state(state, mask)

    def act(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        stacked = self.ensemble.stacked
        obs = torch.as_tensor(np.atleast_2d(observation), dtype=torch.float32)
        with torch.no_grad():
            gru_state = stacked.gru_step(obs, torch.as_tensor(state, dtype=torch.float32))
            layer = self.quantile_layer
            z = layer.linear(self.features(gru_state))  # the head short of its mean over the quantiles
            z = z.view(z.shape[0], z.shape[1], layer.n_actions, layer.n_quantiles)
            actions = score(z, self.kind, self.value).argmax(dim=-1)
            return actions.numpy(), stacked.with_action(gru_state, actions).numpy()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path, help="an ensemble checkpoint of quantile nets (uanoa-ship)")
    ap.add_argument("--rules", nargs="+", default=["mean", "cvar:0.75", "cvar:0.5", "spread:0.5"])
    ap.add_argument("--episodes", type=int, default=300, help="episodes per scenario (default 300)")
    ap.add_argument("--seed", type=int, default=5000, help="first seed (default 5000, apart from RESULTS.md's 0…999)")
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        rules = [parse_rule(r) for r in args.rules]
        ensemble = load_q_policy(args.checkpoint)
        if not isinstance(ensemble, QEnsemble):
            raise ValueError(f"{args.checkpoint} holds one net; the rules vote among several (uanoa-ship RUN RUN …)")
        votes = [(text, RuleVote(ensemble, *rule)) for text, rule in zip(args.rules, rules)]
    except (CheckpointError, ValueError) as exc:
        print(f"vote_rules: {exc}", file=sys.stderr)
        return 2
    print("| rule | " + " | ".join(f"{s} success / collision / timeout" for s in args.scenarios) + " | mean success |")
    print("|---" * (len(args.scenarios) + 2) + "|")
    maps: dict[str, dict] = {s: {} for s in args.scenarios}  # drawn for the first rule, kept for the others
    for text, vote in votes:
        cells, success = [], []
        for scenario in args.scenarios:
            r = evaluate_policy(vote, scenario, args.episodes, args.seed, maps[scenario],
                                map_workers=default_map_workers())
            success.append(r["success_rate"])
            cells.append(f"{r['success_rate']:.1%} / {r['collision_rate']:.1%} / {r['timeout_rate']:.1%}")
        print(f"| {text} | " + " | ".join(cells) + f" | {np.mean(success):.1%} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
