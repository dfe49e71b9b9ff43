"""Time to grab and detect one frame from a GenICam camera (run by hand).

    .venv/bin/python benchmarks/genicam_grab.py [--frames N] [--size 1280x1024]

Starts Aravis' fake GigE Vision camera (``arv-fake-gv-camera-0.8``) on
127.0.0.1 (stop any other fake camera first: GVCP's port 3956 is fixed),
opens it with the ``genicam`` driver (software trigger, Mono8) and times, per
frame, with one OpenCV thread:

- ``grab``: :meth:`GenICamCamera.grab` — software trigger, exposure,
  GVSP transfer over loopback, conversion to an 8-bit image;
- ``detect (no target)``: :func:`solver.detection.detect_target` on the
  grabbed frame (the fake camera sends a test pattern, so this is the full
  no-board cascade, the slowest case);
- ``detect (board)``: the same on a rendered 10x7 checkerboard of the same
  size, the cost on a frame where the target is found;
- ``grab + detect``: grab plus detect (board), the cost of one station's
  frame.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.camera.genicam import GenICamCamera  # noqa: E402
from solver.detection import detect_target  # noqa: E402
from solver.problem import Intrinsics  # noqa: E402
from solver.render import RenderOptions, render_target  # noqa: E402
from solver.synthetic import default_target, random_camera_target_pose  # noqa: E402

ADDRESS = "127.0.0.1"


def _start_fake(serial: str) -> subprocess.Popen:
    program = shutil.which("arv-fake-gv-camera-0.8")
    if program is None:
        sys.exit("arv-fake-gv-camera-0.8 not found (Debian aravis-tools; python3 dev.py test)")
    proc = subprocess.Popen([program, "-i", ADDRESS, "-s", serial],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    return proc


def _stats(name: str, seconds: list[float]) -> str:
    ms = 1e3 * np.asarray(seconds)
    return (f"{name:<20} median {np.median(ms):7.1f} ms   p90 {np.percentile(ms, 90):7.1f} ms"
            f"   min {ms.min():7.1f} ms")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--size", default="1280x1024", help="region WxH to acquire")
    args = p.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    cv2.setNumThreads(1)
    spec = default_target()
    K = np.array([[1.15 * w * 0.78, 0, w / 2], [0, 1.15 * w * 0.78, h / 2], [0, 0, 1.0]])
    intr = Intrinsics(K=K, dist=np.zeros(5), width=w, height=h)
    board = render_target(spec, intr, random_camera_target_pose(intr, spec,
                                                                np.random.default_rng(0)),
                          RenderOptions(blur_sigma_px=0.7, noise_std=2.0))
    proc = _start_fake("BENCH1")
    try:
        cam = GenICamCamera(ADDRESS, w, h, pixel_format="Mono8", timeout_s=2.0)
        cam.grab()
        grab, no_target, with_board, total = [], [], [], []
        for _ in range(args.frames):
            t0 = time.perf_counter()
            frame = cam.grab()
            t1 = time.perf_counter()
            detect_target(frame.image, spec)
            t2 = time.perf_counter()
            found = detect_target(board, spec)
            t3 = time.perf_counter()
            assert found is not None
            grab.append(t1 - t0)
            no_target.append(t2 - t1)
            with_board.append(t3 - t2)
            total.append((t1 - t0) + (t3 - t2))
        cam.close()
    finally:
        proc.terminate()
        proc.wait(5)
    print(f"genicam fake GigE Vision camera on {ADDRESS}, {w}x{h} Mono8, software trigger, "
          f"{args.frames} frames, 1 OpenCV thread")
    for name, values in (("grab", grab), ("detect (no target)", no_target),
                         ("detect (board)", with_board), ("grab + detect", total)):
        print(_stats(name, values))
    return 0


if __name__ == "__main__":
    sys.exit(main())
