"""The shipped checkpoints: they load, carry their config, and UANOA sails the primary scenario."""

from __future__ import annotations

import pytest
import torch

from policies.agents import QPolicy, pretrained_path
from policies.evaluate import evaluate_policy

torch.set_num_threads(1)


def test_shipped_checkpoints_load_with_their_config():
    for algo in ("uanoa", "dqn"):
        policy = QPolicy.load(pretrained_path(algo))
        assert policy.algo == algo
        assert policy.net.recurrent == (algo == "uanoa")


@pytest.fixture(scope="module")
def primary_100():
    # seeds 5000+ are not the RESULTS.md seeds (0-999): a second, independent sample
    return evaluate_policy(QPolicy.load(pretrained_path("uanoa")), "primary", episodes=100, seed=5000)


def test_shipped_uanoa_sails_most_primary_episodes(primary_100):
    """Regression guard: a broken or swapped checkpoint falls far below what the shipped one does."""
    assert primary_100["success_rate"] >= 0.65, primary_100["success_rate"]


@pytest.mark.xfail(strict=True, reason="issue 3 target not reached yet: the shipped checkpoint sails 86 of "
                                       "these 100 primary episodes (91.1 % of the 1000 in docs/RESULTS.md); "
                                       "strict, so reaching 90 % makes this fail until the marker is removed")
def test_shipped_uanoa_reaches_90_percent_on_100_primary_episodes(primary_100):
    assert primary_100["success_rate"] >= 0.90, primary_100["success_rate"]
