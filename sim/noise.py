"""Per-boat random streams and the slowly varying environment (current, waves and gusts).

Each boat draws from its own ``numpy.random.Generator`` so that a batch of N boats gives, boat for
boat, the episodes of N single environments with the same seeds. Noise is drawn in blocks per boat
and consumed one row per decision step, which keeps the batched step free of Python loops.
"""

from __future__ import annotations

import numpy as np

BLOCK_STEPS = 512


class NoiseStreams:
    """Standard normal and uniform draws, ``width`` of each per boat and step."""

    def __init__(self, generators: list[np.random.Generator], width: int) -> None:
        self.generators = generators
        self.width = width
        n = len(generators)
        self.normal = np.zeros((n, BLOCK_STEPS, width))
        self.uniform = np.zeros((n, BLOCK_STEPS, width))
        self.cursor = np.full(n, BLOCK_STEPS)

    def invalidate(self, i: int) -> None:
        """Forget boat ``i``'s buffered draws (after it is reseeded)."""
        self.cursor[i] = BLOCK_STEPS

    def take(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One row of draws for each boat in ``rows``: normals (len(rows), width), uniforms (same)."""
        for i in rows[self.cursor[rows] >= BLOCK_STEPS]:
            g = self.generators[i]
            self.normal[i] = g.standard_normal((BLOCK_STEPS, self.width))
            self.uniform[i] = g.random((BLOCK_STEPS, self.width))
            self.cursor[i] = 0
        out = self.normal[rows, self.cursor[rows]], self.uniform[rows, self.cursor[rows]]
        self.cursor[rows] += 1
        return out


def gauss_markov_step(x: np.ndarray, std: np.ndarray, time_constant_s: np.ndarray, dt_s: float,
                      white: np.ndarray) -> np.ndarray:
    """First-order Gauss-Markov process with stationary std ``std`` (Fossen 2011, §8.2.1 for currents)."""
    a = np.exp(-dt_s / time_constant_s)
    return a * x + np.sqrt(1.0 - a * a) * std * white
