"""Companion building blocks: PWM mapping, rangefinder decoding, the EKF, mission goals."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.estimator import BoatEKF, EstimatorConfig
from companion.goals import GoalSequence, MissionDownload, Waypoint, waypoints_from_items
from companion.perception import DistanceSensorBank, FanConfig, Perception, ranges_from_obstacle_distance
from companion.protocol import MessageBuilder
from sim.mavlink.rc import ChannelCal, pwm_to_control
from sim.mavlink.rc import rudder_deg_to_pwm as rudder_pwm
from sim.mavlink.rc import throttle_pct_to_pwm as throttle_pwm
from sim.geodesy import DEFAULT_ORIGIN
from sim.vector_env import RUDDER_ACTIONS_DEG

MAV = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def _msg(name: str, *args, **kw):
    m = getattr(MAV, name + "_encode")(*args, **kw)
    return mavlink2.MAVLink(None).decode(bytearray(m.pack(MAV)))


# ------------------------------------------------------------------------------------------------ PWM
def test_rudder_pwm_is_the_nominal_formula_without_dead_zone():
    cal = ChannelCal(dead_zone_us=0)
    for angle in RUDDER_ACTIONS_DEG:
        assert rudder_pwm(angle, cal) == round(1500 + angle / 30.0 * 500)
    assert rudder_pwm(0.0, cal) == 1500 and rudder_pwm(30.0, cal) == 2000 and rudder_pwm(-30.0, cal) == 1000


def test_rudder_pwm_clamps_to_rc1_limits_and_reverses():
    cal = ChannelCal(min_us=1100, max_us=1900, dead_zone_us=0)
    assert rudder_pwm(30.0, cal) == 1900 and rudder_pwm(-30.0, cal) == 1100
    assert rudder_pwm(45.0, ChannelCal()) == 2000
    assert rudder_pwm(10.0, ChannelCal(dead_zone_us=0, reversed=True)) == rudder_pwm(-10.0, ChannelCal(dead_zone_us=0))


def test_pwm_reads_back_as_the_commanded_angle_and_throttle_in_the_simulator():
    # The sim implements ArduPilot's pwm_to_angle_dz_trim (dead zone 30 µs): every rudder command and
    # the cruise throttle must read back within a PWM step of what was meant.
    sim_cal = ChannelCal(1000, 1500, 2000, 30)
    for angle in RUDDER_ACTIONS_DEG:
        assert pwm_to_control(rudder_pwm(angle), sim_cal) * 30.0 == pytest.approx(angle, abs=0.07)
    for pct in (27.67, 50.0, -20.0):
        assert pwm_to_control(throttle_pwm(pct), sim_cal) * 100.0 == pytest.approx(pct, abs=0.22)
    assert throttle_pwm(0.0) == 1500
    reversed_cal = ChannelCal(reversed=True)  # RCn_REVERSED: the same angle comes back through the flip
    for angle in RUDDER_ACTIONS_DEG:
        assert pwm_to_control(rudder_pwm(angle, reversed_cal), reversed_cal) * 30.0 == pytest.approx(angle, abs=0.07)


# --------------------------------------------------------------------------------------- perception
def _obstacle_distance(dist_cm, increment=15.0, offset=-90.0, frame=12, max_cm=3000):
    d = list(dist_cm) + [65535] * (72 - len(dist_cm))
    return _msg("obstacle_distance", 0, 0, d, int(increment), 20, max_cm, increment, offset, frame)


def test_obstacle_distance_maps_one_to_one_onto_the_13_ray_fan():
    cm = [500 + 100 * i for i in range(13)]
    cm[3], cm[7] = 3001, 65535  # nothing seen; unused element (unmeasured, not nothing seen)
    r = ranges_from_obstacle_distance(_obstacle_distance(cm), FanConfig())
    expect = np.array(cm, dtype=float) / 100.0
    expect[3], expect[7] = np.inf, np.nan
    np.testing.assert_allclose(r, expect)


def test_ranges_beyond_the_trained_range_read_nothing_and_north_frames_rotate():
    r = ranges_from_obstacle_distance(_obstacle_distance([4000] * 13, max_cm=5000), FanConfig())
    assert np.isinf(r).all()
    # north-aligned sensor (MAV_FRAME_GLOBAL): obstacle at bearing 90° true, boat heading 90° → dead ahead
    cm = [3001] * 24
    cm[6] = 800  # element 6 at 6·15° = 90°
    r = ranges_from_obstacle_distance(_obstacle_distance(cm, offset=0.0, frame=0), FanConfig(), heading_deg=90.0)
    assert r[6] == pytest.approx(8.0) and np.isinf(np.delete(r, 6)).all()
    assert ranges_from_obstacle_distance(_obstacle_distance(cm, offset=0.0, frame=0), FanConfig()) is None


def test_finer_sensor_takes_the_nearest_return_within_each_ray_sector():
    cm = [3001] * 37  # 5° steps from −90° to +90°
    cm[19] = 1200  # +5°: inside the sector of the 0° ray (±7.5°)
    cm[20] = 900  # +10°: sector of the +15° ray
    r = ranges_from_obstacle_distance(_obstacle_distance(cm, increment=5.0), FanConfig())
    assert r[6] == pytest.approx(12.0) and r[7] == pytest.approx(9.0)
    assert np.isinf(np.delete(r, [6, 7])).all()


def _distance_sensor(orientation: int, current_cm: int, max_cm: int = 3000):
    return _msg("distance_sensor", 0, 20, max_cm, current_cm, 0, 10 + orientation, orientation, 0)


FORWARD_ORIENTATIONS = (6, 7, 0, 1, 2)  # yaw 270°, 315°, 0°, 45°, 90°: the sectors of a 180° fan


def test_distance_sensor_fallback_fills_the_45_degree_sectors():
    bank = DistanceSensorBank()
    for o in FORWARD_ORIENTATIONS:
        bank.add(_distance_sensor(o, 3000), 0.0)  # nothing seen: current = max_distance
    bank.add(_distance_sensor(0, 600), 0.0)  # forward, 6 m
    r, measured_s = bank.rays(FanConfig(), 0.2, 0.5)
    bearings = FanConfig().bearings_deg
    assert np.all(r[np.abs(bearings) <= 22.5] == 6.0)
    assert np.isinf(r[np.abs(bearings) > 22.5]).all()
    assert np.all(measured_s == 0.0)
    assert np.isnan(bank.rays(FanConfig(), 0.6, 0.5)[0]).all()  # stale


def test_perception_prefers_obstacle_distance_and_goes_stale():
    p = Perception(FanConfig(), 0.5)
    p.handle_obstacle_distance(_obstacle_distance([1000] * 13), 1.0, None)
    for o in FORWARD_ORIENTATIONS:
        p.handle_distance_sensor(_distance_sensor(o, 300), 1.2)
    assert p.ranges(1.3)[6] == pytest.approx(10.0)
    assert p.ranges(1.6)[6] == pytest.approx(3.0)  # obstacle distance stale: distance sensors
    assert p.ranges(1.8) is None and p.problem(1.8) == "rangefinder 0.6s old"
    assert p.last_update_s() == pytest.approx(1.2)


def test_a_ray_no_sensor_measures_is_no_fan_not_open_water():
    # a 120° lidar (elements −60° … +60°) leaves the fan's outer rays unmeasured: no fan, and why
    p = Perception(FanConfig(), 0.5)
    p.handle_obstacle_distance(_obstacle_distance([65535] * 2 + [3001] * 9 + [65535] * 2), 1.0, None)
    assert p.ranges(1.1) is None and p.problem(1.1) == "fan lacks 4/13 rays"
    assert p.last_update_s() == -np.inf  # the fan as a whole was never measured: stale from the start
    # a single forward DISTANCE_SENSOR does not make up the rest of the fan once OBSTACLE_DISTANCE stops
    p = Perception(FanConfig(), 0.5)
    p.handle_obstacle_distance(_obstacle_distance([3001] * 13), 1.0, None)
    p.handle_distance_sensor(_distance_sensor(0, 3000), 1.4)
    assert p.ranges(1.45) is not None
    assert p.ranges(1.6) is None and p.problem(1.6) == "rangefinder 0.6s old"
    assert p.age_s(1.6) == pytest.approx(0.6)  # the failsafe's age is the stalest ray's, not the newest reading's
    # two sensors each covering half the fan make one fan together
    p = Perception(FanConfig(), 0.5)
    p.handle_obstacle_distance(_obstacle_distance([3001] * 7 + [65535] * 6), 1.0, None)
    assert p.ranges(1.0) is None
    p.handle_obstacle_distance(_obstacle_distance([65535] * 7 + [800] * 6), 1.1, None)
    np.testing.assert_allclose(p.ranges(1.2), [np.inf] * 7 + [8.0] * 6)


def test_every_reason_for_no_fan_fits_a_statustext_in_each_message_that_carries_it():
    p = Perception(FanConfig(), 0.5)
    p.handle_obstacle_distance(_obstacle_distance([3001] * 1 + [65535] * 12), 1.0, None)
    reasons = [p.problem(1.1), p.problem(9.5)]  # "fan lacks 12/13 rays", "rangefinder 8.5s old"
    p.handle_obstacle_distance(_obstacle_distance([2901] * 13, max_cm=2900), 10.0, None)
    reasons.append(p.problem(10.1))  # "fan max 29 m < 30 m"
    assert None not in reasons
    for why in reasons:  # the companion's STATUSTEXTs, "UANOA: " first; 50 characters in MAVLink
        for text in (f"UANOA: not steering: {why}", f"UANOA: failsafe: {why}, HOLD", f"UANOA: dry run: failsafe: {why}"):
            assert len(text) <= 50, text


def test_nothing_seen_by_a_short_sensor_is_not_open_water_to_the_trained_range():
    p = Perception(FanConfig(), 0.5)  # trained on 30 m
    cm = [1201] * 13
    cm[6] = 500  # one obstacle within the sensor's 12 m
    p.handle_obstacle_distance(_obstacle_distance(cm, max_cm=1200), 1.0, None)
    assert p.ranges(1.1) is None and p.problem(1.1) == "fan max 12 m < 30 m"
    assert p.obstacle_ranges[6] == pytest.approx(5.0)  # its returns are still read
    bank = DistanceSensorBank()
    for o in FORWARD_ORIENTATIONS:
        bank.add(_distance_sensor(o, 1200, max_cm=1200), 0.0)
    assert np.isnan(bank.rays(FanConfig(), 0.1, 0.5)[0]).all()
    # a sensor reaching beyond the fan reads as the fan: its far returns are nothing seen
    p.handle_obstacle_distance(_obstacle_distance([4000] * 13, max_cm=5000), 2.0, None)
    assert np.isinf(p.ranges(2.1)).all() and p.problem(2.1) is None


# ---------------------------------------------------------------------------------------------- EKF
def _circle(t: np.ndarray, speed: float = 5.0, rate: float = 0.1):
    psi = rate * t
    n = speed / rate * np.sin(psi)
    e = speed / rate * (1 - np.cos(psi))
    return n, e, psi


def _run_ekf(ekf: BoatEKF, t: np.ndarray, rng: np.random.Generator, gnss_std: float = 1.0):
    n, e, psi = _circle(t)
    errors = []
    for k, tk in enumerate(t):
        z = np.array([n[k], e[k]]) + gnss_std * rng.standard_normal(2)
        ekf.update_position(z, tk)
        ekf.update_heading(psi[k] + np.deg2rad(2.0) * rng.standard_normal(), tk)
        ekf.update_yaw_rate(0.1 + 0.01 * rng.standard_normal(), tk)
        v = 5.0 * np.array([np.cos(psi[k]), np.sin(psi[k])]) + 0.2 * rng.standard_normal(2)
        ekf.update_velocity(v[0], v[1], tk)
        errors.append(np.hypot(*(ekf.position_ne() - [n[k], e[k]])))
    return np.array(errors)


def test_ekf_converges_on_a_turning_boat_better_than_the_raw_gnss():
    rng = np.random.default_rng(0)
    ekf = BoatEKF(EstimatorConfig(gnss_std_m=1.0))
    t = np.arange(0.0, 30.0, 0.1)
    err = _run_ekf(ekf, t, rng)
    late = err[len(t) // 2:]
    assert np.sqrt(np.mean(late ** 2)) < 0.6  # raw GNSS RMS error is 1.41 m
    n, e, psi = _circle(t[-1:])
    assert abs((ekf.heading_rad() - psi[0] + np.pi) % (2 * np.pi) - np.pi) < np.deg2rad(2.0)
    assert ekf.speed_mps() == pytest.approx(5.0, abs=0.3)


def test_ekf_rejects_a_50_m_gnss_jump_and_accepts_a_lasting_one_after_the_reset_time():
    rng = np.random.default_rng(1)
    ekf = BoatEKF(EstimatorConfig(gnss_std_m=1.0, gnss_reset_after_s=3.0))
    t = np.arange(0.0, 20.0, 0.1)
    _run_ekf(ekf, t, rng)
    tj = t[-1] + 0.1
    ekf.predict_to(tj)
    before = ekf.position_ne()
    n, e, _ = _circle(np.array([tj]))
    assert not ekf.update_position(np.array([n[0] + 50.0, e[0]]), tj)
    assert ekf.rejected["position"] >= 1
    assert np.hypot(*(ekf.position_ne() - before)) < 1e-9
    # the jump stays for 1 s: still rejected, the estimate keeps to the truth by dead reckoning
    for tk in np.arange(tj + 0.1, tj + 1.0, 0.1):
        n, e, _ = _circle(np.array([tk]))
        assert not ekf.update_position(np.array([n[0] + 50.0, e[0]]), tk)
    assert np.hypot(*(ekf.position_ne() - [n[0], e[0]])) < 1.5
    # a jump that lasts past gnss_reset_after_s is believed
    for tk in np.arange(tj + 1.0, tj + 3.5, 0.1):
        n, e, _ = _circle(np.array([tk]))
        ekf.update_position(np.array([n[0] + 50.0, e[0]]), tk)
    assert np.hypot(*(ekf.position_ne() - [n[0] + 50.0, e[0]])) < 2.0


def test_ekf_heading_wraps_through_north():
    ekf = BoatEKF()
    ekf.initialise(np.zeros(2), 0.0, np.deg2rad(359.0), 0.0, heading_known=True)
    for k in range(1, 20):
        ekf.update_heading(np.deg2rad(1.0), 0.1 * k)
    assert abs(np.rad2deg(ekf.heading_rad()) - 1.0) < 0.5


# -------------------------------------------------------------------------------------------- goals
def _item(seq, n, e, command=16, radius=0.0, frame=6):
    lat, lon = DEFAULT_ORIGIN.to_latlon_e7(n, e)
    return _msg("mission_item_int", 255, 191, seq, frame, command, 0, 1, 0.0, radius, 0.0, 0.0, lat, lon, 0.0, 0)


def test_waypoints_skip_home_and_non_navigation_items_and_take_param2_as_radius():
    items = [_item(0, 0, 0), _item(1, 50, 0), _item(2, 0, 0, command=178), _item(3, 50, 50, radius=8.0)]
    wps = waypoints_from_items(items, 5.0)
    assert [w.seq for w in wps] == [1, 3] and [w.radius_m for w in wps] == [5.0, 8.0]
    seq = GoalSequence(wps, DEFAULT_ORIGIN.to_ne)
    np.testing.assert_allclose(seq.current_ne(), [50, 0], atol=0.02)
    assert seq.reached(np.array([46.0, 0.0])) and not seq.reached(np.array([44.0, 0.0]))
    seq.advance()
    assert seq.current.seq == 3 and not seq.finished
    seq.advance()
    assert seq.finished and seq.current_ne() is None


def test_mission_download_walks_the_protocol_and_retries():
    sent = []
    d = MissionDownload(MessageBuilder(), 1, 1, sent.append, 0.0, retry_s=1.0, max_retries=2)
    assert sent[-1].get_type() == "MISSION_REQUEST_LIST"
    d.tick(1.1)
    assert [m.get_type() for m in sent] == ["MISSION_REQUEST_LIST"] * 2
    d.handle(_msg("mission_count", 255, 191, 2, 0), 1.2)
    assert sent[-1].get_type() == "MISSION_REQUEST_INT" and sent[-1].seq == 0
    d.handle(_item(1, 5, 5), 1.3)  # out of order: ignored
    d.handle(_item(0, 0, 0), 1.3)
    assert sent[-1].seq == 1
    d.handle(_item(1, 5, 5), 1.4)
    assert d.done and sent[-1].get_type() == "MISSION_ACK" and [m.seq for m in d.items] == [0, 1]
    d2 = MissionDownload(MessageBuilder(), 1, 1, sent.append, 0.0, retry_s=1.0, max_retries=2)
    for t in (1.1, 2.2, 3.3):
        d2.tick(t)
    assert d2.failed


def test_waypoint_equality_detects_mission_changes():
    # the companion re-reads the mission and keeps its progress only when the waypoints are equal
    a = [Waypoint(1, 63.0, 10.0, 5.0)]
    assert GoalSequence(a, DEFAULT_ORIGIN.to_ne).waypoints == [Waypoint(1, 63.0, 10.0, 5.0)]
    assert GoalSequence(a, DEFAULT_ORIGIN.to_ne).waypoints != [Waypoint(1, 63.0, 10.1, 5.0)]
    assert a != [Waypoint(1, 63.0, 10.0, 7.0)]  # a new radius is a change too


def test_an_edited_mission_resumes_after_the_waypoints_it_starts_with_that_were_reached():
    from companion.goals import GoalSequence, Waypoint

    def seq(*points):
        return GoalSequence([Waypoint(i + 1, lat, lon, 10.0) for i, (lat, lon) in enumerate(points)],
                            lambda lat, lon: (lat * 1e5, lon * 1e5))

    old = seq((1.0, 1.0), (2.0, 2.0), (3.0, 3.0))
    old.advance(), old.advance()  # two reached
    appended, moved_first, shorter = seq((1.0, 1.0), (2.0, 2.0), (3.0, 3.0), (4.0, 4.0)), \
        seq((1.5, 1.0), (2.0, 2.0), (3.0, 3.0)), seq((1.0, 1.0))
    for new, index in ((appended, 2), (moved_first, 0), (shorter, 1)):
        new.resume_after(old)
        assert new.index == index
    assert shorter.finished  # its only waypoint was reached already
