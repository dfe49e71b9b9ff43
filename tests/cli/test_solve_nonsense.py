"""``handeye solve`` never exits 0 on nonsense: one line naming the cause and the fix.

Each nonsense dataset is the good rendered dataset (real OpenCV detection on
rendered images) with one mistake a user makes; errors in the input exit 2, a
solvable but implausible result is NOT ACCEPTED (exit 3).
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from service.dataset import write_dataset
from service.exitcodes import ExitCode
from solver.problem import Intrinsics, TargetSpec
from solver.transforms import make_transform, rotvec_to_matrix

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "datasets"
TARGET = TargetSpec(type="checkerboard", squares_x=9, squares_y=6, square_size_m=0.03)
INTR = Intrinsics(K=[[1400, 0, 640], [0, 1400, 512], [0, 0, 1]], dist=[-0.05, 0.02, 0, 0, 0],
                  width=1280, height=1024)
X_TRUE = make_transform(rotvec_to_matrix([1.9, 0.1, -0.2]), [0.2, 1.1, 0.5])
Y_TRUE = make_transform(rotvec_to_matrix([np.pi, 0.02, 0.03]), [-0.1, 0.06, 0.01])


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    from solver.render import RenderOptions, render_target
    from solver.synthetic import random_station_poses

    rng = np.random.default_rng(3)
    poses = random_station_poses("eye_to_hand", INTR, TARGET, X_TRUE, Y_TRUE, 10, rng)
    images = [render_target(TARGET, INTR, np.linalg.inv(X_TRUE) @ T @ Y_TRUE,
                            RenderOptions(blur_sigma_px=0.6, noise_std=1.5), rng=rng)
              for T in poses]
    folder = tmp_path_factory.mktemp("good")
    write_dataset(folder, setup="eye_to_hand", target=TARGET, intrinsics=INTR, images=images,
                  T_base_flange=poses)
    return folder


def mutated(good: Path, tmp_path: Path, edit) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(good, out)
    doc = yaml.safe_load((out / "dataset.yaml").read_text())
    edit(doc, out)
    (out / "dataset.yaml").write_text(yaml.safe_dump(doc))
    return out


def in_millimetres(doc, folder):
    for s in doc["samples"]:
        s["tcp_pose"][:3] = [1000.0 * v for v in s["tcp_pose"][:3]]


def in_degrees(doc, folder):
    for s in doc["samples"]:
        s["tcp_pose"][3:] = [float(np.degrees(v)) for v in s["tcp_pose"][3:]]


def setup_swapped(doc, folder):
    doc["setup"] = "eye_in_hand"


def square_10x_too_large(doc, folder):
    doc["target"]["square_size_m"] *= 10


def images_800x600_camera_640x480(doc, folder):
    for p in (folder / "images").glob("*.png"):
        cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p), cv2.IMREAD_UNCHANGED), (800, 600)))
    doc["camera"].update(width=640, height=480,
                         K=[[700.0, 0.0, 320.0], [0.0, 700.0, 240.0], [0.0, 0.0, 1.0]])


def every_sample_twice(doc, folder):
    copies = []
    for i, s in enumerate(doc["samples"]):  # copies in new files, not just the same paths
        shutil.copy(folder / s["image"], folder / f"images/again-{i:03d}.png")
        copies.append({**s, "image": f"images/again-{i:03d}.png"})
    doc["samples"] += copies


def focal_length_0(doc, folder):
    doc["camera"]["K"][0][0] = 0.0


NONSENSE = {
    "flange positions in millimetres": (in_millimetres, "tcp_pose looks like millimetres"),
    "rotation vectors in degrees": (in_degrees, "tcp_pose rotation vectors look like degrees"),
    "setup swapped": (setup_swapped, "is this eye_to_hand? set setup: eye_to_hand"),
    "square size 10x too large": (square_10x_too_large,
                                  "target.square_size_m: 0.3 m looks 10.0x too large"),
    "800x600 images, intrinsics for 640x480": (
        images_800x600_camera_640x480, "images are 800x600 but the camera is 640x480"),
    "every sample twice": (every_sample_twice, "samples 0 and 10 are the same image"),
    "focal length 0": (focal_length_0, "camera.K: focal length fx = 0 px"),
}


def test_the_good_dataset_solves_plausible_with_exit_0(good):
    r = run("solve", str(good), "--json")
    assert r.returncode == ExitCode.SUCCESS, r.stderr
    out = json.loads(r.stdout)
    assert out["plausibility"] == {"plausible": True, "findings": []}
    assert "accepted" not in out


@pytest.mark.parametrize("name", list(NONSENSE))
def test_nonsense_ends_with_one_line_naming_cause_and_fix_and_exit_2(good, tmp_path, name):
    edit, expected = NONSENSE[name]
    r = run("solve", str(mutated(good, tmp_path, edit)))
    assert r.returncode == ExitCode.INPUT_ERROR, r.stdout + r.stderr
    assert r.stdout == "" and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("handeye: error: ") and "dataset.yaml" in lines[0]
    assert expected in lines[0]


def test_a_square_size_half_again_too_large_is_solved_but_not_accepted_exit_3(good, tmp_path):
    ds = mutated(good, tmp_path, lambda d, f: d["target"].update(square_size_m=0.045))
    r = run("solve", str(ds), "--json")
    assert r.returncode == ExitCode.NOT_ACCEPTED, r.stderr
    out = json.loads(r.stdout)
    assert out["accepted"] is False
    assert out["why"][0].startswith("target.square_size_m: 0.045 m looks 1.5x too large")
    assert out["plausibility"]["findings"][0]["severity"] == "suspect"


def test_the_not_accepted_summary_gives_the_reason(good, tmp_path):
    ds = mutated(good, tmp_path, lambda d, f: d["target"].update(square_size_m=0.045))
    r = run("solve", str(ds))
    assert r.returncode == ExitCode.NOT_ACCEPTED
    assert "NOT ACCEPTED: target.square_size_m: 0.045 m looks 1.5x too large" in r.stdout


@pytest.mark.skipif(not SHARED.exists(), reason=f"real datasets not found at {SHARED}")
@pytest.mark.parametrize("name,right", [("visp-franka-eye-in-hand", "eye_in_hand"),
                                        ("visp-franka-eye-to-hand", "eye_to_hand")])
def test_a_real_dataset_with_its_setup_swapped_is_diagnosed(tmp_path, name, right):
    wrong = "eye_to_hand" if right == "eye_in_hand" else "eye_in_hand"
    ds = mutated(SHARED / name, tmp_path, lambda d, f: d.update(setup=wrong))
    r = run("solve", str(ds))
    assert r.returncode == ExitCode.INPUT_ERROR
    assert f"is this {right}? set setup: {right}" in r.stderr


@pytest.mark.skipif(not SHARED.exists(), reason=f"real datasets not found at {SHARED}")
@pytest.mark.parametrize("name", ["visp-franka-eye-in-hand", "visp-franka-eye-to-hand",
                                  "rwhe-kuka2-eye-in-hand"])
def test_a_real_dataset_as_given_is_plausible(name):
    r = run("solve", str(SHARED / name), "--json")
    assert r.returncode == ExitCode.SUCCESS, r.stderr
    assert json.loads(r.stdout)["plausibility"]["plausible"] is True
