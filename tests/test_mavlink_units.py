"""Unit tests of the MAVLink simulator's parts (no subprocess): geodesy, RC mapping, parameters,
stream scheduling, framing, the mission protocol, episode statistics, the plant's map parity with
the training env, vehicle mode flags and the OBSTACLE_DISTANCE encoding."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.env import USVNavEnv
from sim.geodesy import METRES_PER_DEG_LAT, GeoOrigin, parse_origin
from sim.mavlink import mission as ms
from sim.mavlink import streams as st
from sim.mavlink import vehicle as vh
from sim.mavlink.autopilot import RoverSitl, SitlConfig
from sim.mavlink.commands import ACCEPTED, DENIED, FAILED, Command
from sim.mavlink.episode import EpisodeRecorder
from sim.mavlink.links import split_frames
from sim.mavlink.params import INT8, INT16, REAL32, ParamDef, ParamStore, coerce, read_parm_file
from sim.mavlink.plant import Plant
from sim.mavlink.rc import (RcInput, control_to_pwm, pwm_to_control, pwm_to_rudder_deg, rudder_deg_to_pwm,
                            throttle_pct_to_pwm)
from sim.scenario import load_scenario
from sim.sensors import laser_ranges
from sim.vector_env import RUDDER_ACTIONS_DEG
from sitl_helpers import OPEN_WATER


# ------------------------------------------------------------------------------------- geodesy
def test_geodesy_round_trip_and_scale():
    o = GeoOrigin(63.4445, 10.376, 12.0)
    north, east = np.array([0.0, 140.0, -35.5]), np.array([0.0, -80.0, 150.25])
    lat, lon = o.to_latlon(north, east)
    n2, e2 = o.to_ne(lat, lon)
    np.testing.assert_allclose(n2, north, atol=1e-9)
    np.testing.assert_allclose(e2, east, atol=1e-9)
    # one degree of latitude is about 111.3 km; a degree of longitude shrinks with cos(latitude)
    assert METRES_PER_DEG_LAT == pytest.approx(111_319.5, rel=1e-4)
    lat1, lon1 = o.to_latlon(0.0, 1000.0)
    assert lat1 == o.lat_deg
    assert (lon1 - o.lon_deg) * METRES_PER_DEG_LAT * math.cos(math.radians(o.lat_deg)) == pytest.approx(1000.0)
    # integer MAVLink coordinates: 1e-7 deg is about 1 cm
    n3, e3 = o.from_latlon_e7(*o.to_latlon_e7(123.4, -56.7))
    assert abs(n3 - 123.4) < 0.012 and abs(e3 + 56.7) < 0.012
    assert parse_origin("63.5,10.25") == GeoOrigin(63.5, 10.25, 0.0)
    with pytest.raises(ValueError):
        parse_origin("95,10")


# ------------------------------------------------------------------------------------------ RC
def test_rc_mapping_has_ardupilots_dead_zone_and_inverts_exactly():
    assert pwm_to_control(1500) == 0.0
    assert pwm_to_control(1530) == 0.0 and pwm_to_control(1470) == 0.0  # dead zone 30 µs
    assert pwm_to_control(2000) == 1.0 and pwm_to_control(1000) == -1.0
    assert pwm_to_control(2500) == 1.0 and pwm_to_control(0) == -1.0  # clamped
    assert pwm_to_control(1765) == pytest.approx(0.5)
    assert throttle_pct_to_pwm(0) == 1500
    for deg in RUDDER_ACTIONS_DEG:
        assert pwm_to_rudder_deg(rudder_deg_to_pwm(deg)) == pytest.approx(deg, abs=0.07)
    assert rudder_deg_to_pwm(30) == 2000 and rudder_deg_to_pwm(-30) == 1000
    assert control_to_pwm(0.25) > 1530 > 1500 > 1470 > control_to_pwm(-0.25)


def test_rc_override_field_semantics_and_expiry():
    rc = RcInput()
    fields = [1800, 65535, 1700] + [65535] * 5 + [0] * 10
    rc.apply_override(fields, now_s=10.0)
    assert rc.value_us(1) == 1800 and rc.value_us(3) == 1700 and rc.value_us(2) == 1500
    rc.apply_override([65535, 65535, 0] + [65535] * 5 + [1200, 65535, 65534] + [0] * 7, now_s=11.0)
    assert rc.value_us(1) == 1800  # 65535: leave unchanged
    assert rc.value_us(3) == 1500  # 0: release to the radio
    assert rc.value_us(9) == 1200 and rc.value_us(10) == 1500  # ch9+: 65535 leaves, 65534 releases
    assert rc.expire(12.9, 3.0) == []
    assert rc.expire(13.1, 3.0) == [0]  # ch1 set at 10.0 expires after 3 s
    assert rc.value_us(1) == 1500 and rc.value_us(9) == 1200
    assert rc.expire(1e6, -1.0) == [] and rc.value_us(9) == 1200  # −1: never expires
    assert rc.value_us(9, overrides_enabled=False) == 1500  # RC_OVERRIDE_TIME 0 disables overrides


def test_without_radio_frames_a_lapsed_override_holds_its_last_value():
    # RC_Channels::read_input updates the channels only on new input: with no radio frames nothing
    # replaces a lapsed override, so the boat keeps its last rudder and throttle (until a failsafe)
    rc = RcInput()
    rc.apply_override([1800, 65535, 1700] + [65535] * 5 + [0] * 10, now_s=10.0)
    assert rc.expire(13.1, 3.0, radio_frames=False) == [0, 2]
    assert not rc.any_override() and rc.value_us(1) == 1800 and rc.value_us(3) == 1700
    rc.apply_override([0, 65535, 65535] + [65535] * 5 + [0] * 10, now_s=14.0)  # a release is new input
    assert rc.value_us(1) == 1500 and rc.value_us(3) == 1700
    rc.expire(14.1, 3.0, radio_frames=True)  # the radio is back: its values rule
    assert rc.value_us(3) == 1500


# -------------------------------------------------------------------------------------- params
def test_params_coercion_limits_and_file_round_trip(tmp_path):
    # AP_Param::set_float: 0.01 away from zero, clamped, truncated
    assert coerce(3.6, INT8) == 3.0 and coerce(3.995, INT8) == 4.0 and coerce(-3.995, INT8) == -4.0
    assert coerce(500, INT8) == 127.0 and coerce(-70000, INT16) == -32768.0
    assert coerce(0.1, REAL32) == float(np.float32(0.1))
    path = tmp_path / "sitl.parm"
    store = ParamStore([ParamDef("A_INT", 3, INT8, 0, 10), ParamDef("B_FLOAT", 1.5), ParamDef("C_KEEP", 7, INT16)],
                       path=path)
    assert store.names == ["A_INT", "B_FLOAT", "C_KEEP"] and store.index("B_FLOAT") == 1
    assert store.set("A_INT", 42.0) == 10.0  # clamped to the declared range
    assert store.set("B_FLOAT", 0.1) == pytest.approx(0.1)
    with pytest.raises(ValueError):
        store.set("B_FLOAT", float("nan"))
    assert store["B_FLOAT"] == pytest.approx(0.1)
    assert read_parm_file(path) == {"A_INT": 10.0, "B_FLOAT": pytest.approx(0.1)}  # only set values stored
    path.write_text(path.read_text() + "UNKNOWN_P,4\nC_KEEP   9  # whitespace form\n")
    again = ParamStore([ParamDef("A_INT", 3, INT8, 0, 10), ParamDef("B_FLOAT", 1.5), ParamDef("C_KEEP", 7, INT16)],
                       path=path)
    applied, warnings = again.load()
    assert applied == 3 and any("UNKNOWN_P" in w for w in warnings)
    assert again["A_INT"] == 10 and again["C_KEEP"] == 9 and again["B_FLOAT"] == pytest.approx(0.1)


def test_default_params_cover_the_spec():
    store = ParamStore()
    for name in ("FRAME_CLASS", "SYSID_THISMAV", "SYSID_MYGCS", "RC_OVERRIDE_TIME", "RC1_MIN", "RC1_TRIM", "RC1_MAX",
                 "RC3_MIN", "RC3_TRIM", "RC3_MAX", "FS_THR_ENABLE", "FS_TIMEOUT", "FS_ACTION", "CRUISE_SPEED",
                 "CRUISE_THROTTLE", "SIM_SPEEDUP"):
        assert name in store, name
    assert store["FRAME_CLASS"] == 2 and store["SYSID_MYGCS"] == 255 and store["RC_OVERRIDE_TIME"] == 3.0
    # CRUISE_THROTTLE holds CRUISE_SPEED = 5 m/s in calm water (steady surge force of the Viknes 830)
    from sim.boat import BoatParams
    p = BoatParams()
    assert store["CRUISE_THROTTLE"] / 100 * p.surge_force_max_n == pytest.approx(p.steady_surge_force_n(5.0), rel=1e-3)


# ------------------------------------------------------------------------------------- streams
def _count(sched: st.StreamSchedule, msgid: int, t_end: float, dt: float = 0.01) -> int:
    return sum(msgid in sched.due(t) for t in np.arange(0.0, t_end, dt))


def test_a_link_starts_at_its_channels_group_rates():
    s = st.StreamSchedule({st.POSITION: 5, st.EXTRA1: 0})
    assert s.interval_us(st.GLOBAL_POSITION_INT) == s.interval_us(st.LOCAL_POSITION_NED) == 200_000
    assert s.interval_us(st.ATTITUDE) == -1 and s.interval_us(st.VFR_HUD) == 1_000_000  # unnamed: 1 Hz
    assert st.StreamSchedule({st.EXTRA2: 400}).interval_us(st.VFR_HUD) == 20_000  # at most 50 Hz
    assert st.rate_param(3, st.EXTENDED_STATUS) == "SR3_EXT_STAT"
    assert st.data_stream_ids(0) == list(st.SR_SUFFIX) and st.data_stream_ids(7) == []
    assert st.data_stream_ids(st.RAW_SENSORS) == [st.RAW_SENSORS]  # kept, though no message of it is sent here
    # GCS_MAVLINK::handle_request_data_stream: start_stop 1 starts, 0 stops, anything else is ignored
    assert st.request_rate_hz(4, 1) == 4.0 and st.request_rate_hz(4, 0) == 0.0 and st.request_rate_hz(4, 2) is None
    assert st.request_rate_hz(200, 1) == st.MAX_RATE_HZ


def test_set_and_save_if_changed_writes_the_file_once(tmp_path):
    path = tmp_path / "p.parm"
    store = ParamStore(path=path)
    assert store.set_and_save_if_changed({"SR0_POSITION": 1, "SR0_EXTRA1": 1}) == [] and not path.exists()
    assert store.set_and_save_if_changed({"SR0_POSITION": 4.2, "SR0_EXTRA1": 1, "SR1_EXTRA2": 99}) == \
        ["SR0_POSITION", "SR1_EXTRA2"]
    assert store["SR0_POSITION"] == 4 and store["SR1_EXTRA2"] == 50  # INT16, range 0-50 Hz
    assert read_parm_file(path) == {"SR0_POSITION": 4.0, "SR1_EXTRA2": 50.0}
    with pytest.raises(ValueError):
        store.set_and_save_if_changed({"SR0_EXTRA3": float("nan")})


def test_stream_rates_groups_and_intervals():
    s = st.StreamSchedule()
    assert _count(s, st.ATTITUDE, 10.0) == 10  # groups default to 1 Hz
    s = st.StreamSchedule()
    s.request_data_stream(st.POSITION, 4, 0.0)
    assert _count(s, st.GLOBAL_POSITION_INT, 10.0) == 40 and _count(st.StreamSchedule(), st.SYS_STATUS, 10.0) == 10
    assert s.set_interval(st.GLOBAL_POSITION_INT, 100_000, 0.0) and s.interval_us(st.GLOBAL_POSITION_INT) == 100_000
    assert s.set_interval(st.GLOBAL_POSITION_INT, 0, 0.0)  # 0: back to its group's rate, not to 1 Hz
    assert s.interval_us(st.GLOBAL_POSITION_INT) == 250_000
    assert s.set_interval(st.ATTITUDE, 0, 0.0) and s.interval_us(st.ATTITUDE) == 1_000_000
    s.request_data_stream(0, 0, 0.0)  # all off
    assert s.next_time() is None and all(s.intervals[m] is None for g in st.GROUPS.values() for m in g)
    assert s.set_interval(st.ATTITUDE, 200_000, 0.0) and s.interval_us(st.ATTITUDE) == 200_000
    assert s.set_interval(st.ATTITUDE, 0, 0.0) and s.interval_us(st.ATTITUDE) == -1  # its group is off
    assert not s.set_interval(330, 1000, 0.0)  # OBSTACLE_DISTANCE is the fan's, not a stream of the autopilot
    assert not s.set_interval(9999, 1000, 0.0)
    # a stalled loop does not produce a burst afterwards
    s = st.StreamSchedule()
    s.due(0.0)
    assert s.due(5.0).count(st.ATTITUDE) == 1 and st.ATTITUDE not in s.due(5.5)


# ------------------------------------------------------------------------------------- framing
def _frame(msg, sysid: int = 255) -> bytes:
    return msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190))


def test_split_frames_recovers_good_messages_from_noise_and_corrupt_frames():
    rx = mavlink.MAVLink(None)
    good = _frame(mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS", -1))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytes([0xFD, 4, 0, 0, 0, 255, 190, 0xDE, 0xBC, 0x0A, 1, 2, 3, 4, 0x11, 0x22])
    rng = np.random.default_rng(3)
    noise = bytes(rng.integers(0, 256, 500, dtype=np.uint8))
    buf = bytearray(noise + good + bytes(bad_crc) + unknown + good)
    msgs, consumed, junk, bad = split_frames(rx, buf)
    assert [m.get_type() for m in msgs][-2:] == ["PARAM_REQUEST_READ", "PARAM_REQUEST_READ"]
    assert junk >= len(bad_crc) + len(unknown) and bad >= 2
    # a header that promises a long frame must not hold back the good message behind it
    stuck = bytearray(bytes([0xFD, 250, 0, 0, 0, 1, 1, 0, 0, 0]) + good)
    msgs, consumed, junk, _ = split_frames(rx, stuck)
    assert [m.get_type() for m in msgs] == ["PARAM_REQUEST_READ"] and consumed == len(stuck)
    # a frame cut in two waits for its second half
    half = bytearray(good[:7])
    msgs, consumed, _, _ = split_frames(rx, half)
    assert msgs == [] and consumed == 0


# ------------------------------------------------------------------------------------- mission
class FakeLink:
    def __init__(self, name="a"):
        self.id, self.name, self.sent = name, name, []

    def send(self, msg):
        self.sent.append(msg)

    def of(self, kind):
        return [m for m in self.sent if m.get_type() == kind]


def _item(seq: int, lat_e7: int = 634450000, lon_e7: int = 103760000):
    m = mavlink.MAVLink_mission_item_int_message(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, lat_e7 + seq, lon_e7, 0, 0)
    m._header = mavlink.MAVLink_header(73, srcSystem=255, srcComponent=190)
    return m


def _msg(m, sysid: int = 255):
    m._header = mavlink.MAVLink_header(m.id, srcSystem=sysid, srcComponent=190)
    return m


def _protocol():
    store = ms.MissionStore()
    home = ms.MissionItem(0, 0, 16, x=1, y=2)
    changed = []
    proto = ms.MissionProtocol(store, lambda link, msg: link.send(msg), lambda: home, lambda: changed.append(1))
    return store, proto, changed


def test_mission_upload_download_and_errors():
    store, proto, changed = _protocol()
    a, b = FakeLink("a"), FakeLink("b")
    proto.handle(a, _item(0), 0.0)  # no transfer runs: GCS_MAVLINK::handle_mission_item answers ERROR
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_ERROR and store.mission == []
    proto.handle(a, _msg(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    assert a.of("MISSION_REQUEST_INT")[-1].seq == 0
    proto.handle(b, _msg(mavlink.MAVLink_mission_count_message(1, 1, 2, 0), sysid=200), 0.1)
    assert b.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_DENIED  # another client is uploading
    proto.handle(b, _msg(_item(0), sysid=200), 0.15)  # nor may it send the uploader's items
    assert len(b.of("MISSION_ACK")) == 2 and b.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_DENIED
    proto.handle(a, _item(0), 0.2)
    proto.handle(a, _item(2), 0.3)  # out of order
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert a.of("MISSION_REQUEST_INT")[-1].seq == 1
    proto.tick(1.5)  # no progress for > 1 s: asked again
    assert a.of("MISSION_REQUEST_INT")[-1].seq == 1 and len(a.of("MISSION_REQUEST_INT")) == 4
    proto.handle(a, _item(1), 1.6)
    proto.handle(a, _item(2), 1.7)
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_ACCEPTED and changed == [1]
    assert [it.x for it in store.mission] == [634450000, 634450001, 634450002]
    assert [m.text for m in a.of("STATUSTEXT")] == ["Flight plan received"] and not b.of("STATUSTEXT")
    # download: item 0 is the current home
    proto.handle(b, _msg(mavlink.MAVLink_mission_request_list_message(1, 1, 0)), 2.0)
    assert b.of("MISSION_COUNT")[-1].count == 3
    proto.handle(b, _msg(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0)), 2.0)
    assert (b.of("MISSION_ITEM_INT")[-1].x, b.of("MISSION_ITEM_INT")[-1].y) == (1, 2)
    proto.handle(b, _msg(mavlink.MAVLink_mission_request_message(1, 1, 2, 0)), 2.0)  # old clients
    assert b.of("MISSION_ITEM")[-1].x == pytest.approx(63.4450002)
    proto.handle(b, _msg(mavlink.MAVLink_mission_request_int_message(1, 1, 7, 0)), 2.0)
    assert b.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_a_gcs_using_the_float_messages_is_warned_once_per_mission_type_as_ardupilot_does():
    warnings, home = [], ms.MissionItem(0, 0, 16, x=1, y=2)
    proto = ms.MissionProtocol(ms.MissionStore(), lambda link, msg: link.send(msg), lambda: home, lambda: None,
                               warnings.append)
    a = FakeLink()
    for mission_type in (0, 0, 1):
        proto.handle(a, _msg(mavlink.MAVLink_mission_request_message(1, 1, 0, mission_type)), 0.0)
    proto.handle(a, _msg(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0)), 0.0)
    # once for the mission; the fence list is empty, so its request is an error and not served
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert warnings == [ms.LEGACY_WARNINGS["MISSION_REQUEST"]] and len(a.of("MISSION_ITEM")) == 2
    warnings.clear()
    proto.handle(a, _msg(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    for seq in (0, 1):
        proto.handle(a, _msg(mavlink.MAVLink_mission_item_message(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, 63.4, 10.3, 0,
                                                                  0)), 0.1)
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_ACCEPTED
    assert warnings == [ms.LEGACY_WARNINGS["MISSION_ITEM"]]


def test_mission_upload_timeout_disconnect_and_bad_item_keep_the_old_mission():
    store, proto, _ = _protocol()
    a = FakeLink()
    store.replace(0, [ms.MissionItem(0, 0, 16), ms.MissionItem(1, 3, 16, x=5, y=6)])
    proto.handle(a, _msg(mavlink.MAVLink_mission_count_message(1, 1, 4, 0)), 0.0)
    proto.handle(a, _item(0), 0.5)
    proto.tick(9.0)  # 8.5 s without progress
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert [(m.severity, m.text) for m in a.of("STATUSTEXT")] == [(4, "Mission upload timeout")]
    assert [it.x for it in store.mission] == [0, 5]
    proto.handle(a, _msg(mavlink.MAVLink_mission_count_message(1, 1, 4, 0)), 10.0)
    proto.handle(a, _item(0), 10.1)
    proto.link_closed(a)
    assert proto.uploads == {} and [it.x for it in store.mission] == [0, 5]
    proto.handle(a, _msg(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), 11.0)
    proto.handle(a, _item(0), 11.1)
    proto.handle(a, _item(1, lat_e7=2_000_000_000), 11.2)  # latitude 200°
    assert a.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert [it.x for it in store.mission] == [0, 5]


# ------------------------------------------------------------------------------ plant and episode
@pytest.mark.parametrize("seed", [0, 7])
def test_plant_map_equals_the_training_envs_map(seed):
    env = USVNavEnv("primary")
    env.reset(seed=seed)
    w_env = env.world
    plant = Plant(load_scenario("primary"), seed)
    w = plant.world
    np.testing.assert_array_equal(w.start_ne_m, w_env.start_ne_m)
    np.testing.assert_array_equal(w.goal_ne_m, w_env.goal_ne_m)
    assert w.start_heading_rad == w_env.start_heading_rad
    np.testing.assert_array_equal(w.circles, w_env.circles)
    assert len(w.polygons) == len(w_env.polygons)
    for a, b in zip(w.polygons, w_env.polygons):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(plant.current_mean, env.core.current_mean)
    np.testing.assert_array_equal(plant.tau_env_std, env.core.tau_env_std)
    # episode k is the env's map of seed + k
    env.reset(seed=seed + 1)
    plant.new_episode(1)
    np.testing.assert_array_equal(plant.world.goal_ne_m, env.world.goal_ne_m)


def test_plant_senses_with_the_scenarios_beams():
    """The MAVLink sim sweeps the scenario's 15° beams, as the training env does, not ideal rays."""
    plant = Plant(load_scenario("advanced"), 3)
    assert plant.sensors.laser_beam_width_deg == 15.0
    north, east, radius = plant.world.circles[0]
    bearing = math.radians(7.5)  # the circle's centre midway between the bow ray and the next one
    dist = 2.0 * radius / math.sin(math.radians(7.5))  # far enough that it fits between the two rays
    plant.state.eta[0] = [north - dist * math.cos(bearing), east - dist * math.sin(bearing), 0.0]
    plant.measure_laser(noise=False)
    beams = laser_ranges(plant.sensors, plant.state.eta, plant.circles, plant.segments)[0]
    rays = laser_ranges(replace(plant.sensors, laser_beam_width_deg=0.0), plant.state.eta, plant.circles,
                        plant.segments)[0]
    np.testing.assert_array_equal(plant.ranges_m, beams)
    assert beams[6] < rays[6] and beams[7] < rays[7]  # both beams see the circle that slips between the rays


