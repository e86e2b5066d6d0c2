"""The auxiliary seen-chart target of ``uanoa-train --aux-seen-rays``: stored per step, learned beside
the TD loss, and absent from acting and export."""

from __future__ import annotations

import importlib.util
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

from companion.deploy.export import export_torchscript
from policies.agents import NetConfig, QPolicy, build_net
from policies.learner import sequence_loss
from policies.replay import SequenceReplay
from policies.train import TrainConfig, Trainer

torch.set_num_threads(1)


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, f"scripts/{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _replay_with_targets(net: torch.nn.Module, rng: np.random.Generator, aux: int) -> SequenceReplay:
    lanes, steps = 4, 60
    hidden = net.initial_hidden(1).shape[-1]
    replay = SequenceReplay(steps, lanes, 16, hidden, aux_size=aux)
    for t in range(steps):
        replay.add(rng.random((lanes, 16), dtype=np.float32), np.zeros((lanes, hidden), np.float32),
                   rng.integers(0, 13, lanes), rng.random(lanes, dtype=np.float32), np.zeros(lanes, np.float32),
                   np.arange(lanes) + lanes * (t // 30), np.full(lanes, t % 30),
                   aux_targets=np.full((lanes, aux), t / steps, np.float32))
    return replay


def test_replayed_aux_targets_belong_to_the_steps_they_were_stored_with():
    rng = np.random.default_rng(0)
    net = build_net("uanoa", NetConfig(prev_action=True, aux_outputs=3))
    replay = _replay_with_targets(net, rng, 3)
    batch = replay.sample(rng, 16, 5, 10, 5)
    stored_at = np.round(batch.aux_targets[..., 0] * 60)  # the target written at step t is t / 60
    assert (batch.aux_targets[batch.mask == 0] == 0).all()
    for b in range(16):
        steps = np.flatnonzero(batch.mask[b])
        np.testing.assert_array_equal(np.diff(stored_at[b, steps]), 1)  # consecutive steps, in order


@pytest.mark.parametrize("over_look_ahead", [False, True])
def test_aux_loss_adds_its_weighted_prediction_error_and_reaches_the_gru(over_look_ahead):
    """The auxiliary term covers the steps before the n-step look-ahead (all stored steps with
    ``aux_over_look_ahead``), and the look-ahead's gradient-free pass leaves the TD gradient as it was."""
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    net = build_net("uanoa", NetConfig(prev_action=True, aux_outputs=3))
    target = build_net("uanoa", NetConfig(prev_action=True, aux_outputs=3))
    batch = _replay_with_targets(net, rng, 3).sample(rng, 8, 5, 10, 5)
    plain, _ = sequence_loss(net, target, batch, 0.99, True, 5)
    plain.backward()
    assert net.aux_head.weight.grad is None  # without a weight the head is not trained
    td_grad = [p.grad.clone() for p in net.gru.parameters()]
    net.zero_grad()
    with_aux, stats = sequence_loss(net, target, batch, 0.99, True, 5, aux_weight=2.0,
                                    aux_over_look_ahead=over_look_ahead)
    obs, h0, actions = (torch.as_tensor(x) for x in (batch.obs, batch.hidden0[None], batch.actions))
    q, predicted, _ = net.q_and_aux(obs, h0, actions)
    steps = obs.shape[1] if over_look_ahead else obs.shape[1] - 5
    mask = torch.as_tensor(batch.mask)[:, :steps]
    assert (torch.as_tensor(batch.mask)[:, steps:] > 0).any() or over_look_ahead  # some steps are left out
    aux_error = ((predicted - torch.as_tensor(batch.aux_targets)) ** 2).mean(-1)[:, :steps]
    aux_term = (aux_error * mask).sum() / mask.sum()  # by hand, with its graph for the gradient below
    by_hand = aux_term.detach()
    assert abs(stats["aux_loss"] - float(by_hand)) < 1e-6 and stats["aux_loss"] > 0
    assert abs(float((with_aux - plain).detach()) - 2.0 * float(by_hand)) < 1e-5
    with_aux.backward()
    assert net.aux_head.weight.grad.abs().sum() > 0 and net.gru.weight_hh_l0.grad.abs().sum() > 0
    # the gradient is the TD term's plus the auxiliary term's, whichever pass computed the Q-values
    net.zero_grad()
    (2.0 * aux_term).backward()
    aux_grad = [p.grad.clone() for p in net.gru.parameters()]
    net.zero_grad()
    with_aux, _ = sequence_loss(net, target, batch, 0.99, True, 5, aux_weight=2.0,
                                aux_over_look_ahead=over_look_ahead)
    with_aux.backward()
    for p, td, a in zip(net.gru.parameters(), td_grad, aux_grad):
        assert torch.allclose(p.grad, td + a, atol=1e-5)
    q_forward, _ = net(obs, h0, actions)
    assert torch.equal(q, q_forward)  # the head reads the GRU; it does not change the Q-values


def test_training_with_aux_targets_stores_the_seen_charts_ring_and_ships_a_net_that_acts_and_exports(tmp_path):
    cfg = TrainConfig(env_steps=1280, lanes=8, replay_steps=200, warmup_steps=320, batch=8, target_sync_updates=10,
                      checkpoint_every_s=1e9, aux_seen_rays=12)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    r = trainer.replay
    n = min(r.written, r.capacity)
    targets, step = r.aux_targets[:n], r.episode_step[:n]
    assert targets.shape[-1] == 12 and ((targets >= 0) & (targets <= 1)).all()
    # the ring fills as the fan shows more: later steps know of more than an episode's first
    assert (targets[step >= 20] > 0).mean() > (targets[step == 0] > 0).mean()
    policy = QPolicy.load(tmp_path / "final.pt")
    assert policy.net_config.aux_outputs == 12
    obs = torch.rand(2, 1, policy.net_config.obs_size)
    state = policy.net.initial_hidden(2)
    with torch.no_grad():
        assert torch.allclose(policy.net(obs, state)[0], trainer.online(obs, state)[0])
    assert export_torchscript(tmp_path / "final.pt", tmp_path / "final.ts").exists()
    assert trainer.update(cfg.burn_in, cfg.learn_len)["aux_loss"] >= 0.0
    probe = _script("aux_probe")
    errors = probe.probe(policy, {}, "primary", [5000, 5001])
    assert errors["steps"] > 10 and all(np.isfinite(errors[k]) and errors[k] >= 0 for k in
                                        ("head", "constant", "present fan"))
    QPolicy(policy.algo, build_net("uanoa", NetConfig()), NetConfig()).save(tmp_path / "plain.pt")
    with pytest.raises(SystemExit, match="no auxiliary head"):
        probe.main([str(tmp_path / "plain.pt")])


def test_true_chart_ring_sees_at_least_what_the_seen_ring_sees_and_more():
    from policies.rollout import Rollout
    from sim.vector_env import RewardWeights

    net = build_net("uanoa", NetConfig(prev_action=True))
    rings = []
    for true_chart in (False, True):
        rollout = Rollout("train", 16, 3, RewardWeights(), net, 1, np.random.default_rng(0), aux_rays=24,
                          aux_true_chart=true_chart)
        rings.append(np.concatenate([rollout.step(0.0)[0].aux_targets for _ in range(5)]))
    seen, whole = rings
    assert (whole >= seen - 1e-6).all()  # whatever the fan has shown lies on the true chart
    assert (whole > seen + 0.05).any()  # and the true chart holds what it has not shown


def test_teacher_aux_loss_is_the_weighted_cross_entropy_of_the_labelled_steps_and_leaves_q_to_td():
    """--teacher-aux-weight: the head's 13 logits learn the teacher's command where a step has a label;
    unlabelled steps add nothing, and the Q-values are not pushed towards the label."""
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    cfg = NetConfig(prev_action=True, aux_outputs=13)
    net, target = build_net("uanoa", cfg), build_net("uanoa", cfg)
    batch = _replay_with_targets(net, rng, 0).sample(rng, 8, 5, 10, 5)
    labels = np.where(rng.random(batch.actions.shape) < 0.5, rng.integers(0, 13, batch.actions.shape), -1)
    batch = replace(batch, teacher_actions=np.where(batch.mask > 0, labels, -1))
    plain, _ = sequence_loss(net, target, batch, 0.99, True, 5)
    with_teacher, stats = sequence_loss(net, target, batch, 0.99, True, 5, teacher_aux_weight=0.5)
    obs, h0, actions = (torch.as_tensor(x) for x in (batch.obs, batch.hidden0[None], batch.actions))
    _, logits, _ = net.q_and_aux(obs, h0, actions)
    labelled = batch.teacher_actions >= 0
    labelled[:, -5:] = False  # the look-ahead steps are not in the term
    by_hand = torch.nn.functional.cross_entropy(logits.detach()[torch.as_tensor(labelled)],
                                                torch.as_tensor(batch.teacher_actions[labelled]))
    assert labelled.sum() > 10 and abs(stats["teacher_aux_loss"] - float(by_hand)) < 1e-5
    assert abs(float((with_teacher - plain).detach()) - 0.5 * float(by_hand)) < 1e-5
    # The term's gradient reaches the GRU through the head, never the Q-head's last layer.
    net.zero_grad()
    (with_teacher - plain).backward()
    assert net.gru.weight_hh_l0.grad.abs().sum() > 0 and net.aux_head.weight.grad.abs().sum() > 0
    last_q_layer = [m for m in net.head.modules() if isinstance(m, torch.nn.Linear)][-1]
    assert last_q_layer.weight.grad is None or last_q_layer.weight.grad.abs().sum() == 0


def test_training_with_the_teacher_aux_head_labels_the_chosen_lanes_and_gives_a_plain_acting_net(tmp_path):
    cfg = TrainConfig(env_steps=960, lanes=8, replay_steps=200, warmup_steps=320, batch=8, target_sync_updates=10,
                      checkpoint_every_s=1e9, teacher_aux_weight=1.0, teacher_seen_only=True, label_lanes=2)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    r = trainer.replay
    n = min(r.written, r.capacity)
    labelled = r.teacher_actions[:n] >= 0
    assert labelled[:, :2].all() and not labelled[:, 2:].any()  # only the first two boats are labelled
    assert trainer.update(cfg.burn_in, cfg.learn_len)["teacher_aux_loss"] > 0
    policy = QPolicy.load(tmp_path / "final.pt")
    assert policy.net_config.aux_outputs == 13
    assert export_torchscript(tmp_path / "final.pt", tmp_path / "final.ts").exists()


def test_a_run_saved_before_the_look_ahead_option_resumes_only_with_the_old_rule(tmp_path, capsys):
    """config.json files written before --aux-over-look-ahead existed trained the auxiliary head over
    the look-ahead too: resuming one without the flag would change what the run learns."""
    import json

    from policies import train

    argv = ["--out", str(tmp_path), "--aux-seen-rays", "12", "--env-steps", "320", "--lanes", "16",
            "--replay-steps", "200", "--warmup-steps", "160", "--batch", "8", "--learn-len", "4", "--burn-in", "2"]
    cfg, _, _ = train.parse_args(argv)
    old = {k: v for k, v in asdict(cfg).items() if k != "aux_over_look_ahead"}
    (tmp_path / "config.json").write_text(json.dumps(old))
    assert train.main(argv) == 2
    assert "aux_over_look_ahead" in capsys.readouterr().err
    assert train.main(argv + ["--aux-over-look-ahead"]) == 0
    assert json.loads((tmp_path / "config.json").read_text())["aux_over_look_ahead"] is True
