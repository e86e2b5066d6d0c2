"""Learning machinery: targets, replay sequences, recurrent state handling, checkpoints, training."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from policies.agents import NetConfig, QPolicy, build_net, pretrained_path
from policies.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from policies.ensemble import load_q_policy
from policies.learner import burn_in_without_graph, munchausen_targets, online_q, sequence_loss, td_targets
from policies.networks import FeedForwardQNet, RecurrentQNet
from policies.replay import SequenceBatch, SequenceReplay
from policies.train import LOG_COLUMNS, TrainConfig, Trainer, resume_log, training_rollout
from policies.stacked import quiet_jit

torch.set_num_threads(1)


def test_double_dqn_target_on_hand_made_batch():
    rewards = torch.tensor([1.0, 0.5, -2.0])
    terminated = torch.tensor([0.0, 0.0, 1.0])
    q_online_next = torch.tensor([[0.0, 3.0, 1.0], [2.0, 0.0, 1.0], [5.0, 0.0, 0.0]])
    q_target_next = torch.tensor([[4.0, 1.0, 0.0], [0.0, 6.0, 3.0], [9.0, 9.0, 9.0]])
    gamma = 0.9
    y = td_targets(rewards, terminated, q_online_next, q_target_next, gamma, double=True)
    # online argmax: 1, 0, (terminal) -> target values 1.0 and 0.0
    assert torch.allclose(y, torch.tensor([1.0 + 0.9 * 1.0, 0.5 + 0.9 * 0.0, -2.0]))
    y_dqn = td_targets(rewards, terminated, q_online_next, q_target_next, gamma, double=False)
    assert torch.allclose(y_dqn, torch.tensor([1.0 + 0.9 * 4.0, 0.5 + 0.9 * 6.0, -2.0]))


def test_munchausen_target_on_hand_made_batch():
    returns = torch.tensor([1.0, 0.5])
    boot = torch.tensor([1.0, 0.0])  # the second window ended in a termination
    q_here = torch.tensor([[0.0, math.log(3.0)], [2.0, 2.0]])  # tau = 1: pi = (1/4, 3/4) and (1/2, 1/2)
    actions = torch.tensor([0, 1])
    q_next = torch.tensor([[0.0, 0.0], [7.0, -3.0]])
    y = munchausen_targets(returns, boot, q_here, actions, q_next, discount=0.81, alpha=0.5, tau=1.0)
    # bonus 0.5 * clip(ln 1/4, -1, 0) = -0.5 and 0.5 * ln 1/2; soft value of (0, 0) at tau 1 is ln 2
    expected = torch.tensor([1.0 - 0.5 + 0.81 * math.log(2.0), 0.5 + 0.5 * math.log(0.5)])
    assert torch.allclose(y, expected, atol=1e-6)


def test_munchausen_target_becomes_the_target_nets_max_as_the_temperature_vanishes():
    gen = torch.Generator().manual_seed(0)
    returns, q_here, q_next = torch.randn(6, generator=gen), torch.randn(6, 5, generator=gen), torch.randn(6, 5, generator=gen)
    greedy = q_here.argmax(dim=-1)
    y = munchausen_targets(returns, torch.ones(6), q_here, greedy, q_next, 0.9, alpha=0.9, tau=1e-4)
    dqn = td_targets(returns, torch.zeros(6), q_next, q_next, 0.9, double=False)
    assert torch.allclose(y, dqn, atol=1e-3)
    # another command: tau ln pi tends to its advantage Q(s, a) - max Q(s, .), clipped at -1 (advantage learning)
    other = (greedy + 1) % 5
    y_other = munchausen_targets(returns, torch.ones(6), q_here, other, q_next, 0.9, alpha=0.9, tau=1e-4)
    gap = (q_here.gather(-1, other[:, None]).squeeze(-1) - q_here.max(dim=-1).values).clamp(min=-1.0)
    assert (gap < 0).all() and (gap > -1).any() and (gap == -1).any()
    assert torch.allclose(y_other, dqn + 0.9 * gap, atol=1e-3)


def _fill_replay(replay: SequenceReplay, rng: np.random.Generator, steps: int) -> None:
    """Episodes of random length per lane; obs[..., 0] carries the episode id, obs[..., 1] the step."""
    lanes = replay.lanes
    ep_id = np.arange(lanes)
    ep_step = np.zeros(lanes, dtype=int)
    length = rng.integers(1, 15, lanes)
    next_id = lanes
    for _ in range(steps):
        obs = np.zeros((lanes, replay.obs.shape[2]), dtype=np.float32)
        obs[:, 0], obs[:, 1] = ep_id, ep_step
        done = ep_step + 1 >= length
        replay.add(obs, np.full((lanes, replay.hidden.shape[2]), 0.5, np.float32), np.zeros(lanes, int),
                   np.ones(lanes, np.float32), done.astype(np.float32), ep_id, ep_step)
        ep_step += 1
        for i in np.flatnonzero(done):
            ep_id[i], ep_step[i], length[i] = next_id, 0, rng.integers(1, 15)
            next_id += 1


@pytest.mark.parametrize("alpha", [0.0, 0.6])
def test_sequence_sampler_never_crosses_an_episode_boundary(alpha):
    rng = np.random.default_rng(0)
    replay = SequenceReplay(capacity_steps=50, lanes=4, obs_size=4, hidden_size=3, priority_exponent=alpha)
    _fill_replay(replay, rng, steps=130)  # wraps the circular buffer
    for _ in range(50):
        b = replay.sample(rng, batch=32, burn_in=5, learn=6, n_step=1)
        if alpha:
            replay.update_priorities(b.start, rng.uniform(0.0, 3.0, 32))
        ids = b.obs[..., 0]
        first = ids[:, 0]
        assert (b.mask[:, 0] == 1).all()
        # every stored step of a sequence belongs to the episode of its first step
        assert ((ids == first[:, None]) | (b.mask == 0)).all()
        # within a sequence the episode steps are consecutive and the mask never re-opens
        steps = b.obs[..., 1]
        valid = b.mask == 1
        assert (np.diff(valid.astype(int), axis=1) <= 0).all()
        d = np.diff(steps, axis=1)
        assert ((d == 1) | ~valid[:, 1:]).all()
        # trained steps are a subset of the stored ones and at most `learn` per sequence
        assert (b.learn <= b.mask).all() and (b.learn.sum(1) <= 6).all()


def _trained_steps_per_episode_step(align: bool, learn: int) -> np.ndarray:
    """How often each episode step (0 … 29 of 30-step episodes) lands in a training window."""
    rng = np.random.default_rng(3)
    lanes, length = 4, 30
    replay = SequenceReplay(capacity_steps=600, lanes=lanes, obs_size=4, hidden_size=3)
    for t in range(600):
        obs = np.zeros((lanes, 4), dtype=np.float32)
        obs[:, 1] = t % length
        replay.add(obs, np.zeros((lanes, 3), np.float32), np.zeros(lanes, int), np.zeros(lanes, np.float32),
                   np.full(lanes, float(t % length == length - 1), np.float32), np.full(lanes, t // length),
                   np.full(lanes, t % length))
    counts = np.zeros(length)
    for _ in range(300):
        b = replay.sample(rng, batch=64, burn_in=3, learn=learn, n_step=1, align=align)
        np.add.at(counts, b.obs[..., 1][b.learn == 1].astype(int), 1)
    return counts


def test_aligned_windows_train_the_opening_steps_of_an_episode_as_often_as_the_rest():
    learn = 6
    drawn = _trained_steps_per_episode_step(align=False, learn=learn)
    aligned = _trained_steps_per_episode_step(align=True, learn=learn)
    # uniformly drawn starts: step k of an episode is covered by min(k + 1, L) windows
    assert drawn[0] < 0.3 * drawn[10:24].mean()
    # aligned windows tile the episode: every step equally often, within sampling noise
    assert aligned.min() > 0.8 * aligned.mean() and aligned.max() < 1.2 * aligned.mean()
    b = SequenceReplay(capacity_steps=5, lanes=1, obs_size=1, hidden_size=1)
    for t in range(5):
        b.add(np.zeros((1, 1), np.float32), np.zeros((1, 1), np.float32), np.zeros(1, int), np.zeros(1, np.float32),
              np.zeros(1, np.float32), np.zeros(1, int), np.array([t]))
    starts = b.sample(np.random.default_rng(0), batch=50, burn_in=0, learn=2, n_step=1, align=True).start[:, 0]
    assert set(starts.tolist()) <= {0, 2}


@pytest.mark.parametrize("flag", [False, True])
def test_align_windows_option_reaches_the_trainers_samples(tmp_path, monkeypatch, flag):
    from policies.train import parse_args

    seen: list[np.ndarray] = []  # episode step of each sampled window's first trained step
    original = SequenceReplay.sample

    def spy(self, *args, **kwargs):
        b = original(self, *args, **kwargs)
        s, lane = b.start[:, 0], b.start[:, 1]
        seen.append(self.episode_step[s % self.capacity, lane])
        return b

    monkeypatch.setattr(SequenceReplay, "sample", spy)
    argv = ["--out", str(tmp_path), "--env-steps", "480", "--lanes", "16", "--replay-steps", "200",
            "--warmup-steps", "160", "--batch", "16", "--learn-len", "4", "--burn-in", "2"]
    cfg, out, _ = parse_args(argv + (["--align-windows"] if flag else []))
    assert cfg.align_windows is flag
    Trainer(replace(cfg, checkpoint_every_s=1e9), out).run()
    offsets = np.concatenate(seen) % 4
    assert len(offsets) > 100
    if flag:  # every window starts on the episode's tiling (the oldest stored step aside)
        assert (offsets == 0).mean() > 0.95
    else:
        assert (offsets == 0).mean() < 0.5


def test_prioritised_sampling_follows_priority_and_weights_correct_for_it():
    rng = np.random.default_rng(1)
    replay = SequenceReplay(capacity_steps=30, lanes=2, obs_size=4, hidden_size=3, priority_exponent=1.0)
    _fill_replay(replay, rng, steps=75)  # wrapped: rows hold absolute times 45..74
    b = replay.sample(rng, batch=8, burn_in=0, learn=1, n_step=1)
    assert (b.start[:, 0] >= 45).all() and (b.start[:, 0] < 74).all() and (b.weight == 1.0).all()
    # one sequence start (absolute time 60, lane 1) gets 100x the priority of every other
    everything = np.stack(np.meshgrid(np.arange(45, 75), np.arange(2), indexing="ij"), -1).reshape(-1, 2)
    replay.update_priorities(everything, np.ones(len(everything)))
    replay.update_priorities(np.array([[60, 1]]), np.array([100.0]))
    b = replay.sample(rng, batch=4000, burn_in=0, learn=1, n_step=1, beta=1.0)
    hot = (b.start[:, 0] == 60) & (b.start[:, 1] == 1)
    share = 100.0 / (100.0 + 57)  # 58 valid starts (time 74, the newest, is never a start)
    assert abs(hot.mean() - share) < 0.03
    assert (b.obs[hot, 0, 1] == replay.obs[60 % 30, 1, 1]).all()  # the drawn row is the one asked for
    # full correction: weight ∝ 1/P, normalised so that the batch's least likely start weighs 1
    assert np.allclose(b.weight[~hot], 1.0) and np.allclose(b.weight[hot], 0.01)
    # the loss weighs each sequence by its weight; the new priority lies between mean and max |TD error|
    net, tgt = RecurrentQNet(n_rays=1, hidden=3), RecurrentQNet(n_rays=1, hidden=3)  # obs: 1 ray + 3 goal entries
    small = replay.sample(rng, batch=6, burn_in=0, learn=3, n_step=1)
    small.weight[:] = 1.0
    loss_1, stats = sequence_loss(net, tgt, small, 0.9, double=True)
    small.weight[:3] = 0.0
    loss_half, _ = sequence_loss(net, tgt, small, 0.9, double=True)
    assert 0.0 < loss_half.detach().item() < loss_1.detach().item()
    assert stats["priority"].shape == (6,) and (stats["priority"] > 0).all()
    # a start overwritten since it was drawn keeps the priority of the new step
    replay.update_priorities(np.array([[10, 0]]), np.array([50.0]))
    assert replay.scaled_priority[10 % 30, 0] == 1.0


@pytest.mark.parametrize("prev_action", [True, False])
def test_online_q_without_a_graph_over_the_look_ahead_matches_one_pass(prev_action):
    """The look-ahead steps run without autograd, yet Q-values and gradients equal one pass's."""
    torch.manual_seed(0)
    net = RecurrentQNet(n_rays=2, hidden=6, head_units=8, prev_action=prev_action)
    obs, actions = torch.randn(4, 9, 5), torch.randint(0, 13, (4, 9))
    h0 = net.with_action(torch.randn(1, 4, 6 + (13 if prev_action else 0)), torch.randint(0, 13, (4,)))
    weights = torch.randn(4, 6, 13)

    def grads(q: torch.Tensor) -> list[torch.Tensor]:
        net.zero_grad()
        (q[:, :6] * weights).sum().backward()
        return [p.grad.clone() for p in net.parameters()]

    full, _ = net(obs, h0, actions)
    split, _ = online_q(net, obs, h0, actions, graph_steps=6)
    assert torch.allclose(split, full.detach(), atol=1e-6)
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(grads(split), grads(full)))
    # the previous-action input of the first look-ahead step is the command taken, not the greedy one
    if prev_action:
        greedy_state = net(obs[:, :6], h0, actions[:, :6])[1]
        wrong, _ = net(obs[:, 6:], greedy_state, actions[:, 6:])
        taken = actions[:, 5] != full[:, 5].argmax(dim=-1)
        assert taken.any() and not torch.allclose(wrong[taken, 0], full[taken, 6])