def test_episode_recorder_counts_like_the_env():
    r = EpisodeRecorder(step_limit=3, start_ne_m=np.array([0.0, 0.0]), goal_ne_m=np.array([100.0, 0.0]))
    r.start(0.0, np.array([0.0, 0.0, 0.0]))
    commands = [0, 0, 0, 0, 0, 5, 5, 5, 5, 5, 7, 7, 7, 7, 7, -2, -2, -2, -2, -2]  # 5 physics steps per period
    for i, cmd in enumerate(commands[:15]):
        r.after_physics_step(np.array([float(i + 1), 0.0, 0.0]), 5, cmd)
    assert r.steps == 3 and r.switches == 1  # buckets 0, 1, 1 (7° rounds to 5°)
    assert r.sailed_m == pytest.approx(15.0) and r.closest_m == pytest.approx(85.0)
    assert len(r.trajectory) == 4
    assert r.check_end(7.5, collided=False, at_goal=False) == "timeout"
    assert r.result()["outcome"] == "timeout"


# -------------------------------------------------------------------------------- vehicle, telemetry
@pytest.fixture(scope="module")
def core():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    for _ in range(15):
        sim.physics_step()
    return sim


def test_modes_flags_and_arming_rules(core):
    v = core.vehicle
    assert v.mode == vh.MANUAL and v.base_mode == 1 | 64 and v.system_status == 4
    assert v.set_mode(vh.HOLD) and v.base_mode == 1 and v.system_status == 3
    assert v.set_mode(vh.RTL) and v.base_mode == 1 | 8
    assert not v.arm(force=False, gps_ok=True)  # RTL is not armable
    assert ("statustext", (3, "PreArm: Mode not armable")) in v.events
    assert not v.set_mode(vh.FOLLOW) and not v.set_mode(99)
    assert v.set_mode(vh.GUIDED) and v.base_mode == 1 | 8
    assert v.prearm_failure(gps_ok=False) == "GPS 1: Bad fix"
    saved = list(core.missions.mission)
    core.missions.clear(0)
    assert not v.set_mode(vh.AUTO)
    assert ("statustext", (5, "No Mission. Can't set AUTO.")) in v.events
    assert ("statustext", (4, "No such mode 99")) in v.events and ("statustext", (4, "Flight mode change failed")) in v.events
    core.missions.replace(0, saved)
    assert v.set_mode(vh.AUTO) and v.set_mode(vh.MANUAL)
    assert v.prearm_failure(gps_ok=False) is None  # MANUAL and HOLD arm without a GPS fix, as Rover's do
    assert v.arm(force=False, gps_ok=True) and v.base_mode == 1 | 64 | 128
    assert v.disarm()
    v.events.clear()


