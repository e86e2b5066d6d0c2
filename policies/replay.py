"""Replay memory.

``SequenceReplay`` (R2D2, Kapturowski et al. 2019): the transitions of L parallel lanes kept in time
order with the recurrent state the actor had before each step, so that a sampled sequence starts from
the stored state, is burned in, and then trained on. A sampled sequence never crosses an episode
boundary: it starts no earlier than its episode's first step and is masked after its last.
With ``priority_exponent`` α > 0, sequences are drawn in proportion to priority^α (Schaul et al. 2016),
the priority of a sequence being R2D2's mix of the largest and the mean absolute TD error over its
trained steps; new steps enter at the largest priority seen, and ``SequenceBatch.weight`` carries the
importance-sampling correction (N·P)^−β, normalised by the batch's largest.
The feed-forward DQN uses the same memory with one trained step per sequence and no burn-in.

Where a training window starts: drawn uniformly (``align=False``), a window never reaches back before
its episode's first step, so step k of an episode lies in min(k + 1, L) of the L-step windows that can
cover it, and the opening steps are trained on less than the rest (step 0 L times less). With
``align=True`` the drawn start snaps down to a multiple of L from the episode's first step: the
windows tile each episode as R2D2's stored sequences do (with stride L, not L/2), so every step is
trained on equally often.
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
    weight: np.ndarray  # (B,) float32: importance-sampling weight (1 when sampling uniformly)
    start: np.ndarray  # (B, 2) int64: (absolute time, lane) of the first trained step, for priorities
    teacher_actions: np.ndarray  # (B, T) int64: the teacher's command per step, −1 where there is none
    aux_targets: np.ndarray  # (B, T, K) float32: auxiliary targets per step (K = 0 without them)
    burn_steps: np.ndarray  # (B,) int64: burn-in steps before the first trained step (≤ burn_in)

    STEP_FIELDS = ("obs", "actions", "rewards", "terminated", "mask", "learn", "teacher_actions", "aux_targets")
    """The fields that hold one entry per step (B, T, …)."""


class SequenceReplay:
    """Circular time × lane storage of transitions with recurrent states."""

    def __init__(self, capacity_steps: int, lanes: int, obs_size: int, hidden_size: int,
                 priority_exponent: float = 0.0, aux_size: int = 0) -> None:
        self.capacity = capacity_steps
        self.alpha = priority_exponent
        self.scaled_priority = np.zeros((capacity_steps, lanes))  # priority^α, 0 where nothing is stored
        self.row_priority = np.zeros(capacity_steps)  # its sums over lanes: sampling draws a row, then a lane
        self.max_priority = 1.0
        self.lanes = lanes
        self.obs = np.zeros((capacity_steps, lanes, obs_size), dtype=np.float32)
        self.hidden = np.zeros((capacity_steps, lanes, hidden_size), dtype=np.float32)
        self.actions = np.zeros((capacity_steps, lanes), dtype=np.int64)
        self.rewards = np.zeros((capacity_steps, lanes), dtype=np.float32)
        self.terminated = np.zeros((capacity_steps, lanes), dtype=np.float32)
        self.episode_id = np.full((capacity_steps, lanes), -1, dtype=np.int64)
        self.episode_step = np.zeros((capacity_steps, lanes), dtype=np.int64)
        self.teacher_actions = np.full((capacity_steps, lanes), -1, dtype=np.int64)
        self.aux_targets = np.zeros((capacity_steps, lanes, aux_size), dtype=np.float32)
        self.written = 0  # total time steps written

    def __len__(self) -> int:
        return min(self.written, self.capacity) * self.lanes

    def add(self, obs: np.ndarray, hidden: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
            terminated: np.ndarray, episode_id: np.ndarray, episode_step: np.ndarray,
            teacher_actions: np.ndarray | None = None, aux_targets: np.ndarray | None = None) -> None:
        """One time step for every lane: obs and the recurrent state *before* acting; the teacher's
        commands (−1 = none) if the steps were labelled; the auxiliary targets (L, K) if stored."""
        t = self.written % self.capacity
        self.obs[t], self.hidden[t], self.actions[t] = obs, hidden, actions
        self.rewards[t], self.terminated[t] = rewards, terminated
        self.episode_id[t], self.episode_step[t] = episode_id, episode_step
        self.teacher_actions[t] = -1 if teacher_actions is None else teacher_actions
        if self.aux_targets.shape[-1]:
            self.aux_targets[t] = aux_targets
        self.scaled_priority[t] = self.max_priority ** self.alpha
        self.row_priority[t] = self.scaled_priority[t].sum()
        self.written += 1

    def update_priorities(self, start: np.ndarray, priority: np.ndarray) -> None:
        """Set the priorities (B,) of the sequences that began their training at ``start`` (B, 2)."""
        priority = np.maximum(np.asarray(priority, dtype=float), 1e-6)
        keep = start[:, 0] > self.written - 1 - self.capacity  # not overwritten since they were drawn
        rows = start[keep, 0] % self.capacity
        self.scaled_priority[rows, start[keep, 1]] = priority[keep] ** self.alpha
        self.row_priority[rows] = self.scaled_priority[rows].sum(axis=1)
        self.max_priority = max(self.max_priority, float(priority.max()))

    def _draw_starts(self, rng: np.random.Generator, batch: int, oldest: int, newest: int,
                     beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First trained steps (absolute time, lane) in [oldest, newest) and their IS weights."""
        if self.alpha == 0.0:
            lane = rng.integers(0, self.lanes, batch)
            return rng.integers(oldest, newest, batch), lane, np.ones(batch, dtype=np.float32)
        rows = self.row_priority.copy()
        rows[newest % self.capacity] = 0.0  # the newest step has no successor stored yet
        cum = np.cumsum(rows)
        u = rng.random(batch) * cum[-1]
        row = np.minimum(np.searchsorted(cum, u, side="right"), self.capacity - 1)
        in_row = np.cumsum(self.scaled_priority[row], axis=1)
        lane = np.minimum((in_row <= (u - cum[row] + rows[row])[:, None]).sum(axis=1), self.lanes - 1)
        t_abs = newest - ((newest - row) % self.capacity)  # the absolute time stored in that row
        # (N·P)^−β, normalised by the batch's largest weight (N and the total cancel out)
        weight = self.scaled_priority[row, lane] ** -beta
        weight = weight / weight.max()
        return t_abs, lane, weight.astype(np.float32)

    def sample(self, rng: np.random.Generator, batch: int, burn_in: int, learn: int, n_step: int,
               beta: float = 1.0, align: bool = False) -> SequenceBatch:
        """B sequences: up to ``burn_in`` steps before a training window of ``learn`` steps, plus ``n_step``
        look-ahead steps for the targets, all inside one episode. ``beta``: the IS exponent; ``align``:
        training windows tile each episode from its first step (module docstring)."""
        oldest = max(0, self.written - self.capacity)
        newest = self.written - 1
        if newest - oldest < 1:
            raise ValueError("replay holds too few steps to sample")
        T = burn_in + learn + n_step
        s, lane, weight = self._draw_starts(rng, batch, oldest, newest, beta)  # s: first trained step
        ep = self.episode_id[s % self.capacity, lane]
        ep_step = self.episode_step[s % self.capacity, lane]
        if align:
            s = np.maximum(s - ep_step % learn, oldest)
            ep_step = self.episode_step[s % self.capacity, lane]
        ep_first = np.maximum(s - ep_step, oldest)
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
            weight=weight,
            start=np.stack([s, lane], axis=1),
            teacher_actions=np.where(mask, self.teacher_actions[idx, lane[:, None]], -1),
            aux_targets=self.aux_targets[idx, lane[:, None]] * mask[..., None],
            burn_steps=s - b0,
        )