def _random_sequence_batch(net: RecurrentQNet, rng: np.random.Generator, burn_in: int, learn: int, n_step: int):
    """A batch of 16 sequences from 6 lanes of random transitions in episodes of 2–11 steps, so that
    some sequences have their whole burn-in and some start at their episode's first step."""
    lanes, obs_size = 6, 5
    replay = SequenceReplay(capacity_steps=120, lanes=lanes, obs_size=obs_size, hidden_size=net.state_size)
    ep_id, ep_step, length = np.arange(lanes), np.zeros(lanes, int), rng.integers(2, 12, lanes)
    for _ in range(150):
        done = ep_step + 1 >= length
        replay.add(rng.normal(size=(lanes, obs_size)).astype(np.float32),
                   rng.normal(size=(lanes, net.state_size)).astype(np.float32), rng.integers(0, 13, lanes),
                   rng.normal(size=lanes).astype(np.float32), (done & (rng.random(lanes) < 0.7)).astype(np.float32),
                   ep_id, ep_step)
        ep_step += 1
        ep_id = np.where(done, ep_id + lanes, ep_id)
        ep_step[done], length[done] = 0, rng.integers(2, 12, done.sum())
    batch = replay.sample(rng, 16, burn_in, learn, n_step)
    assert (batch.burn_steps == burn_in).any() and (batch.burn_steps < burn_in).any()
    return batch


