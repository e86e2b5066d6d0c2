"""policies.ensemble.QEnsemble: several Q-nets acting as one, each with its own recurrent state."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from policies.agents import NetConfig, QPolicy, build_net
from policies.checkpoint import CheckpointError
from policies.ensemble import QEnsemble, load_q_policy
from policies.evaluate import run_episodes
from policies.stacked import StackedQNets, stackable, traced_vote

torch.set_num_threads(1)


def _member(seed: int, cfg: NetConfig = NetConfig(prev_action=True), algo: str = "uanoa") -> QPolicy:
    torch.manual_seed(seed)
    return QPolicy(algo, build_net(algo, cfg), cfg)


def test_an_ensemble_of_one_acts_as_its_member():
    member = _member(0)
    alone, _, _ = run_episodes(member, "medium", [10, 11, 12])
    together, _, _ = run_episodes(QEnsemble([member]), "medium", [10, 11, 12])
    assert alone == together


@pytest.mark.parametrize("second, stacked", [(NetConfig(prev_action=True, dueling=True), False),
                                              (NetConfig(prev_action=True), True)])
def test_the_ensemble_takes_the_mean_q_command_and_feeds_it_to_every_members_memory(second, stacked):
    a, b = _member(1), _member(2, second)
    ensemble = QEnsemble([a, b])
    assert (ensemble.stacked is not None) == stacked  # one architecture: one batched call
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


@pytest.mark.parametrize("cfg", [NetConfig(prev_action=True), NetConfig(prev_action=False, dueling=True),
                                 NetConfig(prev_action=True, memory_sectors=8, route_hint=True),
                                 NetConfig(prev_action=True, quantiles=8)])
def test_stacked_nets_give_each_members_own_q_values_and_state(cfg):
    nets = [_member(seed, cfg).net for seed in (3, 4, 5)]
    stacked = StackedQNets(nets)
    rng = np.random.default_rng(1)
    obs = torch.as_tensor(rng.random((6, cfg.obs_size), dtype=np.float32))
    states = [torch.as_tensor(rng.random((6, n.state_size), dtype=np.float32)) for n in nets]
    q, gru_state = stacked(obs, torch.cat(states, dim=1))
    taken = torch.as_tensor(rng.integers(0, 13, 6))
    joined = stacked.with_action(gru_state, taken)
    for i, net in enumerate(nets):
        q_i, h_i = net(obs[:, None], states[i][None])
        torch.testing.assert_close(q[i], q_i[:, 0], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(joined[:, i * net.state_size:(i + 1) * net.state_size],
                                   net.with_action(h_i, taken)[0], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("cfg", [NetConfig(prev_action=True, quantiles=8), NetConfig(prev_action=False)])
def test_the_traced_vote_gives_the_eager_votes_values_at_one_boat_and_at_many(cfg):
    stacked = StackedQNets([_member(seed, cfg).net for seed in (3, 4, 5)])
    traced = traced_vote(stacked)
    rng = np.random.default_rng(2)
    for boats in (1, 7):  # traced at one boat; the batch size stays free
        obs = torch.as_tensor(rng.random((boats, cfg.obs_size), dtype=np.float32))
        state = torch.as_tensor(rng.normal(size=(boats, 3 * stacked.state_size)).astype(np.float32))
        with torch.no_grad():
            for eager, fast in zip(stacked.vote(obs, state), traced(obs, state)):
                torch.testing.assert_close(fast, eager, atol=1e-6, rtol=1e-6)


def test_one_boat_sails_the_traced_vote_as_the_batch_sails_the_eager_one():
    ensemble = QEnsemble([_member(seed, NetConfig(prev_action=True, quantiles=8)) for seed in (1, 2)])
    rng = np.random.default_rng(3)
    obs = rng.random((6, 4, 16), dtype=np.float32)  # 6 decisions of 4 boats
    batch, alone = ensemble.initial_state(4), [ensemble.initial_state(1) for _ in range(4)]
    for step in obs:
        actions, batch = ensemble.act(step, batch)
        for boat in range(4):
            action, alone[boat] = ensemble.act(step[boat:boat + 1], alone[boat])
            assert action[0] == actions[boat]
            np.testing.assert_allclose(alone[boat][0], batch[boat], atol=1e-6)
    assert ensemble._one_boat_vote is not None  # the one-boat calls ran the traced vote


def test_only_recurrent_nets_of_one_architecture_stack():
    plain = _member(0).net
    assert stackable([plain, _member(1).net])
    assert not stackable([plain])
    assert not stackable([plain, _member(1, NetConfig(prev_action=True, head_units=32)).net])
    assert not stackable([_member(0, algo="dqn").net, _member(1, algo="dqn").net])
    with pytest.raises(ValueError, match="one architecture"):
        StackedQNets([plain, _member(1, NetConfig(prev_action=False)).net])


def test_members_that_read_different_observations_are_refused():
    with pytest.raises(ValueError, match="different observations"):
        QEnsemble([_member(0), _member(1, NetConfig(prev_action=True, memory_sectors=8))])
    with pytest.raises(ValueError, match="different observations"):
        QEnsemble([_member(0), _member(1, replace(NetConfig(prev_action=True), decision_periods=2))])
    with pytest.raises(ValueError, match="at least one"):
        QEnsemble([])


def test_shipping_two_runs_ships_their_ensemble_which_every_loader_reads(tmp_path, monkeypatch, capsys):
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
                          target_sync_updates=10, checkpoint_every_s=1e9, snapshot_every_steps=320)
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

    scripted = TorchScriptPolicy.load(export_torchscript(path, tmp_path / "ens.ts"))  # stacked members
    looped = QEnsemble(policy.members)
    looped.stacked = None  # the member-by-member vote, as a reference
    mixed = QEnsemble([policy.members[0], _member(2, replace(policy.members[0].net_config, dueling=True))])
    mixed_path = mixed.save(tmp_path / "mixed.pt", [{}, {}])
    mixed_script = TorchScriptPolicy.load(export_torchscript(mixed_path, tmp_path / "mixed.ts"))  # not stackable
    rng = np.random.default_rng(0)
    pairs = [(looped, scripted), (policy, scripted), (mixed, mixed_script)]
    states = [(eager.initial_state(3), script.initial_state(3)) for eager, script in pairs]
    for _ in range(5):
        obs = rng.random((3, 16), dtype=np.float32)
        for i, (eager, script) in enumerate(pairs):
            (a_eager, s_eager), (a_script, s_script) = eager.act(obs, states[i][0]), script.act(obs, states[i][1])
            np.testing.assert_array_equal(a_eager, a_script)
            np.testing.assert_allclose(s_eager, s_script, atol=1e-5)
            states[i] = (s_eager, s_script)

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
    assert ship_main([str(runs[0]), str(odd), "--checkpoint", "final.pt", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()  # different observations: refused before anything is written
    before = {f.name: f.read_bytes() for f in dest.iterdir()}
    assert ship_main([str(runs[1]), "--out", str(dest)]) == 2  # would replace dest/uanoa.pt: needs --force
    assert "--force" in capsys.readouterr().err and {f.name: f.read_bytes() for f in dest.iterdir()} == before
    assert ship_main([str(runs[0]), "--out", str(dest), "--force"]) == 0

    # a snapshot ensemble: each run's averaged weights with its averaged snapshot after 320 boat-steps
    path = ship(runs, dest=dest, snapshot_steps=[320])
    policy = make_policy("uanoa", path)
    assert isinstance(policy, QEnsemble) and len(policy.members) == 4 and policy.stacked is not None
    snap = QPolicy.load(runs[1] / "snapshots" / "steps_00000320_ema.pt")
    assert all(torch.equal(a, b) for a, b in zip(policy.members[3].net.state_dict().values(),
                                                 snap.net.state_dict().values()))
    summaries, logs = results.shipped_training("uanoa")
    assert list(summaries) == ["uanoa 1/2", "uanoa 2/2"] and len(logs) == 2  # one row per run, not per net
    assert summaries["uanoa 1/2"]["snapshots"] == ["snapshots/steps_00000320_ema.pt"]
    one_run = ship(runs[0], dest=tmp_path / "single", snapshot_steps=[320])
    assert len(load_q_policy(one_run).members) == 2
    assert json.loads((tmp_path / "single" / "uanoa_summary.json").read_text())["run"] == "run0"
    with pytest.raises(FileNotFoundError, match="--snapshots takes boat-step counts"):
        ship(runs[0], dest=tmp_path / "none", snapshot_steps=[480])
    assert not (tmp_path / "none").exists()


def _vote_rules():
    import importlib.util
    spec = importlib.util.spec_from_file_location("vote_rules", "scripts/vote_rules.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_vote_rules_score_hand_made_quantiles():
    rules = _vote_rules()
    # two members, one boat, two commands, four quantiles each
    z = torch.tensor([[[[0.0, 1.0, 2.0, 3.0], [1.4, 1.5, 1.5, 1.6]]],
                      [[[3.0, 2.0, 1.0, 0.0], [1.2, 1.5, 1.5, 1.4]]]])
    torch.testing.assert_close(rules.score(z, "mean", 0.0), torch.tensor([[1.5, 1.45]]))
    torch.testing.assert_close(rules.score(z, "cvar", 0.5), torch.tensor([[0.5, 1.375]]))  # fears command 0's tail
    torch.testing.assert_close(rules.score(z, "upper", 0.25), torch.tensor([[3.0, 1.55]]))
    # members agree on command 0's Q (1.5, 1.5), not on command 1's (1.5, 1.4: sample std 0.1 / sqrt 2)
    torch.testing.assert_close(rules.score(z, "spread", 1.0), torch.tensor([[1.5, 1.45 - 0.1 / 2 ** 0.5]]))
    assert rules.parse_rule("cvar:0.75") == ("cvar", 0.75)
    for bad in ("cvar:0", "cvar:1.5", "upper", "spread:x", "median"):
        with pytest.raises(ValueError, match="is not a rule"):
            rules.parse_rule(bad)


def test_the_mean_rule_acts_as_the_ensembles_own_vote():
    rules = _vote_rules()
    cfg = NetConfig(prev_action=True, quantiles=8)
    ensemble = QEnsemble([_member(seed, cfg) for seed in (3, 4)])
    shipped, _, _ = run_episodes(ensemble, "medium", [10, 11])
    mean_rule, _, _ = run_episodes(rules.RuleVote(ensemble, "mean", 0.0), "medium", [10, 11])
    fearful, _, _ = run_episodes(rules.RuleVote(ensemble, "cvar", 0.25), "medium", [10, 11])
    assert mean_rule == shipped
    assert fearful != shipped  # another rule does steer otherwise
    with pytest.raises(ValueError, match="quantile head"):
        rules.RuleVote(QEnsemble([_member(seed) for seed in (3, 4)]), "mean", 0.0)
