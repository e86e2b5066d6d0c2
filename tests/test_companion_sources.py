"""The companion acts only on its own autopilot: the sysid/compid it locked onto at start.

A second vehicle (sysid 2), a stray ground station (255/190, the companion's own sysid) and another
component of the vehicle's system (1/100) share the link and send everything that could move the
companion: heartbeats in HOLD and disarmed, close obstacles, positions 100 m off, another heading,
missions, home, parameters (SYSID_MYGCS, RC1_TRIM, SIM_SPEEDUP). Nothing changes: it keeps steering
with the same override, its estimate, fan, goals, parameters and clock stay its vehicle's. (The fan is
taken from the first component of the vehicle's system that sends one, here the vehicle's sensor at
1/158, and the other component's scans are not mixed in.)
"""

from __future__ import annotations

import numpy as np

from companion.controller import CompanionConfig
from companion_fakes import HOLD, FakeVehicle, FixedPolicy, Harness


def _stray(sysid: int, compid: int) -> FakeVehicle:
    v = FakeVehicle(sysid=sysid)
    v.tx.srcSystem, v.tx.srcComponent = sysid, compid
    v.fan_tx.srcSystem, v.fan_tx.srcComponent = sysid, compid  # its fan too: not the one the companion took
    v.mode, v.armed = HOLD, False
    v.ne, v.heading, v.speed = np.array([100.0, 50.0]), np.pi / 2, 3.0
    v.ranges_m = np.full(13, 1.0)  # an obstacle a metre off every ray
    v.params.update(SYSID_MYGCS=42.0, RC1_TRIM=1900.0, CRUISE_THROTTLE=90.0, SIM_SPEEDUP=50.0)
    return v


def _everything(v: FakeVehicle, t_s: float) -> list:
    lat, lon = v.origin.to_latlon_e7(-300.0, 300.0)
    return [v.heartbeat(), *v.sensors(t_s),
            v.make("home_position", lat, lon, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0),
            v.make("mission_count", 255, 191, 4, 0),
            v.make("mission_item_int", 255, 191, 0, 6, 16, 0, 1, 0.0, 50.0, 0.0, 0.0, lat, lon, 0.0, 0),
            v.make("mission_item_int", 255, 191, 1, 6, 16, 0, 1, 0.0, 50.0, 0.0, 0.0, lat, lon, 0.0, 0),
            v.make("mission_current", 1, 9, 0, 0),
            v.make("mission_ack", 250, 190, 0, 0),
            v.make("vfr_hud", 0.0, 12.0, 90, 90, 0.0, 0.0),
            *[v.make("param_value", n.encode(), v.params[n], 9, len(v.params), 0)
              for n in ("SYSID_MYGCS", "RC1_TRIM", "CRUISE_THROTTLE", "SIM_SPEEDUP")]]


def test_other_vehicles_ground_stations_and_components_change_nothing():
    h = Harness(CompanionConfig(), FixedPolicy(action=9))  # +15° rudder, always
    h.vehicle.mission = [(200.0, 0.0)]
    h.vehicle.armed = True
    h.run(3.0)
    c = h.companion
    assert c.engaged and c.vehicle == (1, 1)
    steer = h.link.of_type("RC_CHANNELS_OVERRIDE")[-1]
    before = dict(sent=len(h.link.sent), mission_requests=len(h.link.of_type("MISSION_REQUEST_LIST")),
                  params=dict(c.params), scale=c.clock.scale, goal=c.goals.current_ne(), n_goals=len(c.goals),
                  origin=c.origin, sysid=c.sysid)
    strays = [_stray(2, 1), _stray(255, 190), _stray(1, 100)]
    for _ in range(30):  # 3 s with every stray message ten times a second, between the vehicle's own
        h.run(0.1)
        for v in strays:
            for msg in _everything(v, h.clock.now()):
                h.deliver(msg)
    assert c.engaged and c.vehicle == (1, 1) and c.failsafes == 0
    overrides = h.link.of_type("RC_CHANNELS_OVERRIDE", before["sent"])
    assert len(overrides) >= 50
    assert {(m.chan1_raw, m.chan3_raw) for m in overrides} == {(steer.chan1_raw, steer.chan3_raw)}
    texts = [m.text for m in h.link.of_type("STATUSTEXT", before["sent"])]
    assert not any("disengaged" in t or "failsafe" in t for t in texts), texts
    assert c.params == before["params"] and c.clock.scale == before["scale"] and c.sysid == before["sysid"]
    assert c.origin == before["origin"] and len(c.goals) == before["n_goals"]
    np.testing.assert_allclose(c.goals.current_ne(), before["goal"])
    assert len(h.link.of_type("MISSION_REQUEST_LIST")) == before["mission_requests"]  # no re-read was triggered
    np.testing.assert_allclose(c.ekf.position_ne(), h.vehicle.ne, atol=1.0)
    assert abs(c.ekf.heading_rad() - h.vehicle.heading) < np.deg2rad(3)
    assert np.all(np.isinf(c.perception.ranges(h.clock.now())))  # its own fan: nothing seen
    assert np.all(np.ravel(h.policy.observations[-1])[:13] == 0.0)
    assert c.ekf.rejected["position"] == 0  # the strays' positions never even reached the filter