@pytest.mark.parametrize("prev_action", [False, True])
def test_burn_in_without_graph_keeps_the_loss_and_stops_the_gradient_at_the_first_trained_step(prev_action):
    torch.manual_seed(0)
    online, target = (RecurrentQNet(n_rays=2, hidden=6, head_units=8, prev_action=prev_action) for _ in range(2))
    batch = _random_sequence_batch(online, np.random.default_rng(1), burn_in=4, learn=5, n_step=2)
    full, full_stats = sequence_loss(online, target, batch, 0.9, True, 2)
    cut, cut_stats = sequence_loss(online, target, batch, 0.9, True, 2, detach_burn_in=True)
    assert torch.allclose(cut, full, atol=1e-6)
    assert np.allclose(cut_stats["priority"], full_stats["priority"], atol=1e-5)
    cut_batch, _, _ = burn_in_without_graph(online, target, batch)
    assert cut_batch.learn.sum() == batch.learn.sum() and (cut_batch.learn[:, 0] == 1).all()

    # the gradient: each row alone, its burn-in run without autograd by forward and with_action, then
    # the plain loss from there on (the target a copy of the online net, so that one state serves both)
    target.load_state_dict(online.state_dict())

    def grads(loss: torch.Tensor) -> list[torch.Tensor]:
        online.zero_grad()
        loss.backward()
        return [p.grad.clone() for p in online.parameters()]

    expected = [torch.zeros_like(p) for p in online.parameters()]
    total = sequence_loss(online, target, batch, 0.9, True, 2)[1]["trained_steps"]
    for b, k in enumerate(batch.burn_steps):
        state = torch.as_tensor(batch.hidden0[b:b + 1])[None]
        if k:
            with torch.no_grad():
                _, state = online(torch.as_tensor(batch.obs[b:b + 1, :k]), state,
                                  torch.as_tensor(batch.actions[b:b + 1, :k]))
                state = online.with_action(state, torch.as_tensor(batch.actions[b:b + 1, k - 1]))
        row = replace(batch, **{name: getattr(batch, name)[b:b + 1, k:] for name in SequenceBatch.STEP_FIELDS},
                      hidden0=state[0].numpy(), weight=batch.weight[b:b + 1], burn_steps=batch.burn_steps[b:b + 1] * 0)
        loss, stats = sequence_loss(online, target, row, 0.9, True, 2)
        if row.learn.sum():
            expected = [e + g * stats["trained_steps"] / total for e, g in zip(expected, grads(loss))]
    detached = grads(sequence_loss(online, target, batch, 0.9, True, 2, detach_burn_in=True)[0])
    through = grads(sequence_loss(online, target, batch, 0.9, True, 2)[0])
    assert all(torch.allclose(d, e, atol=1e-5) for d, e in zip(detached, expected))
    assert not all(torch.allclose(t, e, atol=1e-5) for t, e in zip(through, expected))


@pytest.mark.parametrize("flag", [False, True])
def test_detach_burn_in_option_reaches_the_trainers_loss_and_is_saved(tmp_path, monkeypatch, flag):
    import policies.train as train
    seen: list[bool] = []
    original = train.sequence_loss

    def spy(*args, **kwargs):
        seen.append(kwargs["detach_burn_in"])
        return original(*args, **kwargs)

    monkeypatch.setattr(train, "sequence_loss", spy)
    argv = ["--out", str(tmp_path), "--env-steps", "320", "--lanes", "16", "--replay-steps", "200",
            "--warmup-steps", "160", "--batch", "8", "--learn-len", "4", "--burn-in", "2"]
    cfg, out, _ = train.parse_args(argv + (["--detach-burn-in"] if flag else []))
    Trainer(replace(cfg, checkpoint_every_s=1e9), out).run()
    assert seen and set(seen) == {flag}
    assert load_checkpoint(tmp_path / "final.pt")["config"]["train"]["detach_burn_in"] is flag


def test_memory_task_gru_solves_and_mlp_cannot():
    """A cue shown at the first step decides which action pays at the last: memory is required."""
    delay, lanes = 4, 16

    def train(net_cls) -> float:
        torch.manual_seed(0)
        rng = np.random.default_rng(0)
        net, tgt = net_cls(n_rays=1, n_actions=2, hidden=16, head_units=16), net_cls(n_rays=1, n_actions=2, hidden=16, head_units=16)
        tgt.load_state_dict(net.state_dict())
        opt = torch.optim.Adam(net.parameters(), lr=3e-3)
        replay = SequenceReplay(400, lanes, 4, net.initial_hidden(1).shape[-1])
        for ep in range(60):
            cue = rng.choice([-1.0, 1.0], lanes)
            for t in range(delay + 1):
                obs = np.zeros((lanes, 4), np.float32)
                obs[:, 0] = cue if t == 0 else 0.0
                obs[:, 1] = t / delay  # a clock, so the last step is recognisable
                act = rng.integers(0, 2, lanes)
                last = t == delay
                reward = np.where(last, np.where(act == (cue > 0), 1.0, -1.0), 0.0).astype(np.float32)
                replay.add(obs, np.zeros((lanes, replay.hidden.shape[2]), np.float32), act, reward,
                           np.full(lanes, float(last), np.float32), np.full(lanes, ep) * lanes + np.arange(lanes),
                           np.full(lanes, t))
        for step in range(400):
            batch = replay.sample(rng, 32, burn_in=0, learn=delay + 1, n_step=1)
            batch.hidden0[:] = 0.0
            loss, _ = sequence_loss(net, tgt, batch, 0.99, double=True)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step % 50 == 0:
                tgt.load_state_dict(net.state_dict())
        # greedy test episodes
        correct = 0
        for cue in (-1.0, 1.0) * 10:
            h = net.initial_hidden(1)
            for t in range(delay + 1):
                obs = torch.zeros(1, 1, 4)
                obs[0, 0, 0] = cue if t == 0 else 0.0
                obs[0, 0, 1] = t / delay
                with torch.no_grad():
                    q, h = net(obs, h)
            correct += int(q[0, 0].argmax().item() == (cue > 0))
        return correct / 20

    assert train(RecurrentQNet) >= 0.95
    assert train(FeedForwardQNet) <= 0.6


def test_policy_reset_state_clears_only_masked_rows():
    policy = QPolicy("uanoa", build_net("uanoa", NetConfig()), NetConfig())
    obs = np.random.default_rng(0).random((3, 16)).astype(np.float32)
    _, h = policy.act(obs, policy.initial_state(3))
    assert np.abs(h).sum(axis=1).min() > 0
    h2 = policy.reset_state(h, np.array([False, True, False]))
    assert np.all(h2[1] == 0) and np.array_equal(h2[0], h[0]) and np.array_equal(h2[2], h[2])


