"""Corner noise of the simulated camera's images (run by hand).

Usage::

    .venv/bin/python benchmarks/sim_camera_noise.py [--repeats 3] [--config configs/sim.yaml ...]

For each sim cell config, the planner's stations (planned from the TRUE ``X``
and ``Y``, plus home) are rendered with the config's image formation
(``sim.render``) and with ``ideal: true``, the target is detected with
:func:`solver.detection.detect_target`, and the detected corners are compared
with the true projections of the target points. Printed per view: distance and
tilt of the target, and the RMS corner error [px] (per coordinate: the RMS of
all x and y errors) of the ideal and the default images (the latter over
``--repeats`` noise draws), then the median and range over the views.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planner.candidates import camera_target_from_flange  # noqa: E402
from planner.kinematics import fk  # noqa: E402
from planner.plan import plan_poses  # noqa: E402
from planner.visibility import pose_geometry  # noqa: E402
from service.config import load_config  # noqa: E402
from service.run.cell import plan_request  # noqa: E402
from solver.detection import detect_target  # noqa: E402
from solver.projection import project_points  # noqa: E402
from solver.render import ImageFormation, render_target  # noqa: E402
from solver.targets import target_center  # noqa: E402

CONFIGS = ("configs/sim.yaml", "configs/sim-eye-in-hand.yaml")


def corner_rms_px(image, spec, intrinsics, T_camera_target) -> float | None:
    """RMS per coordinate [px] of the detected corners against the truth, or None."""
    det = detect_target(image, spec)
    if det is None:
        return None
    truth = project_points(det.points_target_m, T_camera_target, intrinsics)
    return float(np.sqrt(np.mean((det.corners_px - truth) ** 2)))


def views(path: str):
    """``(config, [T_camera_target])`` of home and the planned stations."""
    cfg = load_config(ROOT / path)
    X, Y = cfg.truth()
    request = plan_request(cfg, X, Y)
    plan = plan_poses(request)
    flanges = [fk(request.model, request.q_home)] + [p.T_base_flange for p in plan.poses]
    return cfg, [camera_target_from_flange(cfg.setup, X, Y, T) for T in flanges]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", action="append", help="sim config(s); default both sim cells")
    ap.add_argument("--repeats", type=int, default=3, help="noise draws per view")
    args = ap.parse_args()
    all_default = []
    for path in args.config or CONFIGS:
        cfg, Ts = views(path)
        spec, intr = cfg.target.spec(), cfg.camera.intrinsics()
        formation = cfg.sim.render.image_formation()
        ideal = ImageFormation(ideal=True)
        print(f"\n{path} ({cfg.setup}), {intr.width}x{intr.height}, "
              f"f/{formation.f_number:g} focused at {formation.focus_distance_m:g} m")
        print(f"{'view':>5} {'dist m':>7} {'tilt deg':>8} {'ideal px':>9} {'default px':>11}")
        rows = []
        for k, T in enumerate(Ts):
            dist, tilt = (float(v) for v in pose_geometry(T, target_center(spec)))
            e_ideal = corner_rms_px(render_target(spec, intr, T, formation=ideal), spec, intr, T)
            rng = np.random.default_rng(k)
            draws = [corner_rms_px(render_target(spec, intr, T, rng=rng, formation=formation),
                                   spec, intr, T) for _ in range(args.repeats)]
            got = [d for d in draws if d is not None]
            e_def = float(np.sqrt(np.mean(np.square(got)))) if got else float("nan")
            rows.append(e_def)
            name = "home" if k == 0 else str(k)
            ideal_txt = "-" if e_ideal is None else f"{e_ideal:.4f}"
            missed = "" if len(got) == len(draws) else f"  ({len(draws) - len(got)} not found)"
            print(f"{name:>5} {dist:7.3f} {tilt:8.1f} {ideal_txt:>9} {e_def:11.3f}{missed}")
        r = np.array(rows)
        r = r[np.isfinite(r)]
        all_default.extend(r)
        print(f"default: median {np.median(r):.3f} px, range {r.min():.3f}-{r.max():.3f} px")
    a = np.array(all_default)
    print(f"\nall views, default image formation: median {np.median(a):.3f} px, "
          f"range {a.min():.3f}-{a.max():.3f} px")


if __name__ == "__main__":
    main()
