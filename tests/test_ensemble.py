"""policies.ensemble.QEnsemble: several Q-nets acting as one, each with its own recurrent state."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from policies.agents import NetConfig, QPolicy, build_net
from policies.ensemble import QEnsemble
from policies.evaluate import run_episodes

torch.set_num_threads(1)


def _member(seed: int, cfg: NetConfig = NetConfig(prev_action=True), algo: str = "uanoa") -> QPolicy:
    torch.manual_seed(seed)
    return QPolicy(algo, build_net(algo, cfg), cfg)


def test_an_ensemble_of_one_acts_as_its_member():
    member = _member(0)
    alone, _, _ = run_episodes(member, "medium", [10, 11, 12])
    together, _, _ = run_episodes(QEnsemble([member]), "medium", [10, 11, 12])
    assert alone == together


def test_the_ensemble_takes_the_mean_q_command_and_feeds_it_to_every_members_memory():
    a, b = _member(1), _member(2, NetConfig(prev_action=True, dueling=True))
    ensemble = QEnsemble([a, b])
    rng = np.random.default_rng(0)
    state = ensemble.initial_state(5)
    sa, sb = a.initial_state(5), b.initial_state(5)
    assert state.shape == (5, sa.shape[1] + sb.shape[1])
    for _ in range(4):
        obs = rng.random((5, 16), dtype=np.float32)
        actions, state = ensemble.act(obs, state)
        qa, ha = a.q_values(obs, sa)
        qb, hb = b.q_values(obs, sb)
        np.testing.assert_array_equal(actions, ((qa + qb) / 2).argmax(axis=1))
        taken = torch.as_tensor(actions)
        sa = a.net.with_action(torch.as_tensor(ha)[None], taken)[0].numpy()
        sb = b.net.with_action(torch.as_tensor(hb)[None], taken)[0].numpy()
        np.testing.assert_allclose(state, np.concatenate([sa, sb], axis=1), atol=1e-6)
    cleared = ensemble.reset_state(state, np.array([True, False, False, False, True]))
    assert not cleared[[0, 4]].any() and np.array_equal(cleared[1:4], state[1:4])


def test_members_that_read_different_observations_are_refused():
    with pytest.raises(ValueError, match="different observations"):
        QEnsemble([_member(0), _member(1, NetConfig(prev_action=True, memory_sectors=8))])
    with pytest.raises(ValueError, match="different observations"):
        QEnsemble([_member(0), _member(1, replace(NetConfig(prev_action=True), decision_periods=2))])
    with pytest.raises(ValueError, match="at least one"):
        QEnsemble([])