def test_smoke_train_resume_and_hidden_reset_at_episode_start(tmp_path):
    cfg = TrainConfig(env_steps=640, lanes=16, replay_steps=200, warmup_steps=160, batch=8,
                      target_sync_updates=10, checkpoint_every_s=1e9)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    assert trainer.updates > 0 and (tmp_path / "final.pt").exists()
    rows = (tmp_path / "train_log.csv").read_text().splitlines()
    assert len(rows) > 1 and rows[0].startswith("episode,")
    r = trainer.replay
    n = min(r.written, r.capacity)
    starts = r.episode_step[:n] == 0
    assert starts.any() and (~starts).any()
    assert np.all(r.hidden[:n][starts] == 0.0)  # every episode starts from a fresh GRU state
    assert np.abs(r.hidden[:n][~starts]).sum(axis=-1).min() > 0.0
    policy = QPolicy.load(tmp_path / "final.pt")
    assert policy.algo == "uanoa"
    # resume: a second trainer continues from last.pt
    cfg2 = TrainConfig(**{**cfg.__dict__, "env_steps": 960})
    t2 = Trainer(cfg2, tmp_path)
    t2.resume(tmp_path / "last.pt")
    assert t2.env_steps >= 640
    t2.run()
    assert t2.env_steps >= 960 and t2.updates > trainer.updates
    # the log runs on without a gap or a repeat, and the summary's success rate covers it, not the resumed part
    with open(tmp_path / "train_log.csv", newline="") as f:
        log_rows = list(csv.DictReader(f))
    assert [int(r["episode"]) for r in log_rows] == list(range(1, t2.episodes + 1))
    own = [r["outcome"] for r in log_rows if r["teacher_driven"] == "0"][-500:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["final_success_last_500"] == pytest.approx(own.count("success") / len(own))


def test_resume_log_drops_the_episodes_after_the_checkpoint_and_keeps_the_success_window(tmp_path):
    path = tmp_path / "train_log.csv"
    outcomes = ["success", "collision", "success", "timeout", "success", "success", "collision"]
    rows = [[i + 1, 64 * (i + 1), i, o, 1.0, 10, 50.0, 3.0, 2, 0.5, 0.1, int(i == 2)] for i, o in enumerate(outcomes)]
    path.write_text("\n".join(",".join(map(str, r)) for r in [LOG_COLUMNS] + rows) + "\n")
    recent = resume_log(path, 5)  # the checkpoint was saved after episode 5
    assert list(recent) == ["success", "collision", "timeout", "success"]  # episode 3 was the teacher's
    with open(path, newline="") as f:
        assert [r["episode"] for r in csv.DictReader(f)] == ["1", "2", "3", "4", "5"]
    assert list(resume_log(path, 5)) == list(recent) and not resume_log(tmp_path / "none.csv", 0)
    # a power cut in the middle of a row: the part written is dropped, not read as a short episode
    path.write_text(path.read_text() + "6,384,5,succ")
    assert list(resume_log(path, 7)) == list(recent)
    with open(path, newline="") as f:
        assert [r["episode"] for r in csv.DictReader(f)] == ["1", "2", "3", "4", "5"]


def test_learning_rate_decays_linearly_to_its_end_fraction(tmp_path):
    cfg = TrainConfig(env_steps=1000, lanes=4, replay_steps=50, lr=1e-3, lr_end_frac=0.1)
    trainer = Trainer(cfg, tmp_path)
    rates = []
    for steps in (0, 500, 1000, 2000):
        trainer.env_steps = steps
        rates.append(trainer.learning_rate())
    np.testing.assert_allclose(rates, [1e-3, 5.5e-4, 1e-4, 1e-4])
    assert Trainer(TrainConfig(env_steps=1000, lanes=4, replay_steps=50, lr_end_frac=1.0), tmp_path).learning_rate() == 3e-4


def test_checkpoint_loading_rejects_bad_files(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="is a folder; pass --checkpoint with a file in it"):
        load_checkpoint(tmp_path)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(CheckpointError, match="corrupted"):
        QPolicy.load(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": 1}, other)
    with pytest.raises(CheckpointError, match="not a UANOA checkpoint"):
        QPolicy.load(other)
    good = QPolicy("uanoa", build_net("uanoa", NetConfig()), NetConfig()).save(tmp_path / "good.pt")
    payload = torch.load(good, weights_only=False)
    payload["obs_encoding_version"] = 99
    torch.save(payload, tmp_path / "oldobs.pt")
    with pytest.raises(CheckpointError, match="observation encoding"):
        QPolicy.load(tmp_path / "oldobs.pt")
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="corrupted"):
        QPolicy.load(truncated)
    payload = torch.load(good, weights_only=False)
    payload["model"] = {"embed.0.weight": torch.zeros(2, 2)}
    torch.save(payload, tmp_path / "wrongshape.pt")
    with pytest.raises(CheckpointError, match="do not fit"):
        QPolicy.load(tmp_path / "wrongshape.pt")


def test_checkpoint_carries_config_and_encoding(tmp_path):
    path = save_checkpoint(tmp_path / "c.pt", "dqn", {"net": {"n_rays": 13, "hidden": 128, "head_units": 64},
                                                     "train": {"lr": 1e-3}}, build_net("dqn", NetConfig()).state_dict())
    payload = load_checkpoint(path)
    assert payload["algo"] == "dqn" and payload["config"]["train"]["lr"] == 1e-3
    assert payload["obs_encoding_version"] == 3  # v3: the paper's inputs, then optional memory sectors and route hint
    assert not (tmp_path / "c.pt.tmp").exists()
    json.dumps(payload["config"])  # the config is plain data


def test_n_step_returns_stop_at_termination_and_skip_cut_windows():
    from policies.learner import n_step_returns
    gamma = 0.5
    r = torch.tensor([[1.0, 2.0, 4.0, 8.0, 16.0, 32.0]])
    term = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])  # episode ends at step 2
    mask = torch.tensor([[1.0, 1.0, 1.0, 0.0, 0.0, 0.0]])  # later steps belong to the next episode
    g, boot, complete = n_step_returns(r, term, mask, gamma, n=2)
    # k=0: 1 + 0.5*2, bootstraps from step 2; k=1: 2 + 0.5*4, terminal inside; k=2: 4, terminal
    assert torch.allclose(g[0, :3], torch.tensor([2.0, 4.0, 4.0]))
    assert boot[0, :3].tolist() == [1.0, 0.0, 0.0] and complete[0, :3].tolist() == [1.0, 1.0, 1.0]
    # a window that runs past the stored episode without terminating is not trained on
    mask_cut = torch.tensor([[1.0, 1.0, 1.0, 1.0, 0.0, 0.0]])
    g, boot, complete = n_step_returns(r, torch.zeros_like(r), mask_cut, gamma, n=2)
    assert complete[0].tolist() == [1.0, 1.0, 0.0, 0.0]


def test_previous_action_input_sequence_equals_stepwise():
    """Replayed sequences (actions given) and acting step by step feed the GRU the same inputs."""
    torch.manual_seed(0)
    net = build_net("uanoa", NetConfig(prev_action=True))
    obs = torch.rand(3, 6, 16)
    actions = torch.randint(0, 13, (3, 6))
    state0 = net.initial_hidden(3)
    q_seq, _ = net(obs, state0, actions)
    state, q_steps = state0, []
    for k in range(6):
        q, state = net(obs[:, k:k + 1], state)
        state = net.with_action(state, actions[:, k])
        q_steps.append(q)
    assert torch.allclose(q_seq, torch.cat(q_steps, dim=1), atol=1e-5)
    # the input matters: other previous actions give other Q-values
    q_other, _ = net(obs, state0, (actions + 1) % 13)
    assert not torch.allclose(q_seq[:, 1:], q_other[:, 1:])
    # the state carries the greedy action when nobody overrides it
    q, state = net(obs[:, :1], state0)
    assert torch.equal(state[0, :, net.hidden:].argmax(-1), q[:, 0].argmax(-1))


