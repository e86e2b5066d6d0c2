"""Policies by name, for every command that needs one (evaluation, SITL, the companion)."""

from __future__ import annotations

from pathlib import Path

from policies.agents import ALGOS, pretrained_path
from policies.base import POLICY_NAMES, Policy, RandomPolicy
from policies.checkpoint import CheckpointError
from policies.ensemble import load_q_policy


def make_policy(name: str, checkpoint: str | Path | None = None, seed: int = 0) -> Policy:
    """``uanoa``/``dqn`` load ``checkpoint`` (default: the shipped one); the others need none."""
    if name in ALGOS:
        path = Path(checkpoint) if checkpoint else pretrained_path(name)
        if not checkpoint and not path.exists():
            raise CheckpointError(f"no shipped {name} checkpoint at {path}; train one with "
                                  f"`uanoa-train --algo {name} --out DIR` and pass --checkpoint DIR/final.pt")
        policy = load_q_policy(path)  # one net, or an ensemble shipped as one file
        if policy.algo != name:
            raise CheckpointError(f"{path} holds a {policy.algo} policy, not {name}; pass --policy {policy.algo}")
        return policy
    if checkpoint:
        raise ValueError(f"--checkpoint applies to {ALGOS} only, not {name!r}")
    if name == "random":
        return RandomPolicy(seed)
    if name == "apf":
        from policies.classical import PotentialFieldPolicy
        return PotentialFieldPolicy()
    if name == "gap":
        from policies.classical import GapFollowerPolicy
        return GapFollowerPolicy()
    raise ValueError(f"unknown policy {name!r}; choose one of {POLICY_NAMES}")
