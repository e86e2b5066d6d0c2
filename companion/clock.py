"""Companion time: wall-clock seconds scaled by the simulator's speed-up (1 on a real boat).

Every period of the companion (decisions, overrides at >= 10 Hz, heartbeat, staleness limits) is
counted in vehicle seconds, so a SITL run at ``SIM_SPEEDUP`` = K behaves like the boat at K times the
pace. Tests use ``ManualClock`` and advance it by hand.
"""

from __future__ import annotations

import time


class Clock:
    """Monotonic time in vehicle seconds; ``scale`` vehicle seconds pass per wall second."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = float(scale)
        self._wall0 = time.monotonic()
        self._t0 = 0.0

    def now(self) -> float:
        return self._t0 + (time.monotonic() - self._wall0) * self.scale

    def set_scale(self, scale: float) -> None:
        """Change the speed-up without a jump in time."""
        if scale <= 0:
            raise ValueError(f"time scale must be positive, got {scale}")
        t = self.now()
        self._wall0, self._t0, self.scale = time.monotonic(), t, float(scale)

    def to_wall_s(self, vehicle_s: float) -> float:
        return vehicle_s / self.scale


class ManualClock:
    """A clock for tests: time moves only with ``advance``."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)
        self.scale = 1.0

    def now(self) -> float:
        return self.t

    def advance(self, dt_s: float) -> float:
        self.t += dt_s
        return self.t

    def set_scale(self, scale: float) -> None:
        self.scale = float(scale)

    def to_wall_s(self, vehicle_s: float) -> float:
        return vehicle_s / self.scale
