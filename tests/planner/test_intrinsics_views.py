"""Views planned for the intrinsics: the whole image, several tilts."""

from __future__ import annotations

from planner.intrinsics_views import intrinsics_view_candidates, select_views
from planner.visibility import predict_view
from solver.intrinsics_report import coverage_grid
from solver.synthetic import default_intrinsics, default_target


def test_candidates_keep_the_whole_target_inside_the_margin() -> None:
    intr, spec = default_intrinsics(), default_target()
    views = intrinsics_view_candidates(intr, spec, (0.5, 0.8), margin_px=25.0)
    assert len(views) == 2 * 5 * 9
    for v in views:
        pv = predict_view(intr, spec, v.T_camera_target)
        assert pv.in_view and pv.margin_px >= 25.0 - 1e-6


def test_selected_views_reach_every_corner_of_the_image_with_every_tilt() -> None:
    intr, spec = default_intrinsics(), default_target()
    views = intrinsics_view_candidates(intr, spec, (0.5, 0.7, 0.9))
    chosen = select_views(views, intr, 20)
    assert len(chosen) == 20
    grid = coverage_grid([v.corners_px for v in chosen], intr.width, intr.height, (6, 8))
    assert grid[0, 0] and grid[0, -1] and grid[-1, 0] and grid[-1, -1]
    assert {v.tilt for v in chosen} == {"flat", "+x", "-x", "+y", "-y"}