def test_without_a_position_only_an_armed_boat_is_kept_out_of_the_modes_that_need_one():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    assert sim.telemetry.global_position_int().lat == 0  # before the first fix: 0, 0, as ArduPilot
    for _ in range(15):
        sim.physics_step()
    v = sim.vehicle
    with_fix = sim.telemetry.global_position_int()
    assert with_fix.lat != 0 and sim.telemetry.gps_raw_int().fix_type == 3
    sim.params.set("SIM_GPS_DISABLE", 1)
    sim.physics_step()
    assert not sim.gps_ok
    # ArduPilot sends its last location on without a fix ("we send stale data"); GPS_RAW_INT tells the loss
    lost = sim.telemetry.global_position_int()
    assert (lost.lat, lost.lon, lost.vx, lost.vy) == (with_fix.lat, with_fix.lon, 0, 0)
    assert sim.telemetry.gps_raw_int().fix_type < 3
    assert v.set_mode(vh.GUIDED) and v.set_mode(vh.AUTO) and v.set_mode(vh.ACRO)  # disarmed: Mode::enter skips it
    assert not v.set_mode(vh.LOITER)  # its own _enter needs a stopping point
    assert not v.arm(force=False, gps_ok=sim.gps_ok)  # ACRO needs a velocity estimate
    assert ("statustext", (3, "PreArm: GPS 1: Bad fix")) in v.events
    assert v.set_mode(vh.MANUAL) and v.arm(force=False, gps_ok=sim.gps_ok)
    for mode in (vh.GUIDED, vh.AUTO, vh.ACRO, vh.STEERING, vh.LOITER):
        assert not v.set_mode(mode), vh.MODE_NAMES[mode]
    assert v.set_mode(vh.HOLD) and v.mode == vh.HOLD


