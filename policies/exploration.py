"""Exploration for training: ε-greedy, and its temporally extended form ε-z-greedy.

ε-z-greedy (Dabney, Ostrovski & Barreto 2021, "Temporally-Extended ε-Greedy Exploration", ICLR): with
probability ε a boat that is not already exploring starts an exploratory option, one random rudder
command held for n decisions, n drawn from a zeta (Zipf) distribution with exponent μ = 2 and capped
at ``max_repeat``. The boat's rudder lags its command by about a second (``sim.boat``), so a single
random command of 0.5 s barely moves its track; a held one turns it. ``max_repeat = 1`` is plain
ε-greedy, with the same random draws as before this option existed.
"""

from __future__ import annotations

import numpy as np

ZETA_EXPONENT = 2.0
"""μ of the duration distribution; Dabney et al. (2021) found μ = 2 a good default across Atari."""


class EpsilonZGreedy:
    """Per-lane exploratory options over ``n_actions`` discrete commands."""

    def __init__(self, lanes: int, n_actions: int, max_repeat: int = 1) -> None:
        if max_repeat < 1:
            raise ValueError(f"max_repeat must be >= 1 (1 = plain epsilon-greedy), got {max_repeat}")
        self.n_actions = n_actions
        self.max_repeat = max_repeat
        self.held = np.zeros(lanes, dtype=np.int64)  # the command of each lane's running option
        self.remaining = np.zeros(lanes, dtype=np.int64)  # decisions left in it (0 = none running)

    def select(self, rng: np.random.Generator, greedy: np.ndarray, epsilon: float) -> np.ndarray:
        """The actions to take this decision, given the greedy ones (lanes,)."""
        lanes = len(greedy)
        if self.max_repeat == 1:
            explore = rng.random(lanes) < epsilon
            return np.where(explore, rng.integers(0, self.n_actions, lanes), greedy)
        start = (self.remaining == 0) & (rng.random(lanes) < epsilon)
        k = int(start.sum())
        if k:
            self.held[start] = rng.integers(0, self.n_actions, k)
            self.remaining[start] = np.minimum(rng.zipf(ZETA_EXPONENT, k), self.max_repeat)
        actions = np.where(self.remaining > 0, self.held, greedy)
        self.remaining = np.maximum(self.remaining - 1, 0)
        return actions

    def end_episodes(self, done: np.ndarray) -> None:
        """An option never carries over into a lane's next episode."""
        self.remaining[np.asarray(done, dtype=bool)] = 0
