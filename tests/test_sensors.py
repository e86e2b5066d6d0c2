"""The laser fan of sim.sensors: ideal rays against beams that report the nearest return in a sector."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.geometry import cast_rays
from sim.scenario import ScenarioError, load_scenario
from sim.sensors import BEAM_RESOLUTION_DEG, SensorConfig, laser_ranges

RAYS = SensorConfig()  # the paper's 13 ideal rays over 180°
BEAMS = SensorConfig(laser_beam_width_deg=15.0)  # the same fan, each reading a 15° sector
BOW = 6  # index of the ray along the bow
NORTH = np.array([[0.0, 0.0, 0.0]])  # at the origin, heading north


def fan(cfg: SensorConfig, circles=(), segments=()) -> np.ndarray:
    c = np.asarray(circles, float).reshape(1, -1, 3)
    s = np.asarray(segments, float).reshape(1, -1, 4)
    return laser_ranges(cfg, NORTH, c, s)[0]


def test_a_thin_wall_end_on_slips_between_rays_but_not_between_beams():
    # A 15 m wall running north, 2.5 m to starboard, from 10 m to 25 m ahead: what a trap arm looks
    # like to a boat passing beside it. No ray of the 15°-spaced fan crosses it.
    wall = [(10.0, 2.5, 25.0, 2.5)]
    assert np.all(np.isinf(fan(RAYS, segments=wall)))
    beams = fan(BEAMS, segments=wall)
    # The 15° beam (7.5°…22.5°) holds the wall's near end, 10.31 m away at 14.0°.
    assert beams[BOW + 1] == pytest.approx(math.hypot(10.0, 2.5), abs=0.5)
    # The bow beam (±7.5°) sees the wall only from 19.2 m on, where its edge sub-ray meets it.
    assert beams[BOW] == pytest.approx(2.5 / math.sin(math.radians(7.5)), abs=0.5)
    assert np.all(np.isinf(np.delete(beams, [BOW, BOW + 1])))


def test_a_beam_reports_a_small_buoy_off_its_centre_ray():
    buoy = [(20.0 * math.cos(math.radians(5.0)), 20.0 * math.sin(math.radians(5.0)), 0.3)]  # 20 m at 5°
    assert np.isinf(fan(RAYS, circles=buoy)[BOW])
    assert fan(BEAMS, circles=buoy)[BOW] == pytest.approx(19.7, abs=0.1)


def test_zero_width_is_the_ideal_ray_fan():
    rng = np.random.default_rng(0)
    circles = np.column_stack([rng.uniform(-30, 30, (40, 2)), rng.uniform(0.5, 3.0, 40)])
    expected = cast_rays(NORTH[:, :2], RAYS.ray_offsets_rad[None, :], circles[None], np.zeros((1, 0, 4)), 30.0)
    np.testing.assert_array_equal(fan(RAYS, circles=circles), expected[0])


def test_a_beam_is_the_minimum_of_its_sub_rays():
    rng = np.random.default_rng(1)
    circles = np.column_stack([rng.uniform(-30, 30, (40, 2)), rng.uniform(0.5, 3.0, 40)])
    sub = BEAMS.beam_offsets_rad
    assert np.rad2deg(np.diff(sub)).max() <= BEAM_RESOLUTION_DEG + 1e-9
    assert np.rad2deg(sub[-1] - sub[0]) == pytest.approx(15.0)
    bearings = (BEAMS.ray_offsets_rad[:, None] + sub[None, :]).reshape(1, -1)  # beam by beam
    dense = cast_rays(NORTH[:, :2], bearings, circles[None], np.zeros((1, 0, 4)), 30.0).reshape(13, len(sub))
    np.testing.assert_array_equal(fan(BEAMS, circles=circles), dense.min(axis=1))


def test_shipped_scenarios_sense_with_15_degree_beams():
    for name in ("train", "primary", "medium", "advanced"):
        assert load_scenario(name).sensors.laser_beam_width_deg == 15.0


def test_negative_beam_width_is_rejected(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[sensors]\nlaser_beam_width_deg = -1.0\n")
    with pytest.raises(ScenarioError, match="'sensors.laser_beam_width_deg' must not be negative"):
        load_scenario(path)
