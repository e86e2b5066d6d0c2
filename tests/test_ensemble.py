"""policies.ensemble.QEnsemble: several Q-nets acting as one, each with its own recurrent state."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from policies.agents import NetConfig, QPolicy, build_net
from policies.checkpoint import CheckpointError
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


def test_shipping_two_runs_ships_their_ensemble_which_every_loader_reads(tmp_path, monkeypatch):
    """uanoa-ship RUN RUN: one checkpoint holding both nets, a summary and a log per run; uanoa-eval's
    loader, the TorchScript export and uanoa-results' training table all take it; a single run shipped
    after it replaces it whole."""
    import json

    from companion.deploy.export import TorchScriptPolicy, export_torchscript
    from policies import results
    from policies.registry import make_policy
    from policies.ship import main as ship_main, ship
    from policies.train import TrainConfig, Trainer

    runs = []
    for seed in (0, 1):
        cfg = TrainConfig(env_steps=640, lanes=16, replay_steps=200, warmup_steps=160, batch=8, seed=seed,
                          target_sync_updates=10, checkpoint_every_s=1e9)
        Trainer(cfg, tmp_path / f"run{seed}").run()
        runs.append(tmp_path / f"run{seed}")
    dest = tmp_path / "pretrained"
    path = ship(runs, dest=dest)
    policy = make_policy("uanoa", path)
    assert isinstance(policy, QEnsemble) and len(policy.members) == 2
    for member, run in zip(policy.members, runs):
        own = QPolicy.load(run / "final_ema.pt")
        assert all(torch.equal(a, b) for a, b in zip(member.net.state_dict().values(), own.net.state_dict().values()))
    summary = json.loads((dest / "uanoa_summary.json").read_text())
    assert [m["run"] for m in summary["members"]] == ["run0", "run1"]
    assert sorted(p.name for p in dest.glob("uanoa_train_log*.csv")) == ["uanoa_train_log_1.csv", "uanoa_train_log_2.csv"]
    with pytest.raises(CheckpointError, match="ensemble of 2 nets"):
        QPolicy.load(path)

    scripted = TorchScriptPolicy.load(export_torchscript(path, tmp_path / "ens.ts"))
    rng = np.random.default_rng(0)
    s_eager, s_script = policy.initial_state(3), scripted.initial_state(3)
    for _ in range(5):
        obs = rng.random((3, 16), dtype=np.float32)
        (a_eager, s_eager), (a_script, s_script) = policy.act(obs, s_eager), scripted.act(obs, s_script)
        np.testing.assert_array_equal(a_eager, a_script)
        np.testing.assert_allclose(s_eager, s_script, atol=1e-5)

    monkeypatch.setattr(results, "pretrained_path", lambda algo: dest / f"{algo}.pt")
    summaries, logs = results.shipped_training("uanoa")
    assert list(summaries) == ["uanoa 1/2", "uanoa 2/2"] and list(logs) == list(summaries)
    ship(runs[0], dest=dest)  # one net again: the ensemble's files go
    assert sorted(p.name for p in dest.glob("uanoa_train_log*.csv")) == ["uanoa_train_log.csv"]
    assert isinstance(make_policy("uanoa", path), QPolicy)
    assert list(results.shipped_training("uanoa")[0]) == ["uanoa"]
    odd = tmp_path / "odd"
    Trainer(TrainConfig(env_steps=640, lanes=16, replay_steps=200, warmup_steps=160, batch=8, checkpoint_every_s=1e9,
                        memory_sectors=8), odd).run()
    assert ship_main([str(runs[0]), str(odd), "--checkpoint", "final.pt"]) == 2  # different observations
