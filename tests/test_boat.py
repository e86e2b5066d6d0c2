"""3-DOF boat dynamics (sim.boat) against hand calculations and the model's own steady state."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from sim.boat import (PHYSICS_DT_S, BoatParams, BoatState, body_accelerations, rudder_step,
                      speed_over_ground_mps, step_boats, wrap_angle_rad)
from sim.noise import gauss_markov_step

P = BoatParams()


def sail(state: BoatState, seconds: float, rudder_rad=0.0, throttle=0.0, current_ne=(0.0, 0.0),
         tau_env=(0.0, 0.0, 0.0), p: BoatParams = P) -> BoatState:
    """Advance ``state`` in place by ``seconds`` with inputs held constant."""
    n = state.eta.shape[0]
    substeps = int(round(seconds / PHYSICS_DT_S))
    step_boats(state, np.broadcast_to(rudder_rad, (n,)), np.broadcast_to(throttle, (n,)),
               np.tile(np.asarray(current_ne, float), (n, 1)), np.tile(np.asarray(tau_env, float), (n, 1)),
               p, substeps=substeps)
    return state


# ------------------------------------------------------------------------------------ straight run
def test_cruise_thrust_matches_hand_calculation():
    # Steady surge: 0 = T + X_u u + X_|u|u u|u|  →  T = 50·5 + 135·25 = 3625 N (≈ 3.6 kN, DESIGN.md).
    hand_n = 50.0 * 5.0 + 135.0 * 5.0 * 5.0
    assert hand_n == pytest.approx(3625.0)
    assert -(P.x_u * 5.0 + P.x_uu * 5.0 * abs(5.0)) == pytest.approx(hand_n)
    assert P.steady_surge_force_n(5.0) == pytest.approx(hand_n, rel=1e-9)
    assert 3.5e3 < P.throttle_for_speed(5.0) * P.surge_force_max_n < 3.7e3
    # The propeller map gives that force back at the cruise throttle.
    assert float(P.surge_force_n(np.array(P.throttle_for_speed(5.0)))) == pytest.approx(hand_n, rel=1e-9)


def test_steady_speed_at_cruise_throttle_from_rest():
    st = sail(BoatState.zeros(1), 600.0, throttle=P.throttle_for_speed(5.0))
    assert st.nu[0, 0] == pytest.approx(5.0, abs=0.2)
    assert abs(st.nu[0, 1]) < 1e-9 and abs(st.nu[0, 2]) < 1e-9  # straight, no sway or yaw
    assert st.eta[0, 0] > 2000.0 and abs(st.eta[0, 1]) < 1e-6  # it went north along its heading


@pytest.mark.parametrize("throttle, hand_speed_mps", [
    # 50 u + 135 u² = 0.1 · 13100  →  u = (−50 + √(50² + 4·135·1310)) / 270
    (0.1, (-50.0 + math.sqrt(50.0 ** 2 + 4 * 135.0 * 1310.0)) / 270.0),
    # Full throttle, 13100 N: u ≈ 9.67 m/s.
    (1.0, (-50.0 + math.sqrt(50.0 ** 2 + 4 * 135.0 * 13100.0)) / 270.0),
])
def test_steady_speed_other_throttles(throttle, hand_speed_mps):
    st = sail(BoatState.zeros(1), 900.0, throttle=throttle)
    assert st.nu[0, 0] == pytest.approx(hand_speed_mps, rel=0.01)


def test_surge_force_map_and_limits():
    f = P.surge_force_n(np.array([-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0]))
    np.testing.assert_allclose(f, [-6550.0, -6550.0, -3275.0, 0.0, 6550.0, 13100.0, 13100.0])


# ------------------------------------------------------------------------------------ steady turn
def _steady_turn(rudder_rad: float, throttle: float) -> np.ndarray:
    force = float(P.surge_force_n(np.array(throttle)))
    zero = np.zeros(3)

    def residual(nu):
        return body_accelerations(nu, zero, rudder_rad, force, zero, P)

    nu, info, ier, msg = fsolve(residual, x0=[4.0, 0.0, 0.3 * np.sign(rudder_rad)], full_output=True, xtol=1e-12)
    assert ier == 1, msg
    assert np.abs(residual(nu)).max() < 1e-9
    return nu


@pytest.mark.parametrize("rudder_deg", [30.0, -30.0, 10.0])
def test_steady_turn_matches_model_equilibrium(rudder_deg):
    rudder = np.deg2rad(rudder_deg)
    throttle = P.throttle_for_speed(5.0)
    expected = _steady_turn(rudder, throttle)
    assert np.sign(expected[2]) == np.sign(rudder_deg)

    st = BoatState.zeros(1)
    st.nu[0, 0] = 5.0
    sail(st, 240.0, rudder_rad=rudder, throttle=throttle)  # settle (rudder included)
    assert st.rudder_rad[0] == pytest.approx(rudder, abs=1e-9)
    np.testing.assert_allclose(st.nu[0], expected, rtol=1e-3, atol=1e-4)

    # Turning radius: from the model, U / r, and from the sailed track (least-squares circle fit).
    radius_model = float(np.hypot(expected[0], expected[1]) / abs(expected[2]))
    track = []
    period_s = 2 * np.pi / abs(expected[2])
    for _ in range(int(period_s / 0.5) + 1):
        sail(st, 0.5, rudder_rad=rudder, throttle=throttle)
        track.append(st.eta[0, :2].copy())
    track = np.array(track)
    a = np.c_[2 * track, np.ones(len(track))]
    (cn, ce, c0), *_ = np.linalg.lstsq(a, (track ** 2).sum(1), rcond=None)
    radius_track = math.sqrt(c0 + cn ** 2 + ce ** 2)
    assert radius_track == pytest.approx(radius_model, rel=0.02)


def test_positive_rudder_turns_to_starboard():
    st = BoatState.zeros(2)
    st.nu[:, 0] = 5.0
    throttle = P.throttle_for_speed(5.0)
    step_boats(st, np.deg2rad([20.0, -20.0]), np.full(2, throttle), np.zeros((2, 2)), np.zeros((2, 3)), P,
               substeps=50)
    assert st.nu[0, 2] > 0 and st.eta[0, 2] > 0.1  # heading clockwise from north grows
    assert st.eta[0, 1] > 0  # and the boat moves east (starboard of a north heading)
    assert st.nu[1, 2] < 0 and st.eta[1, 2] < -0.1 and st.eta[1, 1] < 0
    np.testing.assert_allclose(st.eta[0], st.eta[1] * [1, -1, -1], atol=1e-9)  # mirror symmetric


def test_full_rudder_turning_circle_from_cruise():
    # The manoeuvring figures the scenarios' 10 m passage width rests on (docs/scenarios.md):
    # 19 m of advance to turn through 90°, a tactical diameter of 11.5 m.
    st = BoatState.zeros(1)
    st.nu[0, 0] = 5.0
    throttle = P.throttle_for_speed(5.0)
    track = []
    for _ in range(200):
        sail(st, PHYSICS_DT_S, rudder_rad=np.deg2rad(30.0), throttle=throttle)
        track.append(st.eta[0].copy())
    track = np.array(track)
    heading = np.unwrap(track[:, 2])
    advance_m = track[np.argmax(heading >= math.pi / 2), 0]
    tactical_diameter_m = track[np.argmax(heading >= math.pi), 1]
    assert 15.0 < advance_m < 25.0
    assert 10.0 < tactical_diameter_m < 15.0


def test_rudder_without_water_speed_gives_no_yaw():
    st = sail(BoatState.zeros(1), 20.0, rudder_rad=np.deg2rad(30.0), throttle=0.0)
    assert np.abs(st.nu).max() < 1e-12 and np.abs(st.eta).max() < 1e-12


# ------------------------------------------------------------------------------------ rudder actuator
def test_rudder_first_order_lag():
    # A 5° step stays below the rate limit: δ(t) = 5° (1 − e^{−t/T}); 63.2 % at t = T.
    dt = 0.001
    cmd = np.deg2rad(5.0)
    d = 0.0
    for _ in range(int(round(P.rudder_time_constant_s / dt))):
        d = rudder_step(d, cmd, P, dt)
    assert d / cmd == pytest.approx(1 - math.exp(-1.0), abs=2e-3)


def test_rudder_rate_limit_and_saturation():
    dt = 0.01
    d, trace = np.deg2rad(-30.0), []
    for _ in range(500):
        d = rudder_step(d, np.deg2rad(30.0), P, dt)
        trace.append(d)
    trace = np.rad2deg(np.array(trace))
    rates = np.diff(np.r_[-30.0, trace]) / dt
    assert rates.max() <= 30.0 + 1e-9  # never faster than the servo (30°/s)
    # While the error exceeds T · rate_max, the rudder slews at exactly the limit.
    band_deg = P.rudder_time_constant_s * 30.0
    n_slew = int(round((60.0 - band_deg) / 30.0 / dt))
    np.testing.assert_allclose(trace[:n_slew - 1], -30.0 + 30.0 * dt * np.arange(1, n_slew), atol=1e-9)
    assert trace[n_slew - 1] == pytest.approx(30.0 - band_deg, abs=1e-9)
    # Then the first-order tail: after one more T, 63 % of the remaining error is gone.
    n_tail = int(round(P.rudder_time_constant_s / dt))
    assert trace[n_slew - 1 + n_tail] == pytest.approx(30.0 - band_deg * math.exp(-1.0), abs=0.3)
    # A command beyond the mechanical stop saturates at ±30°.
    d = 0.0
    for _ in range(2000):
        d = rudder_step(d, np.deg2rad(80.0), P, dt)
        assert d <= P.rudder_max_rad + 1e-15
    assert d == pytest.approx(P.rudder_max_rad)
    assert rudder_step(np.deg2rad(29.0), np.deg2rad(-200.0), P, 5.0) == pytest.approx(-P.rudder_max_rad)


def _hand_rudder_deg(cmd_deg: float, seconds: float, dt: float = 0.1) -> float:
    """Explicit Euler of the rate-limited first-order lag, by hand."""
    d = 0.0
    for _ in range(int(round(seconds / dt))):
        d += dt * max(-30.0, min(30.0, (cmd_deg - d) / P.rudder_time_constant_s))
    return d


def test_integrator_drives_the_actuator():
    # Through step_boats: 0.5 s of a +30° command from amidships (explicit Euler of the lag at dt = 0.1 s).
    st = BoatState.zeros(1)
    st.nu[0, 0] = 5.0
    sail(st, 0.5, rudder_rad=np.deg2rad(30.0), throttle=P.throttle_for_speed(5.0))
    assert np.rad2deg(st.rudder_rad[0]) == pytest.approx(_hand_rudder_deg(30.0, 0.5), abs=1e-9)
    assert 0.0 < _hand_rudder_deg(30.0, 0.5) < 30.0


# ------------------------------------------------------------------------------------ current
@pytest.mark.parametrize("heading_deg", [0.0, 70.0, -135.0])
def test_drifts_with_current_at_zero_throttle(heading_deg):
    speed, direction = 0.4, np.deg2rad(30.0)
    current = (speed * math.cos(direction), speed * math.sin(direction))
    st = BoatState.zeros(1)
    st.eta[0, 2] = np.deg2rad(heading_deg)
    sail(st, 900.0, current_ne=current)
    before = st.eta[0].copy()
    sail(st, 100.0, current_ne=current)
    drift = (st.eta[0, :2] - before[:2]) / 100.0
    np.testing.assert_allclose(drift, current, atol=5e-3)
    assert speed_over_ground_mps(st)[0] == pytest.approx(speed, abs=5e-3)
    assert st.eta[0, 2] == pytest.approx(before[2], abs=1e-6)  # no yaw from a uniform current


def test_following_current_adds_to_speed_over_ground():
    # At the cruise throttle the boat makes 5 m/s through the water; a 0.5 m/s following current
    # makes 5.5 m/s over the ground.
    st = BoatState.zeros(1)
    st.nu[0, 0] = 5.0
    sail(st, 600.0, throttle=P.throttle_for_speed(5.0), current_ne=(0.5, 0.0))
    assert st.nu[0, 0] == pytest.approx(5.5, abs=0.02)


# ------------------------------------------------------------------------------------ robustness
def test_bounded_state_one_hour_random_rudder_with_disturbances():
    n, decision_s = 8, 0.5
    rng = np.random.default_rng(3)
    st = BoatState.zeros(n)
    st.nu[:, 0] = 5.0
    throttle = np.full(n, P.throttle_for_speed(5.0))
    std = np.tile([300.0, 300.0, 600.0], (n, 1))  # the advanced scenario's waves and gusts
    tau = np.zeros((n, 3))
    current = np.tile([0.35, 0.35], (n, 1))
    cmd = np.zeros(n)
    peak = np.zeros(3)
    for k in range(int(3600 / decision_s)):
        if k % 4 == 0:
            cmd = np.deg2rad(rng.choice(np.arange(-30, 31, 5), n).astype(float))
        tau = gauss_markov_step(tau, std, 5.0, decision_s, rng.standard_normal((n, 3)))
        step_boats(st, cmd, throttle, current, tau, P, substeps=5)
        peak = np.maximum(peak, np.abs(st.nu).max(axis=0))
    assert np.isfinite(st.eta).all() and np.isfinite(st.nu).all() and np.isfinite(st.rudder_rad).all()
    # Envelope: cruise 5 m/s + 0.5 m/s current + gusts; steady full-rudder yaw rate is 0.33 rad/s.
    assert peak[0] < 7.0 and peak[1] < 3.5 and peak[2] < 0.8  # m/s, m/s, rad/s
    assert np.abs(st.rudder_rad).max() <= P.rudder_max_rad + 1e-12
    assert np.all(np.abs(st.eta[:, 2]) <= np.pi)
    assert np.all(speed_over_ground_mps(st) > 1.0)  # still under way, not stalled


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle_rad(np.array([0.0, 3 * np.pi / 2, -3 * np.pi / 2, 7.0])),
                               [0.0, -np.pi / 2, np.pi / 2, 7.0 - 2 * np.pi])
