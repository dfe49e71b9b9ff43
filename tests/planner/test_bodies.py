"""Specification of the capsule bodies and their clearances in ``planner.bodies``."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.bodies import (
    Capsules,
    ToolBodySizes,
    camera_capsule,
    plane_clearance,
    plate_capsules,
    segment_point_distance,
    sphere_clearance,
)
from solver.transforms import make_transform

coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, coord).map(np.array)
radius = st.floats(0.0, 0.5, allow_nan=False)
unit = st.tuples(coord, coord, coord).map(np.array).filter(lambda v: np.linalg.norm(v) > 0.1)


def _samples(a: np.ndarray, b: np.ndarray, n: int = 201) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return a + t * (b - a)


@settings(max_examples=200, deadline=None)
@given(point, point, point)
def test_segment_distance_is_the_nearest_point_of_the_segment(a, b, p):
    d = segment_point_distance(a, b, p)
    nearest_sample = np.linalg.norm(_samples(a, b) - p, axis=1).min()
    assert d <= nearest_sample + 1e-9
    assert d >= nearest_sample - np.linalg.norm(b - a) / 200 - 1e-9


@settings(max_examples=200, deadline=None)
@given(point, point, point)
def test_segment_distance_is_symmetric_in_the_ends(a, b, p):
    assert np.isclose(segment_point_distance(a, b, p), segment_point_distance(b, a, p))


@settings(max_examples=200, deadline=None)
@given(point, point, radius, unit, coord)
def test_plane_clearance_is_the_lowest_surface_point_above_the_plane(a, b, r, n, c):
    n = n / np.linalg.norm(n)
    caps = Capsules(a[None], b[None], np.array([r]), ("c",))
    gap = float(plane_clearance(caps, n, c)[0])
    lowest = (_samples(a, b) @ n).min() - r
    assert np.isclose(gap, lowest - c)


@settings(max_examples=200, deadline=None)
@given(point, point, radius, point, radius)
def test_sphere_clearance_is_the_gap_between_the_surfaces(a, b, r, p, R):
    caps = Capsules(a[None], b[None], np.array([r]), ("c",))
    gap = float(sphere_clearance(caps, p, R)[0])
    assert np.isclose(gap + r + R, segment_point_distance(a, b, p))
    # a sphere is a zero-length capsule: its clearance from a point is symmetric
    sphere = Capsules(p[None], p[None], np.array([R]), ("s",))
    assert np.isclose(float(sphere_clearance(sphere, a, r)[0]),
                      float(sphere_clearance(Capsules(a[None], a[None], np.array([r]), ("t",)),
                                             p, R)[0]))


@settings(max_examples=100, deadline=None)
@given(point, point, radius, st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
def test_clearances_do_not_change_under_a_rigid_motion(a, b, r, rx, ry, rz):
    from scipy.spatial.transform import Rotation

    T = make_transform(Rotation.from_rotvec([rx, ry, rz]).as_matrix(), [0.3, -0.2, 0.5])
    caps = Capsules(a[None], b[None], np.array([r]), ("c",))
    moved = caps.transformed(T)
    n, c, p = np.array([0.0, 0.0, 1.0]), 0.1, np.array([0.2, 0.1, -0.4])
    n_moved, p_moved = T[:3, :3] @ n, T[:3, :3] @ p + T[:3, 3]
    c_moved = c + n_moved @ T[:3, 3]
    assert np.isclose(plane_clearance(caps, n, c)[0], plane_clearance(moved, n_moved, c_moved)[0])
    assert np.isclose(sphere_clearance(caps, p, 0.1)[0], sphere_clearance(moved, p_moved, 0.1)[0])


@settings(max_examples=50, deadline=None)
@given(st.floats(0.05, 0.6), st.floats(0.05, 0.6), st.floats(0.0, 0.02), st.floats(0.0, 0.05))
def test_plate_capsules_cover_every_point_of_the_plate(w, h, thickness, margin):
    outline = np.array([[0.0, 0.0, 0.0], [w, 0.0, 0.0], [w, h, 0.0], [0.0, h, 0.0]])
    sizes = ToolBodySizes(plate_thickness_m=thickness, plate_margin_m=margin)
    caps = plate_capsules(outline, sizes)
    assert np.all(caps.radius_m <= np.hypot(sizes.plate_strip_radius_m, thickness / 2) + 1e-12)
    g = np.random.default_rng(0)
    pts = np.column_stack([
        g.uniform(-margin, w + margin, 2000), g.uniform(-margin, h + margin, 2000),
        g.uniform(-thickness / 2, thickness / 2, 2000),
    ])
    corners = np.array([[x, y, z] for x in (-margin, w + margin) for y in (-margin, h + margin)
                        for z in (-thickness / 2, thickness / 2)])
    pts = np.vstack([pts, corners])
    inside = np.any(
        segment_point_distance(caps.a[:, None], caps.b[:, None], pts[None])
        <= caps.radius_m[:, None] + 1e-9, axis=0,
    )
    assert inside.all()


def test_camera_capsule_runs_back_from_the_optical_centre_along_the_axis():
    T_flange_camera = make_transform(np.eye(3), [0.0, 0.05, 0.04])
    cap = camera_capsule(T_flange_camera, ToolBodySizes(camera_radius_m=0.04,
                                                        camera_length_m=0.1))
    np.testing.assert_allclose(cap.a[0], [0.0, 0.05, 0.04])
    np.testing.assert_allclose(cap.b[0], [0.0, 0.05, -0.06])
    assert cap.radius_m[0] == 0.04
