"""Several trained Q-networks acting as one policy: the command with the highest mean Q-value.

Each member keeps its own recurrent state; the policy's state is the members' states side by side
(N, Σ S_i), so ``reset_state`` clears a boat's row as for one net. After the vote every member's state
is given the command actually taken (``with_action``), as when one net is overruled by exploration.
Averaging the Q-values of independently trained nets lowers the variance of the estimate that the
greedy command rests on (as Bootstrapped DQN's heads vote at test time, Osband et al. 2016; here the
members are whole runs). The members must read the same observation: the same fan, memory, route hint
and decision period. Members of one architecture run as one batched call (``policies.stacked``), so a
decision costs little more than one net's (``scripts/bench_policy.py``).

An ensemble checkpoint (``QEnsemble.save``, ``uanoa-ship RUN RUN …``) is one checkpoint file whose
config lists the members' configs under ``policies.agents.ENSEMBLE_KEY`` and whose model is the list
of their weights; ``load_q_policy`` reads either kind.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from policies.agents import ENSEMBLE_KEY, QPolicy
from policies.base import zero_rows
from policies.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from policies.stacked import StackedQNets, stackable, traced_vote


class QEnsemble:
    """``act(observation, state)`` with the greedy command of the members' mean Q-values."""

    rows_independent = True  # greedy, row by row (policies.base)

    def __init__(self, members: list[QPolicy]) -> None:
        if not members:
            raise ValueError("an ensemble needs at least one checkpoint")
        first = members[0]
        for m in members[1:]:
            if (m.memory, m.trained_laser, m.decision_periods, m.net_config.obs_size) != \
                    (first.memory, first.trained_laser, first.decision_periods, first.net_config.obs_size):
                raise ValueError("the ensemble's checkpoints were trained on different observations (fan, memory, "
                                 "route hint or decision period): give checkpoints of one recipe")
        if len({m.algo for m in members}) > 1:
            raise ValueError("the ensemble's checkpoints hold different algorithms: give uanoa or dqn ones only")
        self.members = members
        self.algo = self.name = first.algo
        self.net_config = first.net_config
        self.memory, self.trained_laser, self.n_rays = first.memory, first.trained_laser, first.n_rays
        self.decision_periods = first.decision_periods
        self.state_sizes = [m.initial_state(1).shape[1] for m in members]
        nets = [m.net for m in members]
        self.stacked = StackedQNets(nets).eval() if stackable(nets) else None  # one batched call for all members
        self.trace_one_boat = True  # run one boat's vote traced (policies.stacked.traced_vote); False: eager
        self._one_boat_vote: torch.jit.ScriptModule | None = None  # traced on first use (warm_up)

    @classmethod
    def load(cls, paths: list[str | Path]) -> "QEnsemble":
        """The ensemble of these single-net checkpoints."""
        return cls([QPolicy.load(p) for p in paths])

    def save(self, path: str | Path, train_configs: list[dict]) -> Path:
        """One checkpoint file holding every member (with its training config, in member order)."""
        configs = [{"net": asdict(m.net_config), "train": t} for m, t in zip(self.members, train_configs, strict=True)]
        return save_checkpoint(path, self.algo, {ENSEMBLE_KEY: configs},
                               {"members": [m.net.state_dict() for m in self.members]})

    def initial_state(self, n: int) -> np.ndarray:
        return np.concatenate([m.initial_state(n) for m in self.members], axis=1)

    def reset_state(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        return zero_rows(state, mask)

    def q_values(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """Mean Q-values (N, A) and each member's next state, before the command is chosen."""
        parts = np.split(state, np.cumsum(self.state_sizes)[:-1], axis=1)
        qs, states = zip(*(m.q_values(observation, s) for m, s in zip(self.members, parts)))
        return np.mean(qs, axis=0), list(states)

    def warm_up(self) -> None:
        """Trace the one-boat vote now (a few hundredths of a second), so that it does not delay a first decision."""
        if self.stacked is not None and self.trace_one_boat and self._one_boat_vote is None:
            self._one_boat_vote = traced_vote(self.stacked)

    def act(self, observation: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.stacked is not None:
            obs = torch.as_tensor(np.atleast_2d(observation), dtype=torch.float32)
            one_boat = obs.shape[0] == 1 and self.trace_one_boat  # the companion's case, where eager
            if one_boat:                                             # PyTorch's per-operation cost dominates
                self.warm_up()
            vote = self._one_boat_vote if one_boat else self.stacked.vote
            with torch.no_grad():
                q, next_state = vote(obs, torch.as_tensor(state, dtype=torch.float32))
            return q.argmax(dim=1).numpy(), next_state.numpy()
        q, states = self.q_values(observation, state)
        actions = q.argmax(axis=1)
        taken = torch.as_tensor(actions)
        states = [m.net.with_action(torch.as_tensor(s)[None], taken)[0].numpy() for m, s in zip(self.members, states)]
        return actions, np.concatenate(states, axis=1)


def load_q_policy(path: str | Path) -> QPolicy | QEnsemble:
    """The learned policy in a checkpoint: one net (``QPolicy``) or an ensemble file (``QEnsemble``)."""
    payload = load_checkpoint(path)
    config = payload["config"]
    if not (isinstance(config, dict) and ENSEMBLE_KEY in config):
        return QPolicy.from_payload(payload, path)
    configs, states = config[ENSEMBLE_KEY], payload["model"].get("members") if isinstance(payload["model"], dict) else None
    if not isinstance(configs, list) or not isinstance(states, list) or len(configs) != len(states) or not configs:
        raise CheckpointError(f"{path}: its ensemble's configs and weights do not pair up; it is damaged, ship it again")
    members = [QPolicy.from_payload({**payload, "config": c, "model": m}, f"{path} (member {i + 1})")
               for i, (c, m) in enumerate(zip(configs, states))]
    try:
        return QEnsemble(members)
    except ValueError as exc:
        raise CheckpointError(f"{path}: {exc}") from exc