def test_goal_mission_and_obstacle_distance_encoding(core):
    w = core.plant.world
    mission = core.missions.mission
    assert len(mission) == 2 and mission[1].command == 16 and mission[1].param2 == w.goal_radius_m
    assert core.origin.from_latlon_e7(mission[1].x, mission[1].y) == pytest.approx(tuple(w.goal_ne_m), abs=0.02)
    # turn the boat towards the buoy at (150, 280) from 20 m west of it: the middle ray sees it
    core.plant.state.eta[0] = [150.0, 256.0, math.pi / 2]
    core.plant.measure_laser(noise=False)
    od = core.telemetry.obstacle_distance()
    assert (od.increment_f, od.angle_offset, od.frame, od.max_distance) == (15.0, -90.0, 12, 3000)
    assert od.distances[6] == 2000  # 24 m to the centre − 4 m radius
    assert od.distances[0] == 3001 and od.distances[12] == 3001 and od.distances[13:] == [65535] * 59
    # DISTANCE_SENSOR: only the sectors that have held an obstacle (send_proximity's ever-valid mask), a
    # clear one at max_distance
    sectors = {m.orientation: m.current_distance for m in core.telemetry.distance_sensor()}
    assert sectors == {0: 2000}
    core.plant.state.eta[0] = [150.0, 256.0, 0.0]  # heading north: the buoy on the starboard beam
    core.plant.measure_laser(noise=False)
    sectors = {m.orientation: m.current_distance for m in core.telemetry.distance_sensor()}
    assert sectors[0] == 3000 and 1900 < sectors[2] < 2100 and set(sectors) <= {0, 1, 2}
    assert all(m.id == 10 + m.orientation and m.max_distance == 3000 for m in core.telemetry.distance_sensor())
    core.plant.state.eta[0] = [150.0, 256.0, -math.pi / 2]  # heading west, the buoy astern: nothing sent
    core.plant.measure_laser(noise=False)
    assert np.isinf(core.plant.ranges_m).all() and core.telemetry.distance_sensor() == []
    core.plant.state.eta[0] = [w.start_ne_m[0], w.start_ne_m[1], w.start_heading_rad]


def test_gnss_noise_follows_the_scenario():
    plant = Plant(load_scenario("primary"), 3)  # gnss_noise_std_m 0.3, compass 1°
    plant.release()
    errors, headings = [], []
    for _ in range(400):
        plant.measure_gnss(noise=True)
        errors.append(plant.gnss_ne_m - plant.position_ne_m)
        headings.append(plant.compass_rad - plant.heading_rad)
    assert np.std(errors) == pytest.approx(0.3, rel=0.15)
    assert np.degrees(np.std(headings)) == pytest.approx(1.0, rel=0.15)
    plant.measure_gnss(noise=False)
    np.testing.assert_array_equal(plant.gnss_ne_m, plant.position_ne_m)


def _sail(sim: RoverSitl, seconds: float, until=None) -> None:
    for _ in range(int(seconds / 0.1)):
        sim.physics_step()
        if until is not None and until():
            return


