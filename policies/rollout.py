"""Batched rollout for training: the boats, the acting net, exploration and episode bookkeeping.

One ``Rollout.step`` is one decision of every boat: the net picks greedy commands, exploration may
override them, the batch of boats sails one decision period, and the step comes back as the
``Transitions`` that the replay stores plus an ``Episode`` record for every boat that finished
(boats restart on a new map by themselves). The same class steps the boats inside the learner's
process (``uanoa-train``) and in the actor process of ``--actor-process`` (``policies.actor``).

With a ``teacher`` (``policies.teacher.MPCTeacher``), an episode is steered by the teacher instead of
the net with probability ``teacher_drive`` (drawn when it starts), so that the replay holds
demonstrations beside the net's own episodes (R2D3, Paine et al. 2019; DAgger's mixture, Ross et al.
2011). The first ``label_lanes`` boats have every step labelled with the command the teacher would
give there, for the imitation term of DQfD (Hester et al. 2018); the others carry a label only where
the teacher steers. With ``seen_only`` the teacher plans on the obstacles each boat's fan has shown
in its present episode (``policies.seen_chart.SeenChart``), so that its labels rest on what the net can
have seen.

With ``aux_rays`` K > 0 every step also carries the auxiliary target of ``uanoa-train --aux-seen-rays``:
the proximities of that seen chart along K rays all round the boat (``SeenChart.depth``), out to
``aux_range_m`` (the laser's range by default), for the learner to predict from the GRU's state
(``policies.learner``); with ``aux_true_chart`` the proximities of the whole true chart instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from policies.base import N_ACTIONS
from policies.exploration import EpsilonZGreedy
from policies.seen_chart import SeenChart, auxiliary_ring
from policies.teacher import MPCTeacher
from sim.memory import MemoryConfig
from sim.vector_env import RewardWeights, USVNavBatch


@dataclass(frozen=True)
class Transitions:
    """One time step of every lane, as ``SequenceReplay.add`` takes it (arrays owned by this record)."""

    obs: np.ndarray  # (L, O) observation before acting
    hidden: np.ndarray  # (L, H) recurrent state before acting
    actions: np.ndarray  # (L,) command taken
    rewards: np.ndarray  # (L,)
    terminated: np.ndarray  # (L,) float32: goal or collision
    episode_id: np.ndarray  # (L,)
    episode_step: np.ndarray  # (L,) step index inside the episode
    teacher_actions: np.ndarray  # (L,) the teacher's command in this state, −1 without a teacher
    aux_targets: np.ndarray  # (L, K) the seen chart's all-round proximities in this state (K = 0: none)


@dataclass(frozen=True)
class Episode:
    """One finished episode, for the training log."""

    outcome: str  # "success", "collision" or "timeout"
    episode_return: float
    steps: int
    distance_sailed_m: float
    closest_distance_to_goal_m: float
    rudder_switches: int
    teacher_driven: bool = False  # the teacher steered this episode


def lane_seeds(seed: int, lanes: int) -> list[int]:
    """The map seeds of a run's first episodes, one per lane."""
    return [seed * 100_003 + i for i in range(lanes)]


class Rollout:
    """``lanes`` boats of ``scenario`` driven by ``net`` with ε-(z-)greedy exploration."""

    def __init__(self, scenario: str, lanes: int, seed: int, reward: RewardWeights, net: torch.nn.Module,
                 explore_repeat_max: int, rng: np.random.Generator, teacher: MPCTeacher | None = None,
                 label_lanes: int = 0, seen_only: bool = False, memory: MemoryConfig = MemoryConfig(),
                 aux_rays: int = 0, aux_range_m: float = 0.0, aux_true_chart: bool = False,
                 decision_periods: int = 1) -> None:
        self.net = net
        self.rng = rng
        self.teacher = teacher
        self.labelled = np.arange(lanes) < label_lanes  # lanes whose every step the teacher labels
        self.aux_rays = aux_rays
        self.aux_true_chart = aux_true_chart
        self.chart_follows_all = bool(aux_rays) and not aux_true_chart  # the aux target updates every lane
        self.chart = SeenChart(lanes) if seen_only or self.chart_follows_all else None
        self.teacher_chart = self.chart if seen_only else None
        self.driven = np.zeros(lanes, dtype=bool)  # lanes whose present episode the teacher steers
        self.env = USVNavBatch(scenario, lanes, seeds=lane_seeds(seed, lanes), reward=reward, memory=memory,
                              decision_periods=decision_periods)
        self.aux_range_m = aux_range_m or self.env.max_range_m
        self.explorer = EpsilonZGreedy(lanes, N_ACTIONS, explore_repeat_max)
        self.obs, _ = self.env.reset()
        self.hidden = net.initial_hidden(lanes)
        self.episode_id = np.arange(lanes, dtype=np.int64)
        self.next_id = lanes
        self.episode_step = np.zeros(lanes, dtype=np.int64)
        self.returns = np.zeros(lanes)

    @property
    def lanes(self) -> int:
        return len(self.episode_id)

    def step(self, epsilon: float, teacher_drive: float = 0.0) -> tuple[Transitions, list[Episode]]:
        """Every boat makes one decision; the transitions taken and the episodes that ended.

        ``teacher_drive``: the chance that an episode starting after this step is steered by the teacher.
        """
        with torch.no_grad():
            q, h_next = self.net(torch.as_tensor(self.obs)[:, None, :], self.hidden)
        actions = self.explorer.select(self.rng, q[:, 0].argmax(dim=1).numpy(), epsilon)
        labels = np.full(self.lanes, -1, dtype=np.int64)
        aux = np.zeros((self.lanes, self.aux_rays), dtype=np.float32)
        if self.aux_rays:
            aux = auxiliary_ring(self.env, self.chart, np.arange(self.lanes), self.aux_rays, self.aux_range_m,
                                 self.aux_true_chart)
        if self.teacher is not None:
            asked = np.flatnonzero(self.labelled | self.driven)
            if len(asked):
                if self.teacher_chart is not None and not self.chart_follows_all:
                    self.teacher_chart.update(self.env, asked)
                labels[asked] = self.teacher.actions(self.env, asked, self.teacher_chart)
            actions = np.where(self.driven, labels, actions)
        h_next = self.net.with_action(h_next, torch.as_tensor(actions))
        next_obs, reward, term, trunc, info = self.env.step(actions)
        taken = Transitions(self.obs.copy(), self.hidden[0].numpy().copy(), actions.copy(), reward.copy(),
                            term.astype(np.float32), self.episode_id.copy(), self.episode_step.copy(), labels, aux)
        self.returns += reward
        done = term | trunc
        self.episode_step += 1
        finished = []
        if done.any():
            fin = info["final"]
            for i in np.flatnonzero(done):
                finished.append(Episode(str(fin["outcome"][i]), float(self.returns[i]), int(fin["steps"][i]),
                                        float(fin["distance_sailed_m"][i]),
                                        float(fin["closest_distance_to_goal_m"][i]),
                                        int(fin["rudder_switches"][i]), bool(self.driven[i])))
            self.returns[done] = 0.0
            self.explorer.end_episodes(done)
            self.episode_step[done] = 0
            self.episode_id[done] = np.arange(self.next_id, self.next_id + done.sum())
            self.next_id += int(done.sum())
            h_next[:, torch.as_tensor(done)] = 0.0
            if self.teacher is not None:
                self.driven[done] = self.rng.random(int(done.sum())) < teacher_drive
            if self.chart is not None:
                self.chart.reset(np.flatnonzero(done))
        self.obs, self.hidden = next_obs, h_next
        return taken, finished
