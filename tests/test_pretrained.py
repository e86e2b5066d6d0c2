"""The shipped checkpoints: they load, carry their config, and UANOA sails the primary scenario."""

from __future__ import annotations

import pytest
import torch

from policies.agents import pretrained_path
from policies.ensemble import load_q_policy
from policies.evaluate import evaluate_policy

torch.set_num_threads(1)


def test_shipped_checkpoints_load_with_their_config():
    for algo in ("uanoa", "dqn"):
        policy = load_q_policy(pretrained_path(algo))
        assert policy.algo == algo
        assert all(m.net.recurrent == (algo == "uanoa") for m in getattr(policy, "members", [policy]))


@pytest.fixture(scope="module")
def primary_100():
    # seeds 9000+ are neither the RESULTS.md seeds (0-999) nor the held-out seeds the shipped weights were
    # chosen on (5000-5999, scripts/select_snapshot.py): an independent sample
    return evaluate_policy(load_q_policy(pretrained_path("uanoa")), "primary", episodes=100, seed=9000)


def test_shipped_uanoa_sails_most_primary_episodes(primary_100):
    """Regression guard: a broken or swapped checkpoint falls far below what the shipped one does."""
    assert primary_100["success_rate"] >= 0.65, primary_100["success_rate"]


def test_shipped_uanoa_reaches_90_percent_on_100_primary_episodes(primary_100):
    """Issue 3's check of the shipped checkpoint."""
    assert primary_100["success_rate"] >= 0.90, primary_100["success_rate"]