def test_commands_right_after_the_first_fix_judge_by_the_state_just_reported():
    # The physics step that brings the GNSS lock is followed at once by a GPS_RAW_INT with a 3D fix; a
    # GCS that arms and sets AUTO on that message, before the next control step, must not be refused.
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    while not sim.gps_ok:
        sim.physics_step()
    assert sim.telemetry.gps_raw_int().fix_type == 3
    v = sim.vehicle
    assert v.home_ne is not None
    assert v.arm(force=False, gps_ok=sim.gps_ok) and v.set_mode(vh.AUTO)


def test_guided_rtl_and_auto_steer_straight_to_their_targets():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    v = sim.vehicle
    assert v.set_mode(vh.GUIDED) and v.arm(force=False, gps_ok=sim.gps_ok)
    target = (210.0, 60.0)
    assert v.set_guided_target(target)
    pos = lambda: sim.plant.position_ne_m  # noqa: E731
    hold = sim.params["WP_RADIUS"] + vh.ARRIVAL_MARGIN_M  # "past the finish line" at worst, then it holds
    _sail(sim, 30.0, lambda: v._arrived_at is not None)
    assert v._arrived_at == target and np.hypot(*(pos() - target)) < hold
    _sail(sim, 30.0)
    assert np.hypot(*(pos() - target)) < sim.params["WP_RADIUS"] + vh.REAPPROACH_M and abs(sim.plant.state.nu[0, 0]) < 0.5
    assert v.set_mode(vh.RTL)
    _sail(sim, 60.0, lambda: v._arrived_at is not None)
    assert np.hypot(*(pos() - v.home_ne)) < hold
    # AUTO: a waypoint is reached (MISSION_ITEM_REACHED event), then the goal ends the episode
    lat, lon = sim.origin.to_latlon_e7(150.0, 120.0)
    wp = ms.MissionItem(1, 3, 16, x=lat, y=lon)
    sim.missions.replace(0, [sim._home_item(), wp, sim.goal_mission()[1]])
    sim.vehicle.mission_changed()
    sent = []
    sim.broadcast = sent.append  # what would go out on every link
    assert v.set_mode(vh.AUTO)
    _sail(sim, 120.0, lambda: sim.recorder.outcome is not None)
    reached = [m.seq for m in sent if m.get_type() == "MISSION_ITEM_REACHED"]
    texts = [m.text for m in sent if m.get_type() == "STATUSTEXT"]
    assert reached == [1] and any(t.startswith("Reached waypoint #1") for t in texts)
    assert sim.recorder.outcome == "success" and any(t.startswith("SIM: goal reached") for t in texts)
    assert v.mode == vh.HOLD


def test_collision_ends_the_episode_and_leaves_the_hull_aground(tmp_path):
    import json
    result = tmp_path / "r.json"
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=(), result_json=str(result)))
    sent = []
    sim.broadcast = sent.append
    _sail(sim, 1.5)
    assert sim.vehicle.arm(force=False, gps_ok=sim.gps_ok)  # MANUAL, heading north towards the bound at 300 m
    sim.rc.radio_us[2] = throttle_pct_to_pwm(sim.params["CRUISE_THROTTLE"])  # radio throttle stick at cruise
    _sail(sim, 60.0, lambda: sim.recorder.outcome is not None)
    r = json.loads(result.read_text())
    assert r["outcome"] == "collision" and r["final_ne_m"][0] > 290.0
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("SIM: collision") for m in sent)
    assert sim.vehicle.mode == vh.HOLD and sim.plant.moored
    where = sim.plant.position_ne_m.copy()
    _sail(sim, 5.0)
    np.testing.assert_array_equal(sim.plant.position_ne_m, where)



# ---------------------------------------------------------------- ArduPilot rules: failsafe, speed, missions
def _texts(sent: list) -> list[tuple[int, str]]:
    return [(m.severity, m.text) for m in sent if m.get_type() == "STATUSTEXT"]


def test_radio_failsafe_follows_rovers_failsafe_trigger():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    sent = []
    sim.broadcast = sent.append
    _sail(sim, 1.5)
    v, p = sim.vehicle, sim.params

    def lose_radio(mode: int) -> None:  # SIM_RC_FAIL 1: no radio frames, so bad at once; FS_TIMEOUT 1.5 s
        assert v.set_mode(mode)
        p.set("SIM_RC_FAIL", 1)
        sent.clear()
        _sail(sim, 2.0)

    def radio_back() -> None:
        p.set("SIM_RC_FAIL", 0)
        _sail(sim, 0.2)
        assert not v.failsafe_radio and v.prearm_failure(gps_ok=True) is None

    # no trigger in RTL or HOLD (the arming check still sees the bad radio); leaving them triggers it at once
    for mode in (vh.RTL, vh.HOLD):
        lose_radio(mode)
        assert v.mode == mode and not v.failsafe_radio and _texts(sent) == []
        assert v.prearm_failure(gps_ok=True) == "Radio failsafe on"
        assert v.set_mode(vh.MANUAL)
        _sail(sim, 0.1)
        assert v.failsafe_radio and v.mode == vh.HOLD and (4, "Radio Failsafe") in _texts(sent)  # FS_ACTION 2
        radio_back()
        assert (6, "Radio Failsafe Cleared") in _texts(sent)
    # FS_THR_ENABLE 2: AUTO carries on (overrides are cleared all the same); other modes take FS_ACTION
    p.set("FS_THR_ENABLE", 2)
    assert v.set_mode(vh.MANUAL)
    sim.rc.apply_override([1800] + [65535] * 7 + [0] * 10, sim.t)
    lose_radio(vh.AUTO)
    _sail(sim, 0.5)  # the override was an RC frame: 0.5 s more
    assert v.mode == vh.AUTO and v.failsafe_radio and sim.rc.value_us(1) == 1500
    assert _texts(sent) == [(4, "Radio Failsafe"), (4, "Failsafe - Continuing Auto Mode")]
    radio_back()
    lose_radio(vh.MANUAL)
    assert v.mode == vh.HOLD
    radio_back()
    p.set("FS_THR_ENABLE", 1)
    # without the radio, frames that only leave (65535) or release (0) every channel are no RC input
    for leave_or_release in (65535, 0):
        assert v.set_mode(vh.MANUAL)
        p.set("SIM_RC_FAIL", 1)
        sent.clear()
        for _ in range(20):
            sim.rc.apply_override([leave_or_release] * 8 + [0] * 10, sim.t)
            _sail(sim, 0.1)
        assert v.failsafe_radio and v.mode == vh.HOLD, leave_or_release
        radio_back()
    # a held override is RC input (ch3 at trim stays above FS_THR_VALUE); with RC_OVERRIDE_TIME 0 it is not
    for override_time_s, fails in ((3.0, False), (0.0, True)):
        p.set("RC_OVERRIDE_TIME", override_time_s)
        assert v.set_mode(vh.MANUAL)
        p.set("SIM_RC_FAIL", 1)
        for _ in range(20):
            sim.rc.apply_override([1600, 65535, 1500] + [65535] * 5 + [0] * 10, sim.t)
            _sail(sim, 0.1)
        assert v.failsafe_radio == fails, override_time_s
        sim.rc.apply_override([0] * 8 + [0] * 10, sim.t)
        radio_back()
    p.set("RC_OVERRIDE_TIME", 3.0)
    # FS_ACTION: 0 nothing, 1 RTL, 3 and 4 SmartRTL, 6 Loiter; an armed boat without a position falls back
    # to HOLD each time (a disarmed one enters any of them but Loiter: Mode::enter checks only when armed)
    with_position = ((0, vh.MANUAL), (1, vh.RTL), (3, vh.SMART_RTL), (4, vh.SMART_RTL), (6, vh.LOITER))
    without = ((1, vh.HOLD), (3, vh.HOLD), (4, vh.HOLD), (6, vh.HOLD))
    for gps_disable, cases in ((0, with_position), (1, without)):
        for action, mode in cases:
            p.set("FS_ACTION", action)
            p.set("SIM_GPS_DISABLE", gps_disable)
            _sail(sim, 0.1)
            assert v.set_mode(vh.MANUAL) and v.arm(force=False, gps_ok=sim.gps_ok)  # MANUAL arms without a fix
            lose_radio(vh.MANUAL)
            assert v.failsafe_radio and v.mode == mode, (gps_disable, action)
            assert v.disarm()
            p.set("SIM_GPS_DISABLE", 0)
            radio_back()
    # 5 (Terminate) disarms and leaves the mode alone
    p.set("FS_ACTION", 5)
    assert v.arm(force=False, gps_ok=sim.gps_ok)
    lose_radio(vh.MANUAL)
    assert v.failsafe_radio and not v.armed and v.mode == vh.MANUAL