@pytest.mark.parametrize("algo", ["uanoa", "dqn"])
def test_dueling_head_splits_q_into_value_and_zero_mean_advantages_and_round_trips(tmp_path, algo):
    torch.manual_seed(0)
    cfg = NetConfig(prev_action=algo == "uanoa", dueling=True)
    net = build_net(algo, cfg)
    obs = torch.rand(4, 3, 16)
    state = net.initial_hidden(4)
    actions = torch.randint(0, 13, (4, 3))
    out = net.head[-1]
    features = {}

    def keep_input(module, args, result) -> None:
        features["x"] = args[0]

    out.register_forward_hook(keep_input)
    q, _ = net(obs, state, actions)
    value = out.value(features["x"]).squeeze(-1)
    assert torch.allclose(q.mean(dim=-1), value, atol=1e-5)  # advantages average to zero
    assert not torch.allclose(q, value[..., None].expand_as(q))  # ... and still tell the actions apart
    path = QPolicy(algo, net, cfg).save(tmp_path / "d.pt")
    loaded = QPolicy.load(path)
    assert loaded.net_config.dueling
    q_loaded, _ = loaded.net(obs, state, actions)
    assert torch.allclose(q, q_loaded)


def test_train_cli_writes_tensorboard_scalars_matching_the_csv_log(tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from policies.train import main

    monkeypatch.setattr("policies.train.TENSORBOARD_LOG_EVERY_UPDATES", 5)
    argv = ["--out", str(tmp_path), "--env-steps", "960", "--lanes", "16", "--replay-steps", "200",
            "--warmup-steps", "160", "--batch", "8", "--target-sync-updates", "10", "--tensorboard"]
    assert main(argv) == 0
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"episode/return", "episode/success", "train/loss", "train/q_mean", "train/epsilon"} <= tags
    rows = (tmp_path / "train_log.csv").read_text().splitlines()[1:]
    returns = [e.value for e in events.Scalars("episode/return")]
    assert len(returns) == len(rows) > 0
    np.testing.assert_allclose(returns, [float(r.split(",")[4]) for r in rows], atol=1e-3)
    eps = [e.value for e in events.Scalars("train/epsilon")]
    assert all(np.diff(eps) <= 0) and np.isfinite([e.value for e in events.Scalars("train/loss")]).all()


def test_train_cli_without_tensorboard_package_names_the_install(tmp_path, monkeypatch, capsys):
    import builtins

    from policies.train import main

    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name.startswith("torch.utils.tensorboard") or name.startswith("tensorboard"):
            raise ImportError("No module named 'tensorboard'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    assert main(["--out", str(tmp_path), "--env-steps", "64", "--lanes", "4", "--tensorboard"]) == 2
    assert "pip install tensorboard" in capsys.readouterr().err
    assert not (tmp_path / "train_log.csv").exists()


def test_ema_weights_follow_the_online_net_by_their_decay_and_survive_a_resume(tmp_path):
    cfg = TrainConfig(env_steps=480, lanes=16, replay_steps=200, warmup_steps=160, batch=8,
                      target_sync_updates=10, checkpoint_every_s=1e9, ema_decay=0.9)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    burn, learn = cfg.burn_in, cfg.learn_len
    expected = {k: v.clone() for k, v in trainer.ema.module.state_dict().items()}
    for _ in range(3):
        trainer.update(burn, learn)
        for k, v in trainer.online.state_dict().items():
            expected[k] = 0.9 * expected[k] + 0.1 * v
    for k, v in trainer.ema.module.state_dict().items():
        torch.testing.assert_close(v, expected[k])
        assert not torch.equal(v, trainer.online.state_dict()[k])
    ema_policy = QPolicy.load(tmp_path / "final_ema.pt")
    assert ema_policy.algo == "uanoa"
    trainer.save("last.pt")
    again = Trainer(cfg, tmp_path)
    again.resume(tmp_path / "last.pt")
    for k, v in again.ema.module.state_dict().items():
        torch.testing.assert_close(v, trainer.ema.module.state_dict()[k])
    without_ema = Trainer(TrainConfig(**{**cfg.__dict__, "ema_decay": 0.0}), tmp_path).save("plain.pt")
    with pytest.raises(ValueError, match="ema-decay"):
        again.resume(without_ema)


def test_epsilon_z_greedy_holds_random_commands_and_plain_mode_is_epsilon_greedy():
    from policies.exploration import EpsilonZGreedy

    greedy = np.full(2000, 6)
    plain = EpsilonZGreedy(2000, 13, max_repeat=1)
    a = plain.select(np.random.default_rng(1), greedy, 0.3)
    rng = np.random.default_rng(1)  # the draws of the loop this replaced
    explore = rng.random(2000) < 0.3
    np.testing.assert_array_equal(a, np.where(explore, rng.integers(0, 13, 2000), greedy))
    assert np.array_equal(plain.select(np.random.default_rng(2), greedy, 0.0), greedy)

    z = EpsilonZGreedy(2000, 13, max_repeat=8)
    rng = np.random.default_rng(3)
    first = z.select(rng, greedy, 1.0)  # every lane starts an option
    durations = z.remaining + 1
    assert durations.max() == 8 and durations.min() == 1
    p = 1.0 / np.arange(1, 8) ** 2 / (np.pi ** 2 / 6)  # zeta(2) probabilities of 1..7; the rest is capped at 8
    assert abs(durations.mean() - ((np.arange(1, 8) * p).sum() + 8 * (1 - p.sum()))) < 0.15  # mean 2.23
    running = z.remaining > 0
    second = z.select(rng, greedy, 0.0)  # no new options: running ones hold, the others act greedily
    np.testing.assert_array_equal(second[running], first[running])
    assert np.all(second[~running] == 6)
    z.end_episodes(np.ones(2000, dtype=bool))
    assert np.all(z.select(rng, greedy, 0.0) == 6)
    with pytest.raises(ValueError, match="max_repeat"):
        EpsilonZGreedy(4, 13, max_repeat=0)


@pytest.mark.parametrize("option, fix", [(["--explore-repeat-max", "0"], "at least 1"),
                                         (["--ema-decay", "1.0"], "in [0, 1)"),
                                         (["--env-steps", "10"], "at least --lanes"),
                                         (["--collision-reward", "1.5"], "0 or below"),
                                         (["--goal-reward", "-1"], "0 or above"),
                                         (["--updates-per-step", "0"], "above 0"),
                                         (["--imitation-weight", "-1"], "0 or above"),
                                         (["--imitation-weight", "1", "--teacher-drive-start", "1.5"],
                                          "probability in [0, 1]"),
                                         (["--teacher-drive-end", "-0.1"], "probability in [0, 1]"),
                                         (["--aux-seen-rays", "-1"], "0 (none) or above"),
                                         (["--aux-true-chart"], "give --aux-seen-rays K too"),
                                         (["--algo", "dqn", "--aux-seen-rays", "8"], "needs --algo uanoa"),
                                         (["--decision-periods", "0"], "at least 1"),
                                         (["--teacher-aux-weight", "1", "--aux-seen-rays", "8"],
                                          "no --aux-seen-rays"),
                                         (["--quantiles", "8", "--dueling"], "a quantile head goes with"),
                                         (["--lanes", "0"], "--lanes must be at least 1"),
                                         (["--batch", "0"], "--batch must be at least 1"),
                                         (["--threads", "0"], "--threads must be at least 1"),
                                         (["--n-step", "0"], "--n-step must be at least 1"),
                                         (["--lr", "-1"], "must be above 0"),
                                         (["--gamma", "1.5"], "discount in (0, 1]"),
                                         (["--eps-start", "2"], "0 <= end <= start <= 1"),
                                         (["--eps-end", "0.5", "--eps-start", "0.1"], "0 <= end <= start <= 1"),
                                         (["--warmup-steps", "1"], "2 x --lanes"),
                                         (["--replay-steps", "10"], "at least one sequence")])
def test_train_cli_rejects_bad_options_before_creating_the_run(tmp_path, capsys, option, fix):
    from policies.train import main

    assert main(["--out", str(tmp_path / "run"), *option]) == 2
    assert fix in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_train_cli_rejects_an_out_that_is_a_file(tmp_path, capsys):
    from policies.train import main

    (tmp_path / "run").write_text("not a folder")
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(tmp_path / "run")])
    assert exit_.value.code == 2 and "is a file; name a folder" in capsys.readouterr().err


