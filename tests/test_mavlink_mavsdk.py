"""MAVSDK 4.x (native binding, see MAVLINK-ROVER.md §10) accepts the simulator as an ArduPilot rover:
it finds the autopilot, reports health, position, flight mode and arming, changes mode, and uploads,
starts and downloads a mission with the MissionRaw plugin."""

from __future__ import annotations

import asyncio

import pytest

from sim.geodesy import DEFAULT_ORIGIN
from sitl_helpers import SitlFactory

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402


async def _until(aiter_factory, cond, timeout_s: float):
    async def first():
        async for value in aiter_factory():
            if cond(value):
                return value
    return await asyncio.wait_for(first(), timeout_s)


async def _session(port: int) -> dict:
    out = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"tcpout://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, act, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
        out["health"] = await _until(tel.subscribe_health, lambda h: h.is_armable and h.is_home_position_ok, 15)
        out["position"] = await tel.position()
        out["mode0"] = await tel.flight_mode()
        await act.arm()
        out["armed"] = await _until(tel.subscribe_armed, bool, 5)
        await act.hold()
        out["mode_hold"] = await _until(tel.subscribe_flight_mode, lambda f: f == FlightMode.HOLD, 5)
        lat, lon = int(out["position"].latitude_deg * 1e7), int(out["position"].longitude_deg * 1e7)
        plan = [MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, lat, lon, 0, 0),
                MissionItem(1, 3, 16, 0, 1, 0, 2, 0, 0, lat + 4000, lon, 0, 0),
                MissionItem(2, 3, 16, 0, 1, 0, 2, 0, 0, lat + 4000, lon + 6000, 0, 0)]
        await mission.upload_mission(plan)
        await mission.start_mission()
        out["mode_mission"] = await _until(tel.subscribe_flight_mode, lambda f: f == FlightMode.MISSION, 5)
        out["download"] = await mission.download_mission()
        await act.disarm()
        out["disarmed"] = await _until(tel.subscribe_armed, lambda a: not a, 5)
    return out


def test_mavsdk_connects_arms_changes_mode_and_runs_a_mission(tmp_path):
    factory = SitlFactory(tmp_path)
    try:
        proc = factory(speedup=2)
        out = asyncio.run(asyncio.wait_for(_session(proc.port), 60))
    finally:
        factory.stop_all()
    h = out["health"]
    assert h.is_global_position_ok and h.is_local_position_ok and h.is_home_position_ok and h.is_armable
    start_lat, start_lon = DEFAULT_ORIGIN.to_latlon(150.0, 40.0)  # open_water start
    assert out["position"].latitude_deg == pytest.approx(start_lat, abs=1e-6)
    assert out["position"].longitude_deg == pytest.approx(start_lon, abs=1e-6)
    assert out["mode0"] == FlightMode.MANUAL
    assert out["armed"] and out["mode_hold"] == FlightMode.HOLD and out["mode_mission"] == FlightMode.MISSION
    assert [i.seq for i in out["download"]] == [0, 1, 2]
    assert out["download"][2].y - out["download"][0].y == 6000
    assert "mode HOLD -> AUTO" in proc.log() and "accepted" in proc.log()