def test_sys_status_prearm_bit_and_mission_state_as_ardupilot_reports_them():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    status = sim.telemetry.sys_status()
    assert status.onboard_control_sensors_enabled & prearm and status.onboard_control_sensors_health & prearm
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE  # no fence: not present, but healthy (not breached), as ArduPilot
    assert status.onboard_control_sensors_health & fence and not status.onboard_control_sensors_present & fence
    sim.params.set("SIM_RC_FAIL", 1)
    _sail(sim, 0.2)
    assert not sim.telemetry.sys_status().onboard_control_sensors_health & prearm  # "Radio failsafe on"
    sim.vehicle.arm(force=True, gps_ok=sim.gps_ok)
    assert sim.telemetry.sys_status().onboard_control_sensors_health & prearm  # healthy whenever armed
    sim.params.set("ARMING_CHECK", 0)
    assert not sim.telemetry.sys_status().onboard_control_sensors_enabled & prearm
    sim.vehicle.disarm()
    sim.params.set("SIM_RC_FAIL", 0)
    assert sim.vehicle.set_mode(vh.AUTO)
    assert sim.telemetry.mission_current().mission_state == mavlink.MISSION_STATE_ACTIVE
    assert sim.vehicle.set_mode(vh.HOLD)  # a mission left is stopped: NOT_STARTED, never PAUSED
    assert sim.telemetry.mission_current().mission_state == mavlink.MISSION_STATE_NOT_STARTED


def test_mission_start_enters_auto_and_refuses_first_and_last_items():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    link = FakeLink()

    def mission_start(first: float, last: float) -> int:
        sim.commands.run(link, Command(300, (first, last, 0, 0, 0, 0, 0), 0, 255, 190))
        return link.of("COMMAND_ACK")[-1].result

    for first, last in ((1, 0), (0, 1), (float("nan"), 0)):
        assert mission_start(first, last) == DENIED and sim.vehicle.mode == vh.MANUAL
    assert mission_start(0, 0) == ACCEPTED and sim.vehicle.mode == vh.AUTO


def test_do_reposition_follows_rovers_handler():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    v, link = sim.vehicle, FakeLink()
    lat_e7, lon_e7 = sim.origin.to_latlon_e7(100.0, 50.0)

    def reposition(lat_deg: float, lon_deg: float, speed_mps: float = -1, flags: float = 1) -> int:
        sim.commands.run(link, Command(192, (speed_mps, flags, 0, 0, lat_deg, lon_deg, 0), 0, 255, 190))
        return link.of("COMMAND_ACK")[-1].result

    assert v.mode == vh.MANUAL and reposition(lat_e7 / 1e7, lon_e7 / 1e7, flags=0) == DENIED  # no change-mode flag
    assert v.mode == vh.MANUAL and reposition(0.0, 0.0) == DENIED  # 0, 0 is no position
    assert reposition(lat_e7 / 1e7, lon_e7 / 1e7) == ACCEPTED and v.mode == vh.GUIDED
    assert v.set_mode(vh.MANUAL) and reposition(lat_e7 / 1e7, lon_e7 / 1e7, speed_mps=2.0) == ACCEPTED
    assert v.mode == vh.GUIDED and v._target_speed() == 2.0  # a speed with the change-mode flag
    assert v.guided_target == pytest.approx((100.0, 50.0), abs=0.05)
    assert reposition(lat_e7 / 1e7, lon_e7 / 1e7, speed_mps=2.5, flags=0) == ACCEPTED  # in GUIDED: no flag needed
    assert v._target_speed() == 2.5
    _sail(sim, 0.2)  # NAV_CONTROLLER_OUTPUT as Rover's: roll 0, desired heading and bearing to the target
    north, east = sim.plant.position_ne_m
    nav = sim.telemetry.nav_controller_output()
    expected = math.degrees(math.atan2(50.0 - east, 100.0 - north)) % 360
    assert nav.nav_roll == 0 and nav.nav_bearing == nav.target_bearing == pytest.approx(expected, abs=1)
    assert nav.wp_dist == pytest.approx(math.hypot(100.0 - north, 50.0 - east), abs=1)


def test_do_change_speed_needs_a_speed_target_and_lasts_until_the_mode_changes():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    v, link = sim.vehicle, FakeLink()
    default = sim.params["CRUISE_SPEED"]  # WP_SPEED 0

    def change_speed(speed: float, speed_type: float = 1) -> int:
        sim.commands.run(link, Command(178, (speed_type, speed, -1, 0, 0, 0, 0), 0, 255, 190))
        return link.of("COMMAND_ACK")[-1].result

    for mode in (vh.MANUAL, vh.HOLD, vh.LOITER, vh.GUIDED):  # GUIDED before its first target: no speed target
        assert v.set_mode(mode) and change_speed(2.0) == FAILED, mode
    assert v.set_guided_target((100.0, 50.0)) and change_speed(2.0) == ACCEPTED and v._target_speed() == 2.0
    assert change_speed(2.0, speed_type=2) == DENIED  # a climb speed
    assert change_speed(-2) == FAILED and change_speed(-1) == FAILED and change_speed(0.01) == FAILED
    assert v._target_speed() == 2.0
    for mode in (vh.RTL, vh.SMART_RTL, vh.AUTO):  # entering a mode resets the speed; each takes one
        assert v.set_mode(mode) and v._target_speed() == default, mode
        assert change_speed(3.0) == ACCEPTED and v._target_speed() == 3.0, mode
    assert change_speed(1e9) == ACCEPTED and v._target_speed() == vh.MAX_SPEED_MPS  # no upper limit in Rover
    assert v.set_mode(vh.GUIDED) and v.set_guided_target((100.0, 50.0)) and v._target_speed() == default
    # a mission DO_CHANGE_SPEED holds until the mission's RTL, which resets it as RTL mode does
    lat, lon = sim.origin.to_latlon_e7(150.0, 120.0)
    sim.missions.replace(0, [sim._home_item(), ms.MissionItem(1, 2, 178, param1=1, param2=1.5),
                             ms.MissionItem(2, 3, 16, x=lat, y=lon), ms.MissionItem(3, 2, 178, param1=1, param2=2.5),
                             ms.MissionItem(4, 2, 20)])
    v.mission_changed()
    assert v.set_mode(vh.AUTO)
    _sail(sim, 0.2)
    assert v.mission_seq == 2 and v._target_speed() == 1.5
    assert v.set_mission_current(3)
    _sail(sim, 0.2)
    assert v.mission_seq == 4 and v._target_speed() == default
    # on the way to an unlimited loiter AUTO drives to it as to a waypoint and takes a speed; once there a
    # boat loiters (ModeLoiter), which takes none; so does GUIDED once a boat has reached its target
    sim.missions.replace(0, [sim._home_item(), ms.MissionItem(1, 3, 17, x=lat, y=lon)])
    v.mission_changed()
    assert v.set_mode(vh.AUTO) and v.arm(force=True, gps_ok=sim.gps_ok)
    _sail(sim, 0.2)
    assert v.mission_seq == 1 and change_speed(3.0) == ACCEPTED
    _sail(sim, 60.0)
    assert v.loiter_target is not None and change_speed(3.0) == FAILED
    assert v.set_mode(vh.GUIDED) and v.set_guided_target((v._k.north_m + 20.0, v._k.east_m))
    assert change_speed(3.0) == ACCEPTED
    _sail(sim, 30.0)
    assert v.loiter_target == v.guided_target and change_speed(3.0) == FAILED