def test_collision_and_goal_reward_options_replace_only_the_presets_terminal_terms(tmp_path):
    from policies.train import parse_args, training_reward, training_rollout
    from sim.vector_env import REWARD_PRESETS

    cfg, _, _ = parse_args(["--out", str(tmp_path), "--reward", "clearance", "--collision-reward", "-7.5",
                            "--goal-reward", "4"])
    assert (cfg.collision_reward, cfg.goal_reward) == (-7.5, 4.0)
    assert training_reward(cfg) == replace(REWARD_PRESETS["clearance"], collision=-7.5, goal=4.0)
    assert training_reward(TrainConfig()) == REWARD_PRESETS["potential_clearance"]  # defaults: -2 and +2
    cfg = replace(TrainConfig(), lanes=2, collision_reward=-7.5, goal_reward=4.0)
    rollout = training_rollout(cfg, build_net("uanoa", NetConfig(prev_action=True)), np.random.default_rng(0))
    assert (rollout.env.reward_weights.collision, rollout.env.reward_weights.goal) == (-7.5, 4.0)


def test_snapshots_every_n_steps_and_selection_script_ranks_them(tmp_path, capsys):
    import importlib.util

    cfg = TrainConfig(env_steps=960, lanes=16, replay_steps=200, warmup_steps=160, batch=8, target_sync_updates=10,
                      checkpoint_every_s=1e9, ema_decay=0.9, snapshot_every_steps=320)
    Trainer(cfg, tmp_path).run()
    names = sorted(p.name for p in (tmp_path / "snapshots").glob("*.pt"))
    assert names == [f"steps_{n:08d}{s}.pt" for n in (320, 640, 960) for s in ("", "_ema")]
    assert QPolicy.load(tmp_path / "snapshots" / "steps_00000640_ema.pt").algo == "uanoa"
    spec = importlib.util.spec_from_file_location("select_snapshot", "scripts/select_snapshot.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out_json = tmp_path / "select.json"
    assert script.main([str(tmp_path), "--episodes", "2", "--scenarios", "primary", "--json", str(out_json)]) == 0
    rows = json.loads(out_json.read_text())["rows"]
    assert len(rows) == 8  # final.pt, final_ema.pt and six snapshots
    assert [r["mean"] for r in rows] == sorted((r["mean"] for r in rows), reverse=True)
    table = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    assert len(table) == 9 and table[0].startswith("| checkpoint | primary | mean")  # header, one row per checkpoint
    assert script.main([str(tmp_path / "nothing")]) == 2
    pair = [str(tmp_path / "final.pt"), str(tmp_path / "final_ema.pt")]
    assert script.main(["--ensemble", *pair, "--episodes", "2", "--scenarios", "primary", "--json", str(out_json)]) == 0
    assert [r["checkpoint"] for r in json.loads(out_json.read_text())["rows"]] == [" + ".join(pair)]


def test_ship_takes_the_ema_weights_by_default_or_a_named_snapshot(tmp_path):
    from policies.checkpoint import load_checkpoint
    from policies.ship import ship

    run = tmp_path / "run"
    cfg = TrainConfig(env_steps=640, lanes=16, replay_steps=200, warmup_steps=160, batch=8, target_sync_updates=10,
                      checkpoint_every_s=1e9, ema_decay=0.9, snapshot_every_steps=320)
    Trainer(cfg, run).run()
    shipped = load_checkpoint(ship(run, dest=tmp_path / "pretrained"))
    ema = load_checkpoint(run / "final_ema.pt")
    assert all(torch.equal(shipped["model"][k], ema["model"][k]) for k in ema["model"])
    assert "optimizer" not in shipped and "target" not in shipped  # weights only
    summary = json.loads((tmp_path / "pretrained" / "uanoa_summary.json").read_text())
    assert summary["checkpoint"] == "final_ema.pt" and summary["train_config"]["ema_decay"] == 0.9
    assert summary["episodes"] == len((tmp_path / "pretrained" / "uanoa_train_log.csv").read_text().splitlines()) - 1
    ship(run, "snapshots/steps_00000320_ema.pt", dest=tmp_path / "pretrained")
    snap = load_checkpoint(run / "snapshots" / "steps_00000320_ema.pt")
    again = load_checkpoint(tmp_path / "pretrained" / "uanoa.pt")
    assert all(torch.equal(again["model"][k], snap["model"][k]) for k in snap["model"])
    without_ema = tmp_path / "plain"
    Trainer(replace(cfg, ema_decay=0.0, snapshot_every_steps=0), without_ema).run()
    ship(without_ema, dest=tmp_path / "pretrained2")
    assert json.loads((tmp_path / "pretrained2" / "uanoa_summary.json").read_text())["checkpoint"] == "final.pt"
    # an unfinished run (no summary.json yet) leaves the shipped files as they were
    (without_ema / "summary.json").unlink()
    before = {p.name: p.read_bytes() for p in (tmp_path / "pretrained2").iterdir()}
    with pytest.raises(FileNotFoundError, match="summary.json is missing"):
        ship(without_ema, "last.pt", dest=tmp_path / "pretrained2")
    assert {p.name: p.read_bytes() for p in (tmp_path / "pretrained2").iterdir()} == before
    from policies.ship import main as ship_main
    assert ship_main([str(tmp_path / "no-such-run")]) == 2


def _favouring(action: int) -> torch.nn.Module:
    """A UANOA net whose greedy command is ``action`` whatever it sees."""
    net = build_net("uanoa", NetConfig(prev_action=True))
    with torch.no_grad():
        last = net.head[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[action] = 1.0
    return net


def test_actor_process_acts_with_the_weights_the_learner_publishes_and_reports_its_death():
    from policies.actor import ActorProcess

    cfg = TrainConfig(env_steps=10**6, lanes=4, eps_start=0.0, eps_end=0.0)
    actor = ActorProcess(cfg, _favouring(3), env_steps=0)
    try:
        first = actor.receive(block=True)
        taken, _, eps = first[0]
        assert eps == 0.0 and taken.actions.shape == (4,) and np.all(taken.actions == 3)
        actor.publish(_favouring(7))
        seen = []
        for _ in range(200):  # the actor picks the new weights up within a few steps
            seen += [t.actions for t, _, _ in actor.receive(block=True)]
            if np.all(seen[-1] == 7):
                break
        assert np.all(seen[-1] == 7)
        assert all(np.all(a == 3) or np.all(a == 7) for a in seen)
        actor.process.terminate()
        actor.process.join()
        with pytest.raises(RuntimeError, match="actor process ended"):
            for _ in range(100):  # what it queued before it died comes first
                actor.receive(block=True)
    finally:
        actor.close()


@pytest.mark.parametrize("rate", [0.5, 1.5, 2.0])
def test_a_synchronous_run_takes_its_fractional_update_rate_on_average(tmp_path, rate):
    """Until December 18, 2026 a rate above 1 lost its fraction (1.5 gave one update a step)."""
    trainer = Trainer(TrainConfig(updates_per_step=rate, seed=3), tmp_path)
    due = np.array([trainer.updates_due() for _ in range(4000)])
    assert set(due) <= {int(rate), int(rate) + 1}
    assert abs(due.mean() - rate) < 0.03  # s.e. of the mean of 4000 draws at most 0.008


def test_training_with_an_actor_process_keeps_the_replay_ratio_and_stops_the_actor(tmp_path):
    import multiprocessing

    cfg = TrainConfig(env_steps=1280, lanes=16, replay_steps=200, warmup_steps=320, batch=8, target_sync_updates=10,
                      checkpoint_every_s=1e9, updates_per_step=0.5, actor_process=True)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    warm_batches = (cfg.env_steps - cfg.warmup_steps) // cfg.lanes + 1  # from the step that filled the warm-up
    assert trainer.env_steps == cfg.env_steps
    assert trainer.updates == int(np.ceil(cfg.updates_per_step * warm_batches))
    assert not multiprocessing.active_children()  # the actor was stopped and reaped
    r = trainer.replay
    n = min(r.written, r.capacity)
    starts = r.episode_step[:n] == 0
    assert starts.any() and np.all(r.hidden[:n][starts] == 0.0)
    rows = (tmp_path / "train_log.csv").read_text().splitlines()
    assert len(rows) - 1 == trainer.episodes > 0
    assert QPolicy.load(tmp_path / "final_ema.pt").algo == "uanoa"


def test_results_markdown_only_rewrites_the_tables_from_the_saved_json(tmp_path, capsys):
    import shutil
    from pathlib import Path

    from policies.results import main as results_main, shipped_training

    out = tmp_path / "RESULTS.md"
    assert results_main(["--markdown-only", "--out", str(out)]) == 2
    assert "run uanoa-results without it first" in capsys.readouterr().err
    saved = Path(__file__).parent.parent / "docs" / "results.json"
    shutil.copyfile(saved, tmp_path / "results.json")
    table = json.loads(saved.read_text())
    assert results_main(["--markdown-only", "--out", str(out)]) == 0
    text = out.read_text()
    primary = table["primary"]["uanoa"]
    assert f"| primary | uanoa | {primary['success_rate']:.3f} | {primary['collision_rate']:.3f} |" in text
    training = text.split("## Training of the shipped checkpoints")[1]
    shipped = {**shipped_training("uanoa")[0], **shipped_training("dqn")[0]}
    assert len(shipped) >= 2
    for name, summary in shipped.items():  # a row per shipped run, from its summary
        assert f"| {name} | {summary['train_config']['seed']} | {summary['wall_s'] / 60:.1f} |" in training
    assert not (tmp_path / "figures" / "success_bars.png").exists()  # nothing was evaluated or drawn


def test_training_with_the_teacher_labels_the_replay_and_logs_which_episodes_it_steered(tmp_path):
    cfg = TrainConfig(env_steps=1280, lanes=8, replay_steps=200, warmup_steps=320, batch=8, target_sync_updates=10,
                      checkpoint_every_s=1e9, imitation_weight=1.0, teacher_drive_start=0.8, eps_decay_frac=1.0)
    trainer = Trainer(cfg, tmp_path)
    trainer.run()
    r = trainer.replay
    n = min(r.written, r.capacity)
    assert ((r.teacher_actions[:n] >= 0) & (r.teacher_actions[:n] < 13)).all()
    from policies.plots import read_train_log

    log = read_train_log(tmp_path / "train_log.csv")
    assert set(log["teacher_driven"]) == {0.0, 1.0}
    assert (log["outcome"][log["teacher_driven"] == 1] == "success").mean() > 0.5  # the teacher sails well
    stats = trainer.update(cfg.burn_in, cfg.learn_len)
    assert 0.0 <= stats["teacher_agreement"] <= 1.0 and stats["imitation_loss"] >= 0.0


def test_training_figure_and_table_tell_the_teachers_part(tmp_path):
    from pathlib import Path

    from policies.plots import own_episodes
    from policies.results import teacher_text, write_markdown

    log = {"return": np.array([1.0, 2.0, 3.0]), "teacher_driven": np.array([0.0, 1.0, 0.0])}
    np.testing.assert_array_equal(own_episodes(log)["return"], [1.0, 3.0])
    assert own_episodes({"return": np.array([1.0])})["return"].tolist() == [1.0]  # logs from before the teacher
    table = json.loads((Path(__file__).parent.parent / "docs" / "results.json").read_text())
    run = {"wall_s": 60.0, "episodes": 10, "env_steps": 640, "updates": 5}
    training = {"uanoa": {**run, "train_config": {"imitation_weight": 1.0, "teacher_drive_start": 0.5}},
                "dqn": {**run, "train_config": {"teacher_drive_start": 0.3, "teacher_drive_end": 0.1}}}
    write_markdown(table, 1000, 0, training, tmp_path / "RESULTS.md", tmp_path / "figures")
    rows = [line for line in (tmp_path / "RESULTS.md").read_text().splitlines() if line.startswith(("| uanoa | ? | 1.0", "| dqn | ? | 1.0"))]
    assert "MPC labels, DQfD margin 0.8 × 1; steers 50 % → 0 % of episodes" in rows[0]
    assert "| steers 30 % → 10 % of episodes |" in rows[1]
    assert teacher_text({}) == "none"
    from policies.results import targets_text
    assert targets_text({"algo": "uanoa", "n_step": 5}) == "double DQN, 5-step"
    assert targets_text({"algo": "dqn", "n_step": 5}) == "DQN, 5-step"
    assert targets_text({"algo": "uanoa", "n_step": 5, "quantiles": 16}) == \
        "quantile regression (16 quantiles), double-DQN selection, 5-step"
    assert targets_text({"algo": "uanoa", "munchausen_alpha": 0.9}) == "Munchausen (α 0.9, τ 0.03)"
    from policies.results import exploration_text
    assert exploration_text({"explore_repeat_max": 10, "eps_start": 1.0, "eps_end": 0.02, "eps_decay_frac": 0.15}) == \
        "ε-z-greedy, held ≤ 10 decisions; ε 1 → 0.02 over the first 15 % of boat-steps"
    assert exploration_text({"explore_repeat_max": 1}) == "ε-greedy"
    assert teacher_text({"imitation_weight": 1.0, "label_lanes": 8, "teacher_seen_only": True}) == \
        "MPC labels of 8 boats, DQfD margin 0.8 × 1; plans on the obstacles seen so far"


def test_a_net_trained_on_held_decisions_records_them_and_is_evaluated_deciding_as_seldom(tmp_path):
    """uanoa-train --decision-periods 2: the training boats hold each command two periods, the checkpoint
    says so, and uanoa-eval asks the policy once per two periods, so an episode is as long in seconds."""
    from policies.evaluate import run_episodes

    cfg = TrainConfig(env_steps=320, lanes=16, replay_steps=100, warmup_steps=160, batch=4,
                      checkpoint_every_s=1e9, decision_periods=2)
    trainer = Trainer(cfg, tmp_path)
    assert training_rollout(cfg, trainer.online, np.random.default_rng(0)).env.decision_periods == 2
    trainer.run()
    policy = QPolicy.load(tmp_path / "final.pt")
    assert policy.decision_periods == 2
    from companion.deploy.export import TorchScriptPolicy, export_torchscript
    assert TorchScriptPolicy.load(export_torchscript(tmp_path / "final.pt")).decision_periods == 2  # the field file too
    assert load_q_policy(pretrained_path("uanoa")).decision_periods == 1  # checkpoints from before the option

    calls = []

    class Counting:
        name, decision_periods = "counting", 2

        def initial_state(self, n):
            return None

        def reset_state(self, state, mask):
            return None

        def act(self, observation, state):
            calls.append(len(observation))
            return np.full(len(observation), 6), None

    records, _, _ = run_episodes(Counting(), "primary", [0, 1])
    longest = max(r["steps"] for r in records)  # periods of 0.5 s
    assert len(calls) == -(-longest // 2)


def test_training_config_rejects_a_munchausen_weight_or_temperature_out_of_range():
    from policies.train import config_problem
    assert "--munchausen-alpha" in config_problem(TrainConfig(munchausen_alpha=1.0))
    assert "--munchausen-tau" in config_problem(TrainConfig(munchausen_alpha=0.9, munchausen_tau=0.0))
    assert config_problem(TrainConfig(munchausen_alpha=0.9)) is None


def test_quantile_huber_on_hand_made_quantiles():
    from policies.learner import quantile_huber
    # two quantiles (tau 1/4, 3/4) at 0 and 3, one target sample 1: u = 1 (Huber 0.5) and -2 (Huber 1.5)
    loss = quantile_huber(torch.tensor([[0.0, 3.0]]), torch.tensor([[1.0]]))
    assert torch.allclose(loss, torch.tensor([(0.25 * 0.5 + 0.25 * 1.5) / 2]))
    # below the target the low quantile pays tau, above it the high one pays 1 - tau
    assert torch.allclose(quantile_huber(torch.tensor([[0.0, 0.0]]), torch.tensor([[0.5]])),
                          torch.tensor([(0.25 + 0.75) * 0.125 / 2]))


def test_quantile_head_learns_the_quantiles_of_a_two_valued_return():
    from policies.learner import quantile_huber
    from policies.networks import QuantileOutput
    torch.manual_seed(0)
    head = QuantileOutput(4, n_actions=1, n_quantiles=10)
    opt = torch.optim.Adam(head.parameters(), lr=0.05)
    x = torch.ones(256, 4)
    for _ in range(400):
        returns = torch.where(torch.rand(256, 1) < 0.3, -2.0, 2.0)  # a collision 3 times in 10, else the goal
        loss = quantile_huber(head.quantiles(x)[:, 0], returns).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    z = head.quantiles(x[:1])[0, 0].detach()
    # tau 0.05 … 0.25 below the mass at -2, the rest above (Huber quantiles: between the two values, |z| > kappa)
    assert (z[:3] < -1.0).all() and (z[3:] > 1.0).all() and (z.diff() > 0).all()
    assert abs(float(head(x[:1]).detach()) - 0.8) < 0.3  # the mean the policy acts on: 0.3·(-2) + 0.7·2


def test_a_quantile_net_trains_by_quantile_regression_on_replayed_sequences(tmp_path):
    cfg = TrainConfig(env_steps=640, lanes=16, replay_steps=200, warmup_steps=160, batch=8,
                      target_sync_updates=10, checkpoint_every_s=1e9, quantiles=8)
    trainer = Trainer(cfg, tmp_path)
    batch = trainer.replay
    trainer.run()
    assert trainer.updates > 0
    policy = QPolicy.load(tmp_path / "final.pt")
    assert policy.net_config.quantiles == 8 and policy.net.head[-1].n_quantiles == 8
    sample = batch.sample(np.random.default_rng(0), 8, 5, 10, cfg.n_step, 1.0)
    loss, stats = sequence_loss(policy.net, policy.net, sample, 0.99, double=True, n_step=cfg.n_step)
    assert torch.isfinite(loss) and loss > 0
    loss.backward()
    assert policy.net.head[-1].linear.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="quantile head"):
        sequence_loss(policy.net, policy.net, sample, 0.99, double=True, n_step=cfg.n_step, munchausen_alpha=0.9)


@pytest.mark.parametrize("net_class", [RecurrentQNet, FeedForwardQNet])
def test_a_bf16_embedding_changes_the_arithmetic_not_the_values(net_class):
    torch.manual_seed(0)
    net = net_class()
    obs = torch.rand(4, 6, 16)
    h0 = net.initial_hidden(4)
    actions = torch.randint(0, 13, (4, 6))
    q32, _ = net(obs, h0, actions)
    net.bf16_embedding = True
    q16, _ = net(obs, h0, actions)
    assert q16.dtype == torch.float32
    # bfloat16 keeps 8 bits of mantissa: the values move, by far less than they spread
    assert not torch.equal(q16, q32)
    assert (q16 - q32).abs().max() < 0.02 * q32.abs().max() + 1e-3


def test_training_with_a_bf16_embedding_sets_it_on_both_nets_and_saves_plain_weights(tmp_path):
    cfg = TrainConfig(env_steps=640, lanes=16, replay_steps=200, warmup_steps=160, batch=8,
                      target_sync_updates=10, checkpoint_every_s=1e9, quantiles=8, bf16_embedding=True)
    trainer = Trainer(cfg, tmp_path)
    assert trainer.online.bf16_embedding and trainer.target.bf16_embedding
    trainer.run()
    assert trainer.updates > 0
    policy = QPolicy.load(tmp_path / "final.pt")
    assert not policy.net.bf16_embedding  # a loaded net acts in float32 wherever it runs
    assert all(p.dtype == torch.float32 for p in policy.net.parameters())
    assert load_checkpoint(tmp_path / "final.pt")["config"]["train"]["bf16_embedding"] is True


@pytest.mark.parametrize("native", [True, False])
def test_train_cli_warns_that_a_bf16_embedding_is_slow_on_a_cpu_without_bf16(tmp_path, monkeypatch, caplog, native):
    from policies.train import main

    monkeypatch.setattr("policies.train.cpu_has_native_bf16", lambda: native)
    argv = ["--out", str(tmp_path), "--env-steps", "64", "--lanes", "4", "--warmup-steps", "64", "--bf16-embedding"]
    with caplog.at_level("WARNING", logger="uanoa.train"):
        assert main(argv) == 0
    warned = [r.getMessage() for r in caplog.records if "bf16-embedding" in r.getMessage()]
    assert bool(warned) is not native
    assert all("leave the option out" in w for w in warned)


def test_a_net_with_the_bf16_embedding_set_still_scripts_and_scripted_runs_float32():
    torch.manual_seed(0)
    net = RecurrentQNet(prev_action=True)
    net.bf16_embedding = True
    with quiet_jit():  # torch 2.13 warns that torch.jit is deprecated
        scripted = torch.jit.script(net)
    obs, h0 = torch.rand(2, 1, 16), net.initial_hidden(2)
    net.bf16_embedding = False
    q32, _ = net(obs, h0)
    q_scripted, _ = scripted(obs, h0)
    torch.testing.assert_close(q_scripted, q32)
