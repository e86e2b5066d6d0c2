"""Exact ray casting and hull-outline collision (sim.geometry) against hand geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.boat import BoatParams
from sim.geometry import PAD_CIRCLE, PAD_SEGMENT, cast_rays, hull_collides, point_segment_distance_m, polygon_segments
from sim.world import World, WorldBatch

NO_CIRCLES = np.zeros((1, 0, 3))
NO_SEGMENTS = np.zeros((1, 0, 4))
P = BoatParams()
HX, HY = 0.5 * P.length_m, 0.5 * P.beam_m  # 4.15 m, 1.45 m


def ray(origin, heading_deg, circles=(), segments=(), max_range_m=30.0) -> float:
    """Distance along one ray from ``origin`` (north, east) at ``heading_deg`` (clockwise from north)."""
    c = np.asarray(circles, float).reshape(1, -1, 3)
    s = np.asarray(segments, float).reshape(1, -1, 4)
    return float(cast_rays(np.array([origin], float), np.deg2rad([[heading_deg]]), c, s, max_range_m)[0, 0])


def hits(eta, circles=(), segments=()) -> bool:
    c = np.asarray(circles, float).reshape(1, -1, 3)
    s = np.asarray(segments, float).reshape(1, -1, 4)
    return bool(hull_collides(np.array([eta], float), P.length_m, P.beam_m, c, s)[0])


def body_to_ne(eta, x, y):
    """A point x m forward, y m to starboard of the boat at η = (north, east, ψ)."""
    n, e, psi = eta
    return n + x * math.cos(psi) - y * math.sin(psi), e + x * math.sin(psi) + y * math.cos(psi)


# ------------------------------------------------------------------------------------ ray casting
@pytest.mark.parametrize("origin, heading_deg, circle, expected", [
    ((0, 0), 0.0, (20, 0, 5), 15.0),  # dead ahead: centre distance − radius
    ((0, 0), 0.0, (20, 3, 5), 20.0 - 4.0),  # off-axis chord: 20 − √(5² − 3²)
    ((0, 0), 90.0, (0, 10, 2), 8.0),  # east-pointing ray
    ((0, 0), 45.0, (10, 10, 2), math.sqrt(200.0) - 2.0),  # oblique
    ((5, 5), 180.0, (-10, 5, 1), 14.0),  # south-pointing, from an offset origin
    ((0, 0), -90.0, (0, -29, 1), 28.0),
])
def test_ray_circle_distance(origin, heading_deg, circle, expected):
    assert ray(origin, heading_deg, [circle]) == pytest.approx(expected, abs=1e-9)


def test_ray_misses_circle_beside_or_behind():
    assert ray((0, 0), 0.0, [(20, 5.01, 5)]) == math.inf  # passes just beside
    assert ray((0, 0), 0.0, [(-20, 0, 5)]) == math.inf  # behind the origin
    assert ray((0, 0), 90.0, [(20, 0, 5)]) == math.inf  # perpendicular


def test_ray_from_inside_circle_reads_zero():
    for heading in (0.0, 77.0, 180.0, -120.0):
        assert ray((1, 1), heading, [(0, 0, 5)]) == 0.0


def test_nearest_obstacle_wins():
    assert ray((0, 0), 0.0, [(25, 0, 2), (12, 0, 2), (18, 0, 1)]) == pytest.approx(10.0)
    assert ray((0, 0), 0.0, [(25, 0, 2)], [(15, -5, 15, 5)]) == pytest.approx(15.0)
    assert ray((0, 0), 0.0, [(12, 0, 2)], [(15, -5, 15, 5)]) == pytest.approx(10.0)


@pytest.mark.parametrize("heading_deg, expected", [
    (0.0, 10.0),
    (30.0, 10.0 / math.cos(math.radians(30.0))),  # hits at east = 10 tan 30° = 5.77 < 8
    (-38.0, 10.0 / math.cos(math.radians(38.0))),  # east = −7.81 > −8
    (45.0, math.inf),  # would hit at east = 10 > 8: past the end
    (180.0, math.inf),  # pointing away
    (90.0, math.inf),  # parallel
])
def test_ray_segment_exact_distance(heading_deg, expected):
    wall = (10, -8, 10, 8)  # east-west wall 10 m north of the origin, 16 m long
    assert ray((0, 0), heading_deg, segments=[wall]) == pytest.approx(expected, abs=1e-9)


def test_ray_segment_either_orientation_and_endpoint():
    assert ray((0, 0), 0.0, segments=[(10, 8, 10, -8)]) == pytest.approx(10.0)
    assert ray((0, 0), 45.0, segments=[(10, 0, 10, 10)]) == pytest.approx(math.sqrt(200.0))  # its end
    # A diagonal segment: line n + e = 20 hit by a north ray at n = 20 − 0 = 20.
    assert ray((0, 0), 0.0, segments=[(25, -5, 15, 5)]) == pytest.approx(20.0)


def test_beyond_range_is_inf():
    assert ray((0, 0), 0.0, [(40, 0, 5)], max_range_m=30.0) == math.inf  # surface at 35 m
    assert ray((0, 0), 0.0, [(34, 0, 5)], max_range_m=30.0) == pytest.approx(29.0)
    assert ray((0, 0), 0.0, segments=[(30.5, -5, 30.5, 5)], max_range_m=30.0) == math.inf
    assert ray((0, 0), 0.0, segments=[(29.5, -5, 29.5, 5)], max_range_m=30.0) == pytest.approx(29.5)
    assert ray((0, 0), 0.0, max_range_m=30.0) == math.inf  # empty world


def test_padding_never_hit():
    # Every boat of a batch and every ray, anywhere in a 150 m world: the padding is invisible.
    rng = np.random.default_rng(0)
    n, r = 64, 13
    origin = rng.uniform(0, 150, (n, 2))
    headings = rng.uniform(-np.pi, np.pi, (n, r))
    circles = np.tile(PAD_CIRCLE, (n, 8, 1))
    segments = np.tile(PAD_SEGMENT, (n, 16, 1))
    assert np.isinf(cast_rays(origin, headings, circles, segments, 30.0)).all()
    assert not hull_collides(np.c_[origin, headings[:, 0]], P.length_m, P.beam_m, circles, segments).any()


def test_padded_batch_equals_each_world_alone():
    rng = np.random.default_rng(1)
    worlds = []
    for k in range(4):
        circles = np.c_[rng.uniform(10, 60, (3 + 4 * k, 2)), rng.uniform(1, 5, 3 + 4 * k)]
        polys = [np.array([[20.0, 20.0], [25.0, 20.0], [25.0, 30.0]]) + k] * k
        worlds.append(World((0.0, 70.0), (0.0, 70.0), circles, polys, np.array([5.0, 5.0]), 0.0,
                            np.array([60.0, 60.0]), 5.0))
    batch = WorldBatch(4)
    for i, w in enumerate(worlds):
        batch.set(i, w)
    assert batch.circles.shape[1] >= 15 and batch.segments.shape[1] >= 16  # padded to the largest world
    origin = rng.uniform(5, 65, (4, 2))
    headings = rng.uniform(-np.pi, np.pi, (4, 13))
    together = cast_rays(origin, headings, batch.circles, batch.segments, 30.0)
    for i, w in enumerate(worlds):
        alone = cast_rays(origin[i:i + 1], headings[i:i + 1], w.circles[None], w.segments()[None], 30.0)
        np.testing.assert_array_equal(together[i], alone[0])
    assert np.isfinite(together).any()


def test_world_bounds_are_walls():
    w = World((0.0, 100.0), (0.0, 50.0), np.zeros((0, 3)), [], np.array([10.0, 10.0]), 0.0,
              np.array([90.0, 40.0]), 5.0)
    segs = w.segments()[None]
    assert float(cast_rays(np.array([[90.0, 25.0]]), np.array([[0.0]]), NO_CIRCLES, segs, 30.0)[0, 0]) == \
        pytest.approx(10.0)
    assert float(cast_rays(np.array([[90.0, 25.0]]), np.deg2rad([[-90.0]]), NO_CIRCLES, segs, 30.0)[0, 0]) == \
        pytest.approx(25.0)


# ------------------------------------------------------------------------------------ hull collision
def test_circle_touching_hull_side_but_not_centre_collides():
    # Centre 2.35 m abeam: a point boat would be 1.35 m clear of the 1 m circle; the hull's side
    # (half-beam 1.45 m) is 0.9 m from its centre.
    eta = (0.0, 0.0, 0.0)
    assert hits(eta, [(0.0, HY + 0.9, 1.0)])
    assert hits(eta, [(2.0, -(HY + 0.9), 1.0)])  # port side, towards the bow
    assert not hits(eta, [(0.0, HY + 1.05, 1.0)])  # just outside


def test_bow_stern_and_corner():
    eta = (0.0, 0.0, 0.0)
    assert hits(eta, [(HX + 0.9, 0.0, 1.0)]) and not hits(eta, [(HX + 1.1, 0.0, 1.0)])
    assert hits(eta, [(-HX - 0.9, 0.0, 1.0)]) and not hits(eta, [(-HX - 1.1, 0.0, 1.0)])
    # Off the corner: 0.6 m along both axes is 0.85 m away (hit), 0.75 m is 1.06 m away (clear) —
    # though inside the box grown by the radius.
    assert hits(eta, [(HX + 0.6, HY + 0.6, 1.0)])
    assert not hits(eta, [(HX + 0.75, HY + 0.75, 1.0)])


def test_segment_crossing_hull_collides():
    eta = (0.0, 0.0, 0.0)
    assert hits(eta, segments=[(0.0, -10.0, 0.0, 10.0)])  # crosses amidships, both ends far outside
    assert hits(eta, segments=[(-10.0, 1.4, 10.0, 1.4)])  # runs inside the starboard side
    assert hits(eta, segments=[(1.0, 0.5, 2.0, -0.5)])  # lies entirely inside the hull
    assert not hits(eta, segments=[(-10.0, 1.5, 10.0, 1.5)])  # parallel, 5 cm outside
    assert not hits(eta, segments=[(0.0, 2.0, 0.0, 10.0)])  # stops short of the side
    # Diagonal lines n + e = c past the bow-starboard corner (4.15, 1.45), i.e. n + e = 5.6 at the corner.
    assert hits(eta, segments=[(5.5 + 10, -10, 5.5 - 10, 10)])
    assert not hits(eta, segments=[(5.75 + 10, -10, 5.75 - 10, 10)])


@pytest.mark.parametrize("psi_deg", [90.0, 30.0, -135.0])
def test_rotated_hull(psi_deg):
    eta = (50.0, 40.0, math.radians(psi_deg))
    beam_hit = body_to_ne(eta, 0.0, HY + 0.9)
    beam_clear = body_to_ne(eta, 0.0, HY + 1.05)
    bow_hit = body_to_ne(eta, HX + 0.9, 0.0)
    assert hits(eta, [(*beam_hit, 1.0)]) and not hits(eta, [(*beam_clear, 1.0)])
    assert hits(eta, [(*bow_hit, 1.0)])
    # 3 m forward on the keel line is inside the hull whatever the heading.
    along = body_to_ne(eta, 3.0, 0.0)
    assert hits(eta, [(*along, 0.5)])
    a, b = body_to_ne(eta, -10.0, HY + 0.1), body_to_ne(eta, 10.0, HY + 0.1)
    assert not hits(eta, segments=[(*a, *b)])
    a, b = body_to_ne(eta, -10.0, HY - 0.1), body_to_ne(eta, 10.0, HY - 0.1)
    assert hits(eta, segments=[(*a, *b)])


def test_heading_matters_for_collision():
    circle = [(0.0, HY + 2.0, 1.0)]  # 3.45 m east of the centre
    assert not hits((0.0, 0.0, 0.0), circle)  # heading north: abeam, clear
    assert hits((0.0, 0.0, math.pi / 2), circle)  # heading east: on the bow (half-length 4.15 m)


def test_batched_collision():
    eta = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, math.pi / 2], [100.0, 100.0, 0.0]])
    circles = np.tile([[0.0, HY + 2.0, 1.0]], (3, 1, 1))
    out = hull_collides(eta, P.length_m, P.beam_m, circles, np.tile(PAD_SEGMENT, (3, 1, 1)))
    np.testing.assert_array_equal(out, [False, True, False])


# ------------------------------------------------------------------------------------ helpers
def test_polygon_segments_and_point_distance():
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    segs = polygon_segments(square)
    assert segs.shape == (4, 4)
    np.testing.assert_array_equal(segs[-1], [0.0, 10.0, 0.0, 0.0])  # closed
    d = point_segment_distance_m(np.array([[5.0, -3.0], [13.0, 14.0], [5.0, 5.0]]), segs).min(axis=1)
    np.testing.assert_allclose(d, [3.0, 5.0, 5.0])
