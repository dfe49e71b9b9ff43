"""Frames per second of the dashboard's live view during a real run (run by hand).

    .venv/bin/python benchmarks/live_view.py [--time-scale 1] [--n-poses 8]

Starts ``handeye serve`` on the simulated cell (its own process, real runner,
simulated UR controller), starts a calibration through the REST API and polls
``/calibrations/{id}/frame.jpg`` every 50 ms as the dashboard does (it polls
every 150 ms). Prints, for frames grabbed while the arm moved and for all
frames, how many distinct frames arrived per second of run time, and the
longest gap between two frames while the arm moved.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import httpx
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.api.server_fixtures import LiveServer, sim_doc  # noqa: E402
from tests.service.sim_fixtures import free_loopback_host  # noqa: E402

TOKEN = "live-view-benchmark-token-0123"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-scale", type=float, default=1.0,
                    help="simulated controller speed-up (1 = real time)")
    ap.add_argument("--n-poses", type=int, default=8)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        doc = sim_doc(Path(tmp), token=TOKEN)
        doc["sim"]["time_scale"] = args.time_scale
        doc["robot"]["host"] = free_loopback_host()
        doc["plan"]["n_poses"] = args.n_poses
        doc["output"]["live"] = {"enabled": False}
        cfg = Path(tmp) / "cell.yaml"
        cfg.write_text(yaml.safe_dump(doc))
        server = LiveServer(cfg).start()
        auth = {"Authorization": f"Bearer {TOKEN}"}
        try:
            job = httpx.post(server.url + "/calibrations", json={}, headers=auth).json()["id"]
            seen: dict[str, tuple[float, str]] = {}
            t0 = time.monotonic()
            while True:
                r = httpx.get(f"{server.url}/calibrations/{job}/frame.jpg", headers=auth)
                if r.status_code == 200:
                    seq = r.headers["X-Frame-Seq"]
                    if seq not in seen:
                        seen[seq] = (time.monotonic() - t0, r.headers["X-Frame-Label"])
                state = httpx.get(f"{server.url}/calibrations/{job}", headers=auth).json()["state"]
                if state in ("succeeded", "failed", "cancelled"):
                    break
                time.sleep(0.05)
            run_s = time.monotonic() - t0
        finally:
            server.stop()
    times = sorted(seen.values())
    moving = [t for t, label in times if label.startswith("moving")]
    gaps = [b - a for a, b in zip(moving, moving[1:], strict=False) if b - a < 2.0]
    span = (moving[-1] - moving[0]) if len(moving) > 1 else float("nan")
    print(f"run {state} in {run_s:.1f} s, time scale {args.time_scale}, {args.n_poses} poses")
    print("| frames | count | per second |")
    print("|---|---|---|")
    print(f"| all | {len(times)} | {len(times) / run_s:.2f} (of run time) |")
    print(f"| while moving | {len(moving)} | {len(moving) / span:.2f} (of the moving span) |")
    if gaps:
        gaps.sort()
        print(f"median gap while moving {gaps[len(gaps) // 2] * 1000:.0f} ms, "
              f"95th percentile {gaps[int(0.95 * (len(gaps) - 1))] * 1000:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
