"""NPTN, circle crossings and the bottleneck against hand-computed cases and shapely."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point as SPoint
from shapely.ops import nearest_points

from planner.errors import InfeasibleError
from planner.geometry import (
    Disk,
    bottleneck,
    circle_intersections,
    in_area,
    movable_area,
    nearest_point,
)


def uav(x: float, y: float, r: float = 70.0, i: int = 0) -> Disk:
    return Disk(x, y, r, ("uav", i))


def test_external_tangent_circles_meet_in_one_point() -> None:
    assert circle_intersections(uav(0, 0, 3), uav(5, 0, 2)) == [(3.0, 0.0)]


def test_internal_tangent_circles_meet_in_one_point() -> None:
    pts = circle_intersections(uav(0, 0, 5), uav(2, 0, 3))
    assert len(pts) == 1
    assert pts[0] == pytest.approx((5.0, 0.0))


def test_separate_and_nested_circles_do_not_meet() -> None:
    assert circle_intersections(uav(0, 0, 1), uav(5, 0, 1)) == []
    assert circle_intersections(uav(0, 0, 5), uav(1, 0, 1)) == []


def test_crossing_is_symmetric_about_the_centre_line() -> None:
    (a, b) = circle_intersections(uav(0, 0, 5), uav(6, 0, 5))
    assert sorted([a, b]) == [pytest.approx((3.0, -4.0)), pytest.approx((3.0, 4.0))]


def test_target_inside_all_circles_is_returned_unchanged() -> None:
    disks = [uav(0, 0, i=1), uav(60, 0, i=2), Disk(30, 10, 50, ("target", 3))]
    r = nearest_point((30.0, 5.0), disks)
    assert r is not None
    assert r.point == (30.0, 5.0)
    assert r.sources == ()


def test_no_circles_means_the_target_itself() -> None:
    r = nearest_point((1.0, 2.0), [])
    assert r is not None and r.point == (1.0, 2.0)


def test_single_circle_projection() -> None:
    r = nearest_point((0.0, 200.0), [uav(0, 0, 70, 4)])
    assert r is not None
    assert r.point == pytest.approx((0.0, 70.0))
    assert r.sources == (("uav", 4),)


def test_lens_corner_has_two_sources() -> None:
    # Two circles of radius 5 at (0, 0) and (6, 0): the lens tips are (3, ±4).
    r = nearest_point((3.0, 100.0), [uav(0, 0, 5, 1), uav(6, 0, 5, 2)])
    assert r is not None
    assert r.point == pytest.approx((3.0, 4.0))
    assert set(r.sources) == {("uav", 1), ("uav", 2)}


def test_coincident_centres_use_the_smaller_circle() -> None:
    r = nearest_point((10.0, 0.0), [uav(0, 0, 5, 1), Disk(0, 0, 3, ("target", 2))])
    assert r is not None
    assert r.point == pytest.approx((3.0, 0.0))
    assert r.sources == (("target", 2),)


def test_equal_coincident_circles_are_both_sources() -> None:
    r = nearest_point((10.0, 0.0), [uav(0, 0, 5, 1), uav(0, 0, 5, 2)])
    assert r is not None
    assert r.point == pytest.approx((5.0, 0.0))
    assert set(r.sources) == {("uav", 1), ("uav", 2)}


def test_tangent_circles_leave_a_single_point() -> None:
    r = nearest_point((0.0, 50.0), [uav(0, 0, 1, 1), uav(2, 0, 1, 2)])
    assert r is not None
    assert r.point == pytest.approx((1.0, 0.0))


def test_empty_area_is_none() -> None:
    assert nearest_point((0.0, 0.0), [uav(0, 0, 1, 1), uav(10, 0, 1, 2)]) is None


def test_target_on_the_uav_position() -> None:
    r = nearest_point((5.0, 5.0), [uav(5, 5, 70, 1)])
    assert r is not None and r.point == (5.0, 5.0)


def test_obstacle_between_uav_and_target_is_bypassed() -> None:
    disks = [uav(0, 0, 100, 1), Disk(50, 0, 20, ("obstacle", 0))]
    r = nearest_point((50.0, 0.0), disks, current=(0.0, 0.0))
    assert r is not None
    assert math.dist(r.point, (50.0, 0.0)) == pytest.approx(20.0)
    assert in_area(r.point, disks)


def test_target_at_obstacle_centre_takes_the_side_of_the_uav() -> None:
    disks = [uav(0, 0, 100, 1), Disk(50, 0, 20, ("obstacle", 0))]
    r = nearest_point((50.0, 0.0), disks, current=(0.0, 0.0))
    assert r is not None and r.point == pytest.approx((30.0, 0.0))


def test_edge_at_exactly_r_c_is_inside() -> None:
    assert in_area((70.0, 0.0), [uav(0, 0, 70)])
    assert not in_area((70.0 + 1e-6, 0.0), [uav(0, 0, 70)])


def test_bad_circle_is_refused() -> None:
    with pytest.raises(InfeasibleError):
        Disk(math.nan, 0, 1, ("uav", 1))
    with pytest.raises(InfeasibleError):
        Disk(0, 0, -1, ("uav", 1))


def test_bottleneck_largest_angle_and_ties() -> None:
    here, tau = (0.0, 0.0), (10.0, 0.0)
    centres = {("uav", 2): (-1.0, 1.0), ("uav", 1): (-1.0, -1.0), ("target", 0): (-1.0, 0.0)}
    assert bottleneck(here, tau, centres) == ("target", 0)
    tied = {("target", 0): (-1.0, 0.0), ("uav", 5): (-3.0, 0.0)}
    assert bottleneck(here, tau, tied) == ("uav", 5)  # a UAV can help; a target cannot
    assert bottleneck(here, tau, {("uav", 2): (0, 1), ("uav", 1): (0, -1)}) == ("uav", 1)


coord = st.floats(-200, 200, allow_nan=False)
radius = st.floats(5, 150, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    tau=st.tuples(coord, coord),
    circles=st.lists(st.tuples(coord, coord, radius), min_size=1, max_size=5),
)
def test_nptn_matches_shapely(
    tau: tuple[float, float], circles: list[tuple[float, float, float]]
) -> None:
    """The exact NPTN is in the area and no farther than shapely's nearest point."""
    disks = [Disk(x, y, r, ("uav", i)) for i, (x, y, r) in enumerate(circles)]
    area = movable_area(disks, quad_segs=256)
    r = nearest_point(tau, disks)
    if area.is_empty or area.area < 1e-3:
        return  # the polygonal approximation cannot judge (near-)empty lenses
    assert r is not None
    assert in_area(r.point, disks)
    ref = nearest_points(area, SPoint(tau))[0]
    d_ref = math.dist((ref.x, ref.y), tau)
    d_ours = math.dist(r.point, tau)
    assert d_ours <= d_ref + 1e-6
    # shapely's polygon lies inside the disks, within its chord error of the circles
    assert d_ours >= d_ref - 0.01 * max(c[2] for c in circles)
