"""Boat state estimation: an extended Kalman filter (filterpy ``ExtendedKalmanFilter``).

State ``x`` = [north (m), east (m), ψ heading (rad), V speed over ground (m/s), r yaw rate (rad/s),
β drift angle (rad)]. Motion model: constant turn rate and velocity (CTRV; e.g. Schubert, Richter &
Wanielik 2008, "Comparison and evaluation of advanced motion models for vehicle tracking") with a
drift angle between course and heading, because a boat's velocity over ground leaves the bow's
direction with sideslip in turns and with the current (Fossen 2011, §2.5: course = heading + crab):

    ṅ = V cos(ψ + β),   ė = V sin(ψ + β),   ψ̇ = r,   V̇ = r̈ = β̇ = 0 (+ white noise)

integrated with the heading at mid-step (second order) in steps of at most ``max_step_s``.
Measurements: GNSS position (GLOBAL_POSITION_INT → local NED, ``sim.geodesy``), compass heading
(ATTITUDE yaw, or GLOBAL_POSITION_INT hdg), yaw rate (ATTITUDE yawspeed), ground velocity
(GLOBAL_POSITION_INT vx/vy) and ground speed (VFR_HUD groundspeed). Each update is gated: the
Mahalanobis distance of its innovation, y' S⁻¹ y, must stay below the chi-square quantile
``gate_probability`` for its degrees of freedom (Bar-Shalom, Li & Kirubarajan 2001, §5.4), else the
measurement is rejected, so a GNSS jump is ignored. A measurement that keeps failing the gate for
``gnss_reset_after_s`` (position) or ``reset_after_s`` (the others) is taken as the truth (the filter
was wrong, not the sensor): the variances of the states it observes are inflated and it is applied.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

N, E, PSI, V, R, BETA = range(6)
DIM_X = 6
_RESET_STATES = {"position": (N, E), "heading": (PSI,), "yaw_rate": (R,), "speed": (V,), "velocity": (V, BETA)}
"""States whose knowledge a persistently disagreeing measurement of each kind replaces."""


def wrap_pi(a: float | np.ndarray) -> float | np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise densities (1σ) of the model and the sensors; defaults suit a small boat with a consumer GNSS."""

    gnss_std_m: float = 1.0
    heading_std_deg: float = 2.0
    yaw_rate_std_radps: float = 0.02
    velocity_std_mps: float = 0.2
    speed_std_mps: float = 0.2
    accel_std_mps2: float = 0.5  # speed random walk (m/s² /√Hz)
    yaw_accel_std_radps2: float = 0.1  # yaw-rate random walk
    drift_rate_std_radps: float = 0.02  # drift-angle random walk
    position_std_m: float = 0.05  # unmodelled position motion per √s
    gate_probability: float = 0.999
    gnss_reset_after_s: float = 3.0
    reset_after_s: float = 1.0
    max_step_s: float = 0.1