def test_vfr_hud_throttle_is_signed_as_rovers():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    assert sim.vehicle.arm(force=True, gps_ok=sim.gps_ok) and sim.vehicle.mode == vh.MANUAL
    sim.rc.apply_override([65535, 65535, 1100] + [65535] * 5 + [0] * 10, sim.t)  # throttle stick well astern
    _sail(sim, 0.3)
    assert sim.vehicle.throttle_pct < -50 and sim.telemetry.vfr_hud().throttle == round(sim.vehicle.throttle_pct)


def test_a_mission_uploaded_while_auto_runs_keeps_its_place():
    # AP_Mission::truncate leaves the running command's index: a live edit does not send the boat back to
    # item 1; one that leaves no item at the current place completes the mission
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    v = sim.vehicle

    start_n, start_e = v._k.north_m, v._k.east_m

    def mission(*north_m: float) -> list:  # waypoints due north of the boat
        items = [sim._home_item()]
        for i, n in enumerate(north_m, start=1):
            lat, lon = sim.origin.to_latlon_e7(start_n + n, start_e)
            items.append(ms.MissionItem(i, 3, 16, x=lat, y=lon))
        return items

    sim.missions.replace(0, mission(5.0, 150.0, 300.0))
    v.mission_changed()
    assert v.set_mode(vh.AUTO) and v.arm(force=True, gps_ok=sim.gps_ok)
    _sail(sim, 10.0)
    assert v.mission_seq == 2 and not v.mission_complete
    sim.missions.replace(0, mission(5.0, 160.0, 320.0))  # an edit of the legs ahead
    v.mission_changed()
    assert v.mission_seq == 2
    sim.missions.replace(0, mission(5.0))  # cut short before the current item
    v.mission_changed()
    _sail(sim, 0.2)
    assert v.mission_complete
    v.set_mode(vh.HOLD)
    sim.missions.replace(0, mission(5.0, 150.0))  # not running: the next AUTO starts at item 1
    v.mission_changed()
    assert v.mission_seq == 1 and not v.mission_complete
    # MISSION_SET_CURRENT is answered with its own seq on the asking link (0 too), and not at all if refused
    link = FakeLink()
    for seq in (0, 2, 7):
        sim._on_mission_set_current(link, mavlink.MAVLink_mission_set_current_message(1, 1, seq))
    assert [m.seq for m in link.of("MISSION_CURRENT")] == [0, 2]


def test_guided_goto_is_checked_and_clear_all_is_refused_while_the_mission_runs():
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    _sail(sim, 1.5)
    v, link = sim.vehicle, FakeLink()
    lat, lon = sim.origin.to_latlon_e7(100.0, 50.0)

    def ack(msg) -> int:
        sim._on_mission(link, _msg(msg))
        return link.of("MISSION_ACK")[-1].type

    def goto_int(x: int, y: int, frame: int = 3):
        return mavlink.MAVLink_mission_item_int_message(1, 1, 0, frame, 16, 2, 1, 0, 0, 0, 0, x, y, 0, 0)

    def goto_float(x: float, y: float):
        return mavlink.MAVLink_mission_item_message(1, 1, 0, 3, 16, 2, 1, 0, 0, 0, 0, x, y, 0, 0)

    assert ack(goto_int(lat, lon)) == mavlink.MAV_MISSION_ERROR  # not in GUIDED
    assert v.set_mode(vh.GUIDED)
    assert ack(goto_int(950_000_000, lon)) == mavlink.MAV_MISSION_INVALID_PARAM5_X  # 95°
    assert ack(goto_int(lat, 1_850_000_000)) == mavlink.MAV_MISSION_INVALID_PARAM6_Y
    assert ack(goto_float(float("nan"), 10.0)) == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert ack(goto_float(63.4, 181.0)) == mavlink.MAV_MISSION_INVALID_PARAM6_Y
    assert ack(goto_int(lat, lon, frame=1)) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME  # LOCAL_NED
    assert v.guided_target is None  # none of them moved the boat
    assert ack(goto_int(lat, lon)) == mavlink.MAV_MISSION_ACCEPTED
    assert v.guided_target == pytest.approx((100.0, 50.0), abs=0.02)
    # a goto during an upload is still a goto (GCS_MAVLINK::handle_mission_item looks at current = 2
    # first), and the upload goes on
    sim._on_mission(link, _msg(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)))
    lat2, lon2 = sim.origin.to_latlon_e7(60.0, -20.0)
    assert ack(goto_int(lat2, lon2)) == mavlink.MAV_MISSION_ACCEPTED
    assert v.guided_target == pytest.approx((60.0, -20.0), abs=0.02)
    assert 0 in sim.protocol.uploads and sim.protocol.uploads[0].next_seq == 0
    sim.protocol.link_closed(link)
    # MISSION_CLEAR_ALL: ERROR while AUTO runs the mission (and during an upload); the mission stays
    goal = list(sim.missions.mission)
    assert v.set_mode(vh.AUTO)
    for mission_type in (0, 255):
        assert ack(mavlink.MAVLink_mission_clear_all_message(1, 1, mission_type)) == mavlink.MAV_MISSION_ERROR
    assert sim.missions.mission == goal and v.mode == vh.AUTO
    v.mission_complete = True  # a completed mission can be cleared in AUTO
    assert ack(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)) == mavlink.MAV_MISSION_ACCEPTED
    sim.missions.replace(0, goal)
    assert v.set_mode(vh.HOLD)
    sim._on_mission(link, _msg(mavlink.MAVLink_mission_count_message(1, 1, 3, 0)))
    assert ack(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)) == mavlink.MAV_MISSION_ERROR
    sim.protocol.link_closed(link)
    assert ack(mavlink.MAVLink_mission_clear_all_message(1, 1, 0)) == mavlink.MAV_MISSION_ACCEPTED
    assert sim.missions.mission == []


