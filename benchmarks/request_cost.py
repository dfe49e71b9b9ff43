"""CPU time the service spends per read request, measured (run by hand).

Starts the real server on the simulated cell, runs one calibration so there is a job and an
active transform, then sends ``--n`` sequential GETs to each read route and prints the server
process's CPU time (user + system, from /proc) and this client's per request::

    .venv/bin/python benchmarks/request_cost.py [--n 500]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import httpx  # noqa: E402

from tests.api.lifecycle_fixtures import AUTH, cpu_seconds, run_to_end, write_cell_yaml  # noqa: E402
from tests.api.server_fixtures import LiveServer  # noqa: E402


def _own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500, help="requests per route")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="handeye-bench-") as tmp:
        server = LiveServer(write_cell_yaml(Path(tmp))).start()
        try:
            job_id = run_to_end(server)["id"]
            routes = {"GET /calibrations/{id}": f"/calibrations/{job_id}",
                      "GET /calibrations?limit=5": "/calibrations?limit=5",
                      "GET /transform": "/transform", "GET /health": "/health"}
            print(f"{'route':>28} {'server_ms_per_req':>18} {'client_ms_per_req':>18}")
            with httpx.Client(base_url=server.url, headers=AUTH) as client:
                for name, path in routes.items():
                    client.get(path).raise_for_status()
                    s0, c0 = cpu_seconds(server.proc.pid).own, _own_cpu_s()
                    for _ in range(args.n):
                        client.get(path)
                    s1, c1 = cpu_seconds(server.proc.pid).own, _own_cpu_s()
                    print(f"{name:>28} {(s1 - s0) / args.n * 1e3:>18.2f} "
                          f"{(c1 - c0) / args.n * 1e3:>18.2f}")
        finally:
            server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