class _CtrvEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear CTRV+drift prediction in place of its linear ``F x + B u``."""

    def predict_x(self, u=0) -> None:
        self.x = ctrv_step(self.x, self._dt)


def ctrv_step(x: np.ndarray, dt: float) -> np.ndarray:
    """One prediction step of the motion model."""
    x = np.array(x, dtype=float)
    course = x[PSI] + x[BETA] + 0.5 * x[R] * dt
    x[N] += x[V] * np.cos(course) * dt
    x[E] += x[V] * np.sin(course) * dt
    x[PSI] = wrap_pi(x[PSI] + x[R] * dt)
    return x


def ctrv_jacobian(x: np.ndarray, dt: float) -> np.ndarray:
    """∂ctrv_step/∂x at ``x``."""
    course = x[PSI] + x[BETA] + 0.5 * x[R] * dt
    c, s, v = np.cos(course), np.sin(course), x[V]
    F = np.eye(DIM_X)
    F[N, PSI], F[N, V], F[N, R], F[N, BETA] = -v * s * dt, c * dt, -v * s * dt * dt / 2, -v * s * dt
    F[E, PSI], F[E, V], F[E, R], F[E, BETA] = v * c * dt, s * dt, v * c * dt * dt / 2, v * c * dt
    F[PSI, R] = dt
    return F


class BoatEKF:
    """The companion's estimate of where the boat is, where it points and how it moves."""

    def __init__(self, cfg: EstimatorConfig = EstimatorConfig()) -> None:
        self.cfg = cfg
        self.kf = _CtrvEKF(dim_x=DIM_X, dim_z=2)
        self.kf.x = np.zeros(DIM_X)
        self.kf._dt = 0.0
        self.t_s: float | None = None
        self.rejected = {"position": 0, "heading": 0, "yaw_rate": 0, "velocity": 0, "speed": 0}
        self.accepted = dict.fromkeys(self.rejected, 0)
        self._reject_since: dict[str, float] = {}
        self._thresholds = {k: float(chi2.ppf(cfg.gate_probability, k)) for k in (1, 2)}

    # ----------------------------------------------------------------------------------- state access
    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    @property
    def x(self) -> np.ndarray:
        return self.kf.x

    @property
    def P(self) -> np.ndarray:
        return self.kf.P

    def position_ne(self) -> np.ndarray:
        return self.kf.x[[N, E]].copy()

    def heading_rad(self) -> float:
        return float(self.kf.x[PSI])

    def speed_mps(self) -> float:
        return float(self.kf.x[V])

    # ------------------------------------------------------------------------------------ prediction
    def initialise(self, ne_m: np.ndarray, t_s: float, heading_rad: float = 0.0, speed_mps: float = 0.0,
                   heading_known: bool = False) -> None:
        if not (np.all(np.isfinite(ne_m)) and np.isfinite(speed_mps)):
            raise ValueError(f"cannot initialise the estimate at {ne_m} with speed {speed_mps}")
        if not np.isfinite(heading_rad):
            heading_rad, heading_known = 0.0, False
        self.kf.x = np.array([ne_m[0], ne_m[1], wrap_pi(heading_rad), speed_mps, 0.0, 0.0], dtype=float)
        c = self.cfg
        self.kf.P = np.diag([c.gnss_std_m ** 2, c.gnss_std_m ** 2,
                             np.deg2rad(c.heading_std_deg) ** 2 if heading_known else np.pi ** 2,
                             1.0, 0.1 ** 2, np.deg2rad(10.0) ** 2])
        self.t_s = t_s
        self._reject_since.clear()

    def _Q(self, dt: float) -> np.ndarray:
        c = self.cfg
        return np.diag([c.position_std_m ** 2, c.position_std_m ** 2, 1e-6, c.accel_std_mps2 ** 2,
                        c.yaw_accel_std_radps2 ** 2, c.drift_rate_std_radps ** 2]) * dt

    def predict_to(self, t_s: float) -> None:
        """Propagate the estimate to time ``t_s`` (s); earlier times leave it as is."""
        if self.t_s is None or t_s <= self.t_s:
            return
        remaining = t_s - self.t_s
        while remaining > 1e-9:
            dt = min(remaining, self.cfg.max_step_s)
            self.kf.F = ctrv_jacobian(self.kf.x, dt)
            self.kf.Q = self._Q(dt)
            self.kf._dt = dt
            self.kf.predict()
            remaining -= dt
        self.kf.x[BETA] = wrap_pi(self.kf.x[BETA])
        self.t_s = t_s

    # --------------------------------------------------------------------------------------- updates
    def _update(self, kind: str, z: np.ndarray, H: np.ndarray, hx: Callable[[np.ndarray], np.ndarray],
                R: np.ndarray, angle_rows: tuple[int, ...] = ()) -> bool:
        """Gated EKF update; returns True if the measurement passed the gate."""

        def residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            y = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
            for i in angle_rows:
                y[i] = wrap_pi(y[i])
            return y

        if not np.all(np.isfinite(z)):
            self.rejected[kind] += 1  # NaN or inf never enters the filter (it would poison every state)
            return False
        y = residual(z, hx(self.kf.x))
        S = H @ self.kf.P @ H.T + R
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self._thresholds.get(len(z), float(chi2.ppf(self.cfg.gate_probability, len(z)))):
            self.rejected[kind] += 1
            t = float(self.t_s)
            since = self._reject_since.setdefault(kind, t)
            limit = self.cfg.gnss_reset_after_s if kind == "position" else self.cfg.reset_after_s
            if t - since < limit:
                return False
            # it has disagreed for too long: the estimate is wrong; forget what it knew of these states
            for i in _RESET_STATES[kind]:
                self.kf.P[i, :] = 0.0
                self.kf.P[:, i] = 0.0
                self.kf.P[i, i] = 1e4
            self._reject_since.pop(kind, None)
            self.kf.update(z, HJacobian=lambda x: H, Hx=hx, R=R, residual=residual)
            self.kf.x[PSI] = wrap_pi(self.kf.x[PSI])
            return False
        self._reject_since.pop(kind, None)
        self.kf.update(z, HJacobian=lambda x: H, Hx=hx, R=R, residual=residual)
        self.kf.x[PSI] = wrap_pi(self.kf.x[PSI])
        self.accepted[kind] += 1
        return True

    def update_position(self, ne_m: np.ndarray, t_s: float) -> bool:
        z = np.asarray(ne_m, dtype=float)
        if not self.initialised:
            self.initialise(z, t_s)
            return True
        self.predict_to(t_s)
        H = np.zeros((2, DIM_X))
        H[0, N] = H[1, E] = 1.0
        return self._update("position", z, H, lambda x: x[[N, E]], np.eye(2) * self.cfg.gnss_std_m ** 2)

    def update_heading(self, psi_rad: float, t_s: float) -> bool:
        if not self.initialised:
            return False
        if not np.isfinite(psi_rad):
            self.rejected["heading"] += 1
            return False
        self.predict_to(t_s)
        if self.kf.P[PSI, PSI] > 1.0:  # heading still unknown: take the compass as it is
            self.kf.x[PSI] = wrap_pi(psi_rad)
            self.kf.P[PSI, :] = self.kf.P[:, PSI] = 0.0
            self.kf.P[PSI, PSI] = np.deg2rad(self.cfg.heading_std_deg) ** 2
            return True
        H = np.zeros((1, DIM_X))
        H[0, PSI] = 1.0
        R = np.array([[np.deg2rad(self.cfg.heading_std_deg) ** 2]])
        return self._update("heading", np.array([psi_rad]), H, lambda x: x[[PSI]], R, angle_rows=(0,))

    def update_yaw_rate(self, r_radps: float, t_s: float) -> bool:
        if not self.initialised:
            return False
        self.predict_to(t_s)
        H = np.zeros((1, DIM_X))
        H[0, R] = 1.0
        return self._update("yaw_rate", np.array([r_radps]), H, lambda x: x[[R]],
                            np.array([[self.cfg.yaw_rate_std_radps ** 2]]))

    def update_speed(self, v_mps: float, t_s: float) -> bool:
        if not self.initialised:
            return False
        self.predict_to(t_s)
        H = np.zeros((1, DIM_X))
        H[0, V] = 1.0
        return self._update("speed", np.array([v_mps]), H, lambda x: x[[V]],
                            np.array([[self.cfg.speed_std_mps ** 2]]))

    def update_velocity(self, vn_mps: float, ve_mps: float, t_s: float) -> bool:
        """Ground velocity north/east: h(x) = V·[cos(ψ+β), sin(ψ+β)]."""
        if not self.initialised:
            return False
        self.predict_to(t_s)
        x = self.kf.x
        c, s = np.cos(x[PSI] + x[BETA]), np.sin(x[PSI] + x[BETA])
        H = np.zeros((2, DIM_X))
        H[0, V], H[0, PSI], H[0, BETA] = c, -x[V] * s, -x[V] * s
        H[1, V], H[1, PSI], H[1, BETA] = s, x[V] * c, x[V] * c

        def hx(xx: np.ndarray) -> np.ndarray:
            return xx[V] * np.array([np.cos(xx[PSI] + xx[BETA]), np.sin(xx[PSI] + xx[BETA])])

        return self._update("velocity", np.array([vn_mps, ve_mps]), H, hx,
                            np.eye(2) * self.cfg.velocity_std_mps ** 2)