def test_requests_answer_every_retry_with_the_message_and_home_comes_with_the_origin():
    """A retried request (confirmation 1) most likely lost its answer: it gets the message again, not only
    the ACK; GET_HOME_POSITION and a home change send GPS_GLOBAL_ORIGIN too (AP_AHRS::set_home)."""
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    link = FakeLink()

    def command(cmd: int, confirmation: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        sim.commands.handle(link, _msg(mavlink.MAVLink_command_long_message(1, 1, cmd, confirmation, *p)))
        sim._flush_deferred()
        return link.of("COMMAND_ACK")[-1].result

    assert command(512, 0, 148) == ACCEPTED and command(512, 1, 148) == ACCEPTED
    assert len(link.of("AUTOPILOT_VERSION")) == 2
    assert command(520, 0, 0) == FAILED  # capabilities only with param1 = 1
    assert command(410, 0) == FAILED  # no home before the GPS fix
    _sail(sim, 2.0, until=lambda: sim.vehicle.home_ne is not None)
    sim.process_events()
    assert command(410, 0) == ACCEPTED
    assert len(link.of("HOME_POSITION")) == 1 and len(link.of("GPS_GLOBAL_ORIGIN")) == 1


def test_mission_frames_as_ardupilot_takes_them():
    """MAV_FRAME_MISSION (2) is a global frame for a position (AP_Mission::mavlink_int_to_mission_cmd); a
    command without a position (NAV_DELAY) takes any frame; LOCAL_NED is no frame for a waypoint."""
    waypoint = ms.MissionItem(seq=1, frame=2, command=16, x=634450000, y=103760000)
    assert ms.validate_item(waypoint) == mavlink.MAV_MISSION_ACCEPTED
    assert ms.validate_item(replace(waypoint, frame=1)) == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    delay = ms.MissionItem(seq=2, frame=2, command=93, param1=5.0)
    assert ms.validate_item(delay) == mavlink.MAV_MISSION_ACCEPTED
    assert ms.validate_item(replace(delay, frame=1)) == mavlink.MAV_MISSION_ACCEPTED


def test_mission_params_are_checked_as_ardupilot_checks_them():
    """sanity_check_params: a waypoint's yaw (param4) may be NaN, "unset"; any other NaN, and any infinity,
    is refused with the code of its param."""
    nan, inf = float("nan"), float("inf")
    waypoint = ms.MissionItem(seq=1, frame=3, command=16, x=634450000, y=103760000)
    assert ms.validate_item(replace(waypoint, param4=nan)) == mavlink.MAV_MISSION_ACCEPTED
    assert ms.validate_item(replace(waypoint, param1=nan)) == mavlink.MAV_MISSION_INVALID_PARAM1
    assert ms.validate_item(replace(waypoint, param4=inf)) == mavlink.MAV_MISSION_INVALID_PARAM4
    assert ms.validate_item(replace(waypoint, z=nan)) == mavlink.MAV_MISSION_INVALID_PARAM7
    loiter = ms.MissionItem(seq=1, frame=3, command=17, x=634450000, y=103760000, param4=nan)
    assert ms.validate_item(loiter) == mavlink.MAV_MISSION_INVALID_PARAM4
    speed = ms.MissionItem(seq=2, frame=2, command=178, param2=-inf)
    assert ms.validate_item(speed) == mavlink.MAV_MISSION_INVALID_PARAM2


def test_a_partial_write_replaces_a_range_of_the_mission():
    """MISSION_WRITE_PARTIAL_LIST (MAVProxy's ``wp move``, ``wp update FILE N``): the vehicle asks for items
    start … end and puts them in place of those stored; a range outside the list is an ERROR."""
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    link = FakeLink()
    home = sim.protocol.item(ms.MISSION, 0)
    sim.missions.replace(ms.MISSION, [home, *(replace(home, command=16, x=home.x + k * 1000) for k in (1, 2, 3))])

    def partial(start: int, end: int) -> None:
        sim._on_mission(link, _msg(mavlink.MAVLink_mission_write_partial_list_message(1, 1, start, end, 0)))

    partial(2, 4)  # item 2 replaced, item 4 appended
    partial(1, 1)  # not while that write runs
    assert link.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_DENIED
    for seq in (2, 3, 4):
        request = link.of("MISSION_REQUEST_INT")[-1]
        assert request.seq == seq
        sim._on_mission(link, _item(seq))
    assert link.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_ACCEPTED
    mission = sim.missions.mission
    assert [it.x for it in mission[:2]] == [home.x, home.x + 1000]  # before the range: kept
    assert [it.x for it in mission[2:]] == [634450000 + 2, 634450000 + 3, 634450000 + 4]
    assert [it.seq for it in mission] == [0, 1, 2, 3, 4]
    for start, end in ((3, 2), (0, 6), (-1, 1)):
        partial(start, end)
        assert link.of("MISSION_ACK")[-1].type == mavlink.MAV_MISSION_ERROR
    assert len(sim.missions.mission) == 5


def test_setup_signing_keys_every_link_and_the_zero_key_turns_it_off():
    """MAVProxy's ``signing setup`` sends SETUP_SIGNING: from then on the simulator signs what it sends and
    refuses unsigned commands, as ArduPilot does; only a frame signed with that key can change it again."""
    from sim.mavlink.links import Link
    from sim.mavlink.signing import is_signed, key_from_passphrase

    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    link = Link("test", 1, 1)
    sim.links.links.append(link)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def receive(msg) -> None:
        link.rxbuf += msg.pack(gcs)
        for m in link.rx.parse_buffer(bytes(link.rxbuf)) or []:
            sim.handle(link, m)
        link.rxbuf.clear()

    key = key_from_passphrase("harbour")
    receive(mavlink.MAVLink_setup_signing_message(1, 1, list(key), 0))
    link.outbuf.clear()
    sim.broadcast(sim.telemetry.heartbeat())
    assert sim.signing is not None and is_signed(link.outbuf)
    receive(mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0))  # unsigned: refused
    assert sim._refused["COMMAND_LONG"][0] == 1
    receive(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))  # unsigned: refused too
    assert sim.signing is not None and sim._refused["SETUP_SIGNING"][0] == 1
    gcs.signing.secret_key, gcs.signing.sign_outgoing, gcs.signing.link_id = key, True, 0
    gcs.signing.timestamp = sim.signing.timestamp + 1
    receive(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))  # signed with the key: signing off
    link.outbuf.clear()
    sim.broadcast(sim.telemetry.heartbeat())
    assert sim.signing is None and link.outbuf and not is_signed(link.outbuf)


def test_ftp_requests_are_refused_at_once_so_clients_fall_back():
    import struct

    from sim.mavlink import ftp

    header = struct.Struct("<HBBBBBBI")
    open_ro = header.pack(5, 0, 4, 24, 0, 0, 0, 0) + b"@PARAM/param.pck"  # OpenFileRO, as MAVProxy asks
    seq, session, opcode, size, req_opcode = header.unpack_from(reply := ftp.reply_payload(open_ro))[:5]
    assert (seq, opcode, size, req_opcode, reply[header.size]) == (6, ftp.OP_NAK, 1, 4, ftp.ERR_UNKNOWN_COMMAND)
    assert len(reply) == ftp.PAYLOAD_BYTES
    assert header.unpack_from(ftp.reply_payload(header.pack(9, 3, ftp.OP_TERMINATE_SESSION, 0, 0, 0, 0, 0)))[2] == \
        ftp.OP_ACK
    assert ftp.reply_payload(header.pack(6, 0, ftp.OP_NAK, 1, 4, 0, 0, 0)) is None  # a reply is not answered
    assert ftp.reply_payload(b"\x01\x02") is None


def test_distance_sensor_stops_half_a_second_after_the_last_scan():
    """AP_Proximity_MAV reports no data 500 ms after its last message and ArduPilot then sends no
    DISTANCE_SENSOR: a fan that slows to 1 Hz leaves gaps, as on a real Rover."""
    sim = RoverSitl(SitlConfig(scenario=OPEN_WATER, masters=()))
    sim.params.set("SIM_LASER_HZ", 1)
    sim.plant.state.eta[0] = [150.0, 256.0, math.pi / 2]  # moored, facing the buoy: a sector holds it
    _sail(sim, 1.5)
    ages = []
    for _ in range(10):
        _sail(sim, 0.1)
        ages.append((round(sim.t - sim.last_laser_s, 1), bool(sim.telemetry.distance_sensor())))
    assert {fresh for age, fresh in ages if age <= 0.5} == {True} and {fresh for age, fresh in ages if age > 0.5} == {False}
