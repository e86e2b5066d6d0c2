"""Replay memories.

``SequenceReplay`` (R2D2, Kapturowski et al. 2019): the transitions of L parallel lanes kept in time
order with the recurrent state the actor had before each step, so that a sampled sequence starts from
the stored state, is burned in, and then trained on. A sampled sequence never crosses an episode
boundary: it starts no earlier than its episode's first step and is masked after its last.

``TransitionReplay``: uniform single transitions for the feed-forward DQN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SequenceBatch:
    """B sequences of T steps. ``mask`` marks steps of the sampled episode; ``learn`` the trained steps."""

    obs: np.ndarray  # (B, T, O) float32
    actions: np.ndarray  # (B, T) int64
    rewards: np.ndarray  # (B, T) float32
    terminated: np.ndarray  # (B, T) float32: episode ended at this step by goal or collision
    mask: np.ndarray  # (B, T) float32: step belongs to the sampled episode and is stored
    learn: np.ndarray  # (B, T) float32: step is trained on (after the burn-in)
    hidden0: np.ndarray  # (B, H) float32: actor's recurrent state before the first step


class SequenceReplay:
    """Circular time × lane storage of transitions with recurrent states."""

    def __init__(self, capacity_steps: int, lanes: int, obs_size: int, hidden_size: int) -> None:
        self.capacity = capacity_steps
        self.lanes = lanes
        self.obs = np.zeros((capacity_steps, lanes, obs_size), dtype=np.float32)
        self.hidden = np.zeros((capacity_steps, lanes, hidden_size), dtype=np.float32)
        self.actions = np.zeros((capacity_steps, lanes), dtype=np.int64)
        self.rewards = np.zeros((capacity_steps, lanes), dtype=np.float32)
        self.terminated = np.zeros((capacity_steps, lanes), dtype=np.float32)
        self.episode_id = np.full((capacity_steps, lanes), -1, dtype=np.int64)
        self.episode_step = np.zeros((capacity_steps, lanes), dtype=np.int64)
        self.written = 0  # total time steps written

    def __len__(self) -> int:
        return min(self.written, self.capacity) * self.lanes

    def add(self, obs: np.ndarray, hidden: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
            terminated: np.ndarray, episode_id: np.ndarray, episode_step: np.ndarray) -> None:
        """One time step for every lane: obs and the recurrent state *before* acting."""
        t = self.written % self.capacity
        self.obs[t], self.hidden[t], self.actions[t] = obs, hidden, actions
        self.rewards[t], self.terminated[t] = rewards, terminated
        self.episode_id[t], self.episode_step[t] = episode_id, episode_step
        self.written += 1

    def sample(self, rng: np.random.Generator, batch: int, burn_in: int, learn: int, n_step: int) -> SequenceBatch:
        """B sequences: up to ``burn_in`` steps before a training window of ``learn`` steps, plus ``n_step``
        look-ahead steps for the targets, all inside one episode."""
        oldest = max(0, self.written - self.capacity)
        newest = self.written - 1
        if newest - oldest < 1:
            raise ValueError("replay holds too few steps to sample")
        T = burn_in + learn + n_step
        lane = rng.integers(0, self.lanes, batch)
        s = rng.integers(oldest, newest, batch)  # first trained step (absolute time)
        ep = self.episode_id[s % self.capacity, lane]
        ep_first = np.maximum(s - self.episode_step[s % self.capacity, lane], oldest)
        b0 = np.maximum(s - burn_in, ep_first)  # sequence start, never before the episode
        t_abs = b0[:, None] + np.arange(T)[None, :]
        idx = t_abs % self.capacity
        stored = t_abs <= newest
        mask = stored & (self.episode_id[idx, lane[:, None]] == ep[:, None])
        k = np.arange(T)[None, :]
        offset = (s - b0)[:, None]
        learn_mask = mask & (k >= offset) & (k < offset + learn)
        return SequenceBatch(
            obs=self.obs[idx, lane[:, None]] * mask[..., None],
            actions=self.actions[idx, lane[:, None]] * mask,
            rewards=self.rewards[idx, lane[:, None]] * mask,
            terminated=self.terminated[idx, lane[:, None]] * mask,
            mask=mask.astype(np.float32),
            learn=learn_mask.astype(np.float32),
            hidden0=self.hidden[b0 % self.capacity, lane],
        )
