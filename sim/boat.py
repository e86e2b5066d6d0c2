"""3-DOF boat dynamics (Fossen notation), batched over N boats in numpy.

Model (Fossen 2011, *Handbook of Marine Craft Hydrodynamics and Motion Control*, ch. 6-7):

    M ν̇ + C_RB(ν) ν + D(ν_r) ν_r = τ + τ_env,      η̇ = R(ψ) ν,      ν_r = ν − ν_c

with η = [north, east, ψ] (NED, heading clockwise from north), ν = [u, v, r] in the body frame and
ν_c the ocean current expressed in the body frame. Added mass is zero in the source parameter set,
so only the rigid-body Coriolis term remains: C_RB(ν) ν = [−m v r, m u r, 0].

Parameters: Viknes 830 (8.3 m leisure craft) from Loe (2008), "Collision Avoidance for Unmanned
Surface Vehicles", NTNU MSc thesis, as used in the public `asv_simulator` ROS package
(config `viknes.yaml`): m, I_z, X_u, Y_v, N_r, X_|u|u, Y_|v|v, N_rrr, the surge force limits, the
sway force limit ±645 N and the rudder arm of 4 m.

Rudder: the lift of a rudder grows with the square of the water speed past it and linearly with a
small angle (Fossen 2011, §9.5): F = ½ ρ A_r C_Lα δ u_r². With an assumed rudder of A_r = 0.11 m² and
lift slope C_Lα = 2.0 /rad (a low-aspect-ratio rudder) this gives 1.5 kN at full rudder (30°) and
cruise speed (5 m/s), applied at the asv_simulator's 4 m rudder arm. (The asv_simulator caps the side
force at 645 N; with that value the boat needs 28 m of headway to sidestep 5.5 m, nearly the whole
30 m laser range, which leaves no room to avoid anything it sees; with 1.5 kN it needs 20 m.)
The actuator is a first-order lag with a rate limit (servo model; time constant and rate assumed).

Integration: semi-implicit (symplectic) Euler at ``PHYSICS_DT_S``: velocities first, then positions
from the new velocities. The integrator is compiled with numba and steps the whole batch in one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

PHYSICS_DT_S = 0.1
"""Physics integration step (s). The decision period of the policy is ``sim.env.DECISION_PERIOD_S``."""


@dataclass(frozen=True)
class BoatParams:
    """Viknes 830 parameters (SI units). Sources in the module docstring."""

    mass_kg: float = 3980.0
    inertia_z_kgm2: float = 19703.0
    x_u: float = -50.0  # linear surge damping (N·s/m)
    y_v: float = -200.0  # linear sway damping (N·s/m)
    n_r: float = -3224.0  # linear yaw damping (N·m·s/rad)
    x_uu: float = -135.0  # quadratic surge damping X_|u|u (N·s²/m²)
    y_vv: float = -2000.0  # quadratic sway damping Y_|v|v (N·s²/m²)
    n_rrr: float = -3224.0  # cubic yaw damping (N·m·s³/rad³)
    surge_force_max_n: float = 13100.0
    surge_force_min_n: float = -6550.0
    rudder_side_force_n: float = 1500.0  # side force at full rudder and reference speed (see above)
    rudder_arm_m: float = 4.0  # distance rudder - centre of gravity
    rudder_ref_speed_mps: float = 5.0
    rudder_max_rad: float = np.deg2rad(30.0)
    rudder_rate_max_radps: float = np.deg2rad(30.0)  # assumed servo rate
    rudder_time_constant_s: float = 0.5  # assumed first-order actuator lag
    length_m: float = 8.3  # hull length over all (Loe 2008)
    beam_m: float = 2.9  # hull beam (approximate, for the collision outline)

    def surge_force_n(self, throttle_frac: np.ndarray) -> np.ndarray:
        """Propeller surge force for throttle in [-1, 1] (linear map onto the force limits)."""
        throttle_frac = np.clip(throttle_frac, -1.0, 1.0)
        return np.where(throttle_frac >= 0, throttle_frac * self.surge_force_max_n,
                        -throttle_frac * self.surge_force_min_n)

    def steady_surge_force_n(self, speed_mps: float) -> float:
        """Thrust that holds a straight course at ``speed_mps`` in calm water (N)."""
        return -(self.x_u * speed_mps + self.x_uu * speed_mps * abs(speed_mps))

    def throttle_for_speed(self, speed_mps: float) -> float:
        """Throttle fraction that holds ``speed_mps`` straight ahead in calm water."""
        return self.steady_surge_force_n(speed_mps) / self.surge_force_max_n


CRUISE_SPEED_MPS = 5.0
"""Cruise speed of the paper (Yan et al. 2021, §4.1): fixed throttle, 5 m/s."""


@dataclass
class BoatState:
    """State of N boats. Arrays of shape (N,) unless noted."""

    eta: np.ndarray  # (N, 3): north_m, east_m, psi_rad
    nu: np.ndarray  # (N, 3): u_mps, v_mps, r_radps
    rudder_rad: np.ndarray  # (N,) actual rudder angle

    @classmethod
    def zeros(cls, n: int) -> "BoatState":
        return cls(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n))

    def copy(self) -> "BoatState":
        return BoatState(self.eta.copy(), self.nu.copy(), self.rudder_rad.copy())


def wrap_angle_rad(angle: np.ndarray) -> np.ndarray:
    """Wrap to [-π, π)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def rudder_step(rudder_rad: float, command_rad: float, p: BoatParams, dt_s: float) -> float:
    """First-order, rate-limited, saturated rudder actuator (one boat, one step)."""
    return _rudder_step(rudder_rad, command_rad, p.rudder_max_rad, p.rudder_rate_max_radps,
                        p.rudder_time_constant_s, dt_s)


