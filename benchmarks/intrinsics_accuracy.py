"""Accuracy of ``handeye intrinsics`` on the simulated cell (run by hand).

Usage::

    PYTHONPATH=. .venv/bin/python -m benchmarks.intrinsics_accuracy [--seeds 7 8 9] [--views 40]

For each seed (``sim.seed``: the rendered images' noise and the arm's
reported error), the arm-driven intrinsics run of ``configs/sim.yaml`` is made
as in ``tests/e2e/test_intrinsics_sim.py`` (real ur_rtde client against the
simulated controller, frames rendered through the configured lens with the
physical image formation, detected with OpenCV) and its fit compared with the
rendering camera. Printed per seed: views fitted, the plan's predicted
distortion error (1 sigma, worst pixel), relative error of fx and fy, error of
cx and cy [px], the distortion's effect max/RMS difference over the whole image
[px] (:func:`solver.intrinsics_report.distortion_effect_difference`), the
displacement-field difference at the same rays [px]
(:func:`solver.intrinsics_report.distortion_difference_px`), the distortion
coefficients held at zero, and the wall time of the run and fit [s].
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.config import parse_config  # noqa: E402
from service.run.intrinsics_run import run_intrinsics  # noqa: E402
from solver.intrinsics_report import (  # noqa: E402
    distortion_difference_px,
    distortion_effect_difference,
)
from tests.service.sim_fixtures import free_loopback_host  # noqa: E402


def one_run(seed: int, n_views: int, out: Path) -> dict:
    """Run the simulated intrinsics step with ``sim.seed = seed``; its figures."""
    doc = yaml.safe_load((ROOT / "configs/sim.yaml").read_text())
    doc["sim"].update(time_scale=20.0, seed=seed)
    doc["robot"]["host"] = free_loopback_host()
    doc["output"]["dir"] = str(out)
    cfg = parse_config(doc, source="sim.yaml")
    truth = cfg.camera.intrinsics()
    plan: list[str] = []

    def on_event(ev) -> None:
        text = getattr(ev, "message", "") or ""
        if "intrinsics plan" in text:
            plan.append(text)

    t0 = time.perf_counter()
    outcome = run_intrinsics(cfg, yaml.safe_dump(doc), out_dir=out, n_views=n_views,
                             on_event=on_event)
    seconds = time.perf_counter() - t0
    if outcome.report is None:
        return {"seed": seed, "error": outcome.error}
    r = outcome.report
    K, Kt = r.intrinsics.K, truth.K
    effect = distortion_effect_difference(r.intrinsics, truth)
    predicted = plan[0].split("up to ")[1].split(" px")[0] if plan else "?"
    return {
        "seed": seed, "views": len(r.per_view_rms_px), "predicted": predicted,
        "fx": K[0, 0] / Kt[0, 0] - 1, "fy": K[1, 1] / Kt[1, 1] - 1,
        "cx": K[0, 2] - Kt[0, 2], "cy": K[1, 2] - Kt[1, 2],
        "max": effect.max_px, "rms": effect.rms_px,
        "field": distortion_difference_px(r.intrinsics, truth),
        "fixed": ",".join(r.fixed) or "-", "time": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[7, 8, 9])
    ap.add_argument("--views", type=int, default=40, help="views to plan")
    args = ap.parse_args()
    print(f"{'seed':>4} {'views':>5} {'pred px':>7} {'fx rel':>9} {'fy rel':>9} {'cx px':>7} "
          f"{'cy px':>7} {'dist max':>8} {'dist rms':>8} {'field':>6} {'fixed':>5} {'time s':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            row = one_run(seed, args.views, Path(tmp) / str(seed))
            if "error" in row:
                print(f"{seed:>4} failed: {row['error']}")
                continue
            print(f"{row['seed']:>4} {row['views']:>5} {row['predicted']:>7} {row['fx']:>+9.2e} "
                  f"{row['fy']:>+9.2e} {row['cx']:>+7.3f} {row['cy']:>+7.3f} {row['max']:>8.3f} "
                  f"{row['rms']:>8.3f} {row['field']:>6.3f} {row['fixed']:>5} "
                  f"{row['time']:>6.1f}", flush=True)


if __name__ == "__main__":
    main()
