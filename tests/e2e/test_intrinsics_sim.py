"""``handeye intrinsics`` arm-driven on the simulated cell: the real ur_rtde
client drives the simulated controller over TCP, frames are rendered with
blur and noise through the configured lens and detected with OpenCV. The
rendering camera (camera.K/dist of configs/sim.yaml) is the truth the fit
must recover; the fit itself never starts from it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from service.config import CameraConfig, parse_config
from service.log.logreader import read_run
from service.run.intrinsics_run import run_intrinsics, write_intrinsics_files
from solver.intrinsics_report import distortion_difference_px, distortion_effect_difference
from solver.transforms import transform_error
from tests.service.sim_fixtures import free_loopback_host

pytestmark = pytest.mark.slow

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("intrinsics")
    doc = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    doc["sim"]["time_scale"] = 20.0
    doc["robot"]["host"] = free_loopback_host()
    doc["output"]["dir"] = str(tmp / "runs")
    cfg = parse_config(doc, source="sim.yaml")
    truth = cfg.camera.intrinsics()
    logs: list[str] = []
    outcome = run_intrinsics(cfg, yaml.safe_dump(doc), out_dir=tmp / "runs",
                             on_event=lambda ev: ev.kind == "log" and logs.append(ev.message))
    files = write_intrinsics_files(outcome, tmp / "out", cfg) if outcome.report else {}
    outcome.notes.extend(logs)
    return cfg, truth, outcome, files


def test_hand_eye_solved_with_the_fitted_intrinsics_is_within_1mm_and_a_tenth_degree(
    sim_run, demo_sim_run, tmp_path,
) -> None:
    """A calibration run's data (frames of the true camera: the session's demo run,
    tests/e2e/demo_run.py), solved with the camera model the intrinsics step fitted
    instead of the true one."""
    cfg, _, outcome, _ = sim_run

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                              text=True, timeout=280)

    ds = tmp_path / "dataset"
    assert cli("export", demo_sim_run[0]["mcap_path"], str(ds)).returncode == 0
    meta = yaml.safe_load((ds / "dataset.yaml").read_text())
    fitted = outcome.report.intrinsics
    meta["camera"]["K"] = np.asarray(fitted.K).tolist()
    meta["camera"]["dist"] = np.ravel(fitted.dist).tolist()
    (ds / "dataset.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    r = cli("solve", str(ds), "--json", "--intrinsics", "keep")
    assert r.returncode == 0, r.stderr[-2000:]
    solved = json.loads(r.stdout)
    X_true, Y_true = cfg.truth()
    for T, truth in ((solved["T_base_camera"], X_true), (solved["T_flange_target"], Y_true)):
        dr_deg, dt_mm = transform_error(np.asarray(T), truth)
        print(f"hand-eye with fitted intrinsics: {dt_mm:.3f} mm, {dr_deg:.4f} deg")
        assert dt_mm < 1.0 and dr_deg < 0.1


def test_the_run_captures_every_planned_view(sim_run) -> None:
    _, _, outcome, _ = sim_run
    assert outcome.error is None
    assert outcome.planned >= 15
    assert all(d is not None for d in outcome.detections)


def test_the_plan_says_why_candidate_views_were_not_chosen(sim_run) -> None:
    import re

    _, _, outcome, _ = sim_run
    line = next(m for m in outcome.notes if m.startswith("intrinsics plan: ")
                and "candidate views" in m)
    m = re.search(r"(\d+) candidate views: (\d+) out of the arm's reach \(no inverse-kinematics "
                  r"solution\), (\d+) not safe at the view.*?, (\d+) reachable and safe; "
                  r"(\d+) chosen", line)
    assert m, line
    total, no_ik, unsafe, feasible, chosen = map(int, m.groups())
    assert total == no_ik + unsafe + feasible and chosen <= feasible
    dropped = chosen - outcome.planned
    if dropped:
        assert any(f"{dropped} of the {chosen} chosen views dropped: " in n
                   and "the move there is not safe" in n for n in outcome.notes)


def test_focal_lengths_and_principal_point_within_half_a_percent(sim_run) -> None:
    _, truth, outcome, _ = sim_run
    K, Kt = outcome.report.intrinsics.K, truth.K
    assert K[0, 0] == pytest.approx(Kt[0, 0], rel=0.005)
    assert K[1, 1] == pytest.approx(Kt[1, 1], rel=0.005)
    assert abs(K[0, 2] - Kt[0, 2]) < 0.005 * Kt[0, 0]
    assert abs(K[1, 2] - Kt[1, 2]) < 0.005 * Kt[1, 1]


def test_distortion_within_a_tenth_of_a_pixel_over_the_whole_image(sim_run) -> None:
    """What the fitted distortion does differently from the lens, at every
    pixel of the image (corners included), up to a principal point shift and
    camera rotation (see :func:`distortion_effect_difference`)."""
    _, truth, outcome, _ = sim_run
    K, Kt = outcome.report.intrinsics.K, truth.K
    diff = distortion_effect_difference(outcome.report.intrinsics, truth)
    print(f"intrinsics: {len(outcome.report.per_view_rms_px)} views, fx "
          f"{K[0, 0] / Kt[0, 0] - 1:+.2e}, fy {K[1, 1] / Kt[1, 1] - 1:+.2e}, cx "
          f"{K[0, 2] - Kt[0, 2]:+.3f} px, cy {K[1, 2] - Kt[1, 2]:+.3f} px, distortion's effect "
          f"max {diff.max_px:.3f} px rms {diff.rms_px:.3f} px (displacement fields at the same "
          f"rays: {distortion_difference_px(outcome.report.intrinsics, truth):.3f} px), fixed "
          f"{outcome.report.fixed}, rms {outcome.report.rms_px:.3f} px")
    assert diff.max_px < 0.1


def test_features_reach_the_corners_and_borders_of_the_image(sim_run) -> None:
    _, _, outcome, _ = sim_run
    cov = outcome.report.coverage
    assert cov[0, 0] > 0 and cov[0, -1] > 0 and cov[-1, 0] > 0 and cov[-1, -1] > 0
    assert (cov[0] > 0).all() and (cov[-1] > 0).all()
    assert (cov[:, 0] > 0).all() and (cov[:, -1] > 0).all()


def test_every_fitted_parameter_has_a_finite_positive_sigma(sim_run) -> None:
    _, _, outcome, _ = sim_run
    sigma, fixed = outcome.report.sigma, set(outcome.report.fixed)
    assert set(sigma) | fixed == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}
    assert not set(sigma) & fixed
    assert all(np.isfinite(v) and v > 0 for v in sigma.values())


def test_written_camera_files_give_back_the_fit(sim_run) -> None:
    _, _, outcome, files = sim_run
    K = outcome.report.intrinsics.K
    ros = yaml.safe_load(Path(files["ros_camera_info"]).read_text())
    assert np.allclose(np.reshape(ros["camera_matrix"]["data"], (3, 3)), K)
    fs = cv2.FileStorage(files["opencv_yaml"], cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), K)
    fs.release()
    block = yaml.safe_load(Path(files["config_camera_block"]).read_text())["camera"]
    assert np.allclose(CameraConfig.model_validate(block).intrinsics().K, K, atol=1e-5)
    assert cv2.imread(files["coverage_png"]) is not None


def test_every_frame_is_in_the_run_log(sim_run) -> None:
    _, _, outcome, _ = sim_run
    log = read_run(outcome.mcap_path)
    assert len(log.samples) == len(outcome.views)
    assert log.metadata.get("mode") == "intrinsics"