@njit(cache=True)
def _rudder_step(rudder, command, max_rad, rate_max, time_constant, dt):  # pragma: no cover - compiled
    command = min(max(command, -max_rad), max_rad)
    rate = min(max((command - rudder) / time_constant, -rate_max), rate_max)
    return min(max(rudder + rate * dt, -max_rad), max_rad)


def coefficients(p: BoatParams) -> np.ndarray:
    """The model constants packed for the compiled kernels (``physics_substep``)."""
    return np.array([p.mass_kg, p.inertia_z_kgm2, p.x_u, p.y_v, p.n_r, p.x_uu, p.y_vv, p.n_rrr,
                     p.rudder_side_force_n / (p.rudder_ref_speed_mps ** 2 * p.rudder_max_rad), p.rudder_arm_m,
                     p.rudder_max_rad, p.rudder_rate_max_radps, p.rudder_time_constant_s])


@njit(cache=True)
def _accelerations(u, v, r, uc, vc, rudder, force, tu, tv, tr, k):  # pragma: no cover - compiled
    """ν̇ of one boat from M ν̇ = τ + τ_env − C_RB(ν)ν − D(ν_r)ν_r; (uc, vc) current in body axes."""
    m, iz, xu, yv, nr, xuu, yvv, nrrr, rudder_gain, arm = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8], k[9]
    ur, vr = u - uc, v - vc
    # Rudder: side force at the stern; positive δ turns the bow to starboard (positive r).
    side = rudder_gain * ur * abs(ur) * rudder
    du = (force + tu + m * v * r + (xu + xuu * abs(ur)) * ur) / m
    dv = (tv - side - m * u * r + (yv + yvv * abs(vr)) * vr) / m
    dr = (tr + side * arm + (nr + nrrr * r * r) * r) / iz
    return du, dv, dr


def body_accelerations(nu: np.ndarray, nu_c: np.ndarray, rudder_rad: float, surge_force_n: float,
                       tau_env: np.ndarray, p: BoatParams) -> np.ndarray:
    """ν̇ (3,) of one boat; ``nu_c`` the current in body axes (3,), τ_env (3,)."""
    return np.array(_accelerations(nu[0], nu[1], nu[2], nu_c[0], nu_c[1], rudder_rad, surge_force_n,
                                   tau_env[0], tau_env[1], tau_env[2], coefficients(p)))


@njit(cache=True)
def physics_substep(i, eta, nu, rudder, command, force, current, tau_env, k, dt):  # pragma: no cover
    """Advance boat ``i`` by one semi-implicit Euler step of ``dt`` in place (compiled; arrays as in
    ``step_boats``, ``k`` from ``coefficients``)."""
    n, e, psi = eta[i, 0], eta[i, 1], eta[i, 2]
    u, v, r = nu[i, 0], nu[i, 1], nu[i, 2]
    d = _rudder_step(rudder[i], command[i], k[10], k[11], k[12], dt)
    c, s = math.cos(psi), math.sin(psi)
    uc = c * current[i, 0] + s * current[i, 1]
    vc = -s * current[i, 0] + c * current[i, 1]
    du, dv, dr = _accelerations(u, v, r, uc, vc, d, force[i], tau_env[i, 0], tau_env[i, 1], tau_env[i, 2], k)
    u, v, r = u + dt * du, v + dt * dv, r + dt * dr
    eta[i, 0] = n + dt * (c * u - s * v)
    eta[i, 1] = e + dt * (s * u + c * v)
    eta[i, 2] = (psi + dt * r + math.pi) % (2.0 * math.pi) - math.pi
    nu[i, 0], nu[i, 1], nu[i, 2] = u, v, r
    rudder[i] = d


@njit(cache=True)
def _integrate(eta, nu, rudder, command, force, current, tau_env, k, dt, substeps):  # pragma: no cover
    for i in range(eta.shape[0]):
        for _ in range(substeps):
            physics_substep(i, eta, nu, rudder, command, force, current, tau_env, k, dt)


def step_boats(state: BoatState, rudder_command_rad: np.ndarray, throttle_frac: np.ndarray,
               current_ne_mps: np.ndarray, tau_env: np.ndarray, p: BoatParams, dt_s: float = PHYSICS_DT_S,
               substeps: int = 1) -> None:
    """Advance every boat by ``substeps`` × ``dt_s`` in place (semi-implicit Euler).

    Inputs are held over the interval: rudder command (N,) rad, throttle (N,) in [-1, 1], current (N, 2)
    north/east m/s, τ_env (N, 3) N, N, N·m.
    """
    n = state.eta.shape[0]
    _integrate(state.eta, state.nu, state.rudder_rad,
               np.ascontiguousarray(np.broadcast_to(rudder_command_rad, (n,)), dtype=np.float64),
               np.ascontiguousarray(np.broadcast_to(p.surge_force_n(throttle_frac), (n,)), dtype=np.float64),
               np.ascontiguousarray(current_ne_mps, dtype=np.float64),
               np.ascontiguousarray(tau_env, dtype=np.float64), coefficients(p), float(dt_s), int(substeps))


def speed_over_ground_mps(state: BoatState) -> np.ndarray:
    return np.hypot(state.nu[:, 0], state.nu[:, 1])
