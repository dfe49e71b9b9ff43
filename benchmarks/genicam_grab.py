"""Time to grab and detect one frame from a GenICam camera, and time to fail
when the camera stops (run by hand).

    .venv/bin/python benchmarks/genicam_grab.py [--frames N] [--size 1280x1024]
        [--stops N] [--frame-timeout S]

Starts Aravis' fake GigE Vision camera (``arv-fake-gv-camera-0.8``) on
127.0.0.1 (GVCP's port 3956 is fixed: it waits for the lock the genicam tests
take, ``/tmp/handeye-fake-gv-camera.lock``), opens it with the ``genicam``
driver (software trigger, Mono8) and times, per frame, with one OpenCV
thread:

- ``grab``: :meth:`GenICamCamera.grab` — software trigger, exposure,
  GVSP transfer over loopback, conversion to an 8-bit image;
- ``detect (no target)``: :func:`solver.detection.detect_target` on the
  grabbed frame (the fake camera sends a test pattern, so this is the full
  no-board cascade, the slowest case);
- ``detect (board)``: the same on a rendered 10x7 checkerboard of the same
  size, the cost on a frame where the target is found;
- ``grab + detect``: grab plus detect (board), the cost of one station's
  frame.

Then, ``--stops`` times each, it stops the camera after a good grab and times
the grabs that fail (the driver promises the frame timeout plus
``GRAB_GRACE_S``) and the first grab once the camera answers again:

- ``pause``: SIGSTOP, packets go unanswered, like a pulled cable; then
  SIGCONT;
- ``terminate``: the process ends, like a camera whose power was cut; then a
  new one starts.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.camera.base import CameraError  # noqa: E402
from service.camera.genicam import GRAB_GRACE_S, GenICamCamera  # noqa: E402
from solver.detection import detect_target  # noqa: E402
from solver.problem import Intrinsics  # noqa: E402
from solver.render import RenderOptions, render_target  # noqa: E402
from solver.synthetic import default_target, random_camera_target_pose  # noqa: E402

ADDRESS = "127.0.0.1"
LOCK = Path("/tmp/handeye-fake-gv-camera.lock")  # shared with tests/service/genicam_fixtures.py
SERIAL = "BENCH1"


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
            f"   min {ms.min():7.1f} ms   max {ms.max():7.1f} ms")


def _timed_grab(cam: GenICamCamera) -> tuple[float, bool]:
    """Seconds one grab took, and whether it delivered a frame."""
    t0 = time.perf_counter()
    try:
        cam.grab()
        ok = True
    except CameraError:
        ok = False
    return time.perf_counter() - t0, ok


def _time_to_fail(proc: subprocess.Popen, how: str, trials: int, timeout_s: float,
                  size: tuple[int, int]) -> tuple[subprocess.Popen, dict[str, list[float]]]:
    """Stop the camera ``trials`` times (``pause`` or ``terminate``) and time the grabs.

    Returns the running fake camera process and, per name, the times [s]:
    ``1st failing grab``, ``2nd failing grab`` (Aravis is still closing the
    connection that failed) and ``1st grab back`` (once the camera answers).
    """
    times: dict[str, list[float]] = {"1st failing grab": [], "2nd failing grab": [],
                                     "1st grab back": []}
    cam = GenICamCamera(ADDRESS, *size, pixel_format="Mono8", timeout_s=timeout_s)
    try:
        for _ in range(trials):
            cam.grab()
            if how == "pause":
                os.kill(proc.pid, signal.SIGSTOP)
            else:
                proc.terminate()
                proc.wait(5)
            for name in ("1st failing grab", "2nd failing grab"):
                seconds, ok = _timed_grab(cam)
                if ok:
                    sys.exit(f"a grab from the stopped camera ({how}) delivered a frame")
                times[name].append(seconds)
            if how == "pause":
                os.kill(proc.pid, signal.SIGCONT)
            else:
                proc = _start_fake(SERIAL)
            seconds, ok = _timed_grab(cam)
            if not ok:  # a reopen that took longer than one grab is used by the next
                seconds, ok = _timed_grab(cam)
            times["1st grab back"].append(seconds if ok else float("nan"))
    finally:
        cam.close()
    return proc, times


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--size", default="1280x1024", help="region WxH to acquire")
    p.add_argument("--stops", type=int, default=3,
                   help="camera stops to time per kind (pause, terminate)")
    p.add_argument("--frame-timeout", type=float, default=1.0,
                   help="frame timeout of the stop trials [s]")
    args = p.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    cv2.setNumThreads(1)
    spec = default_target()
    K = np.array([[1.15 * w * 0.78, 0, w / 2], [0, 1.15 * w * 0.78, h / 2], [0, 0, 1.0]])
    intr = Intrinsics(K=K, dist=np.zeros(5), width=w, height=h)
    board = render_target(spec, intr, random_camera_target_pose(intr, spec,
                                                                np.random.default_rng(0)),
                          RenderOptions(blur_sigma_px=0.7, noise_std=2.0))
    lock = LOCK.open("w")
    fcntl.flock(lock, fcntl.LOCK_EX)
    proc = _start_fake(SERIAL)
    stops: dict[str, dict[str, list[float]]] = {}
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
        for how in ("pause", "terminate"):
            if args.stops > 0:
                proc, stops[how] = _time_to_fail(proc, how, args.stops, args.frame_timeout,
                                                 (w, h))
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.terminate()
            proc.wait(5)
        lock.close()
    print(f"genicam fake GigE Vision camera on {ADDRESS}, {w}x{h} Mono8, software trigger, "
          f"{args.frames} frames, 1 OpenCV thread")
    for name, values in (("grab", grab), ("detect (no target)", no_target),
                         ("detect (board)", with_board), ("grab + detect", total)):
        print(_stats(name, values))
    for how, times in stops.items():
        print(f"camera stopped ({how}), frame timeout {args.frame_timeout:g} s, limit "
              f"{args.frame_timeout + GRAB_GRACE_S:g} s, {args.stops} stops")
        for name, values in times.items():
            print(_stats(name, values))
    return 0


if __name__ == "__main__":
    sys.exit(main())
