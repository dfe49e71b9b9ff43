"""Soak, load and disk-full runs of the REST service against the simulated cell, measured.

Run by hand (minutes; the real server, the real runner, the simulated controller on its own
loopback address)::

    .venv/bin/python benchmarks/service_lifecycle.py --soak 30 --readers 50 --disk-full

soak
    N consecutive one-click runs (``POST /calibrations``, followed to ``end``); after each,
    the server process's open file descriptors, threads, resident memory and child processes.
load
    One unwatched run, then one run watched by R concurrent readers (half follow its event
    stream, half poll its record, the job list and ``/transform`` every ``--poll-s``); errors,
    requests, the run time (as the server recorded it) of both, and the CPU time of the
    service, the simulated controller and the readers. All share this machine's cores;
    ``--reader-nice`` runs the readers lower, standing in for clients on other machines,
    and ``--http-nice`` sets the service's ``api.http_nice``. Each run starts ``--settle-s``
    after the last ended, on an idle service whose next run process has warmed up.
disk full
    A run whose output area is a small tmpfs (as root; else a file size limit): how it ends,
    what the job says, and how much of its run log is readable.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.log.logreader import read_run  # noqa: E402
from tests.api.lifecycle_fixtures import (  # noqa: E402
    SizeLimitedArea,
    cpu_seconds,
    job_run_s,
    proc_stats,
    run_to_end,
    soak,
    watched_run,
    write_cell_yaml,
)
from tests.api.server_fixtures import LiveServer  # noqa: E402


def run_soak(tmp: Path, n_runs: int, body: dict, time_scale: float) -> None:
    server = LiveServer(write_cell_yaml(tmp / "soak", time_scale=time_scale)).start()
    try:
        before = proc_stats(server.proc.pid)
        print(f"\n## soak: {n_runs} consecutive runs {body or '(one-click defaults)'}, "
              f"time scale {time_scale}")
        print(f"{'run':>4} {'state':>10} {'run_s':>7} {'fds':>5} {'threads':>8} "
              f"{'rss_MiB':>8} {'children':>9}")
        print(f"{'0':>4} {'(idle)':>10} {'':>7} {before.fds:>5} {before.threads:>8} "
              f"{before.rss_mib:>8.1f} {before.children:>9}")

        def show(r) -> None:
            s = r.stats
            print(f"{r.run:>4} {r.state:>10} {r.run_s:>7.1f} {s.fds:>5} {s.threads:>8} "
                  f"{s.rss_mib:>8.1f} {s.children:>9}", flush=True)

        rows = soak(server, n_runs, on_row=show, **body)
        first, last = rows[0].stats, rows[-1].stats
        print(f"growth run 1 -> {n_runs}: fds {last.fds - first.fds:+d}, threads "
              f"{last.threads - first.threads:+d}, rss {last.rss_mib - first.rss_mib:+.1f} MiB, "
              f"children {last.children - first.children:+d}; "
              f"{sum(r.state == 'succeeded' for r in rows)}/{n_runs} succeeded")
    finally:
        server.stop()


def run_load(tmp: Path, n_readers: int, body: dict, time_scale: float, poll_s: float,
             http_nice: int | None, reader_nice: int, settle_s: float) -> None:
    api = {} if http_nice is None else {"api": {"http_nice": http_nice}}
    server = LiveServer(write_cell_yaml(tmp / "load", time_scale=time_scale, **api)).start()
    try:
        print(f"\n## load: {n_readers} concurrent readers during a run {body or ''}, "
              f"pollers every {poll_s} s, time scale {time_scale}, api.http_nice "
              f"{'(config default)' if http_nice is None else http_nice}, readers' nice "
              f"+{reader_nice}")
        pid = server.proc.pid

        def measured(fn):
            s0, h0 = cpu_seconds(pid), resource.getrusage(resource.RUSAGE_SELF)
            out = fn()
            s1, h1 = cpu_seconds(pid), resource.getrusage(resource.RUSAGE_SELF)
            harness = (h1.ru_utime + h1.ru_stime) - (h0.ru_utime + h0.ru_stime)
            return out, (s1.own - s0.own, s1.children - s0.children, harness)

        time.sleep(settle_s)  # each run starts on an idle service, as an operator's click
        plain, cpu0 = measured(lambda: run_to_end(server, **body))
        time.sleep(settle_s)
        watched, cpu1 = measured(lambda: watched_run(server, n_readers, poll_s=poll_s,
                                                          reader_nice=reader_nice, **body))
        t0, t1 = job_run_s(plain), job_run_s(watched.job)
        print(f"{'run':>10} {'state':>10} {'run_s':>7} {'readers':>8} {'requests':>9} "
              f"{'errors':>7} {'cpu_service_s':>14} {'cpu_children_s':>15} {'cpu_readers_s':>14}")
        for name, job, t, n, req, err, cpu in (
            ("unwatched", plain, t0, 0, 0, 0, cpu0),
            ("watched", watched.job, t1, n_readers, watched.requests, len(watched.errors), cpu1),
        ):
            print(f"{name:>10} {job['state']:>10} {t:>7.1f} {n:>8} {req:>9} {err:>7} "
                  f"{cpu[0]:>14.1f} {cpu[1]:>15.1f} {cpu[2]:>14.1f}")
        print(f"run time watched / unwatched: {t1 / t0:.2f}; streams that got `end`: "
              f"{sum(bool(e) for e in watched.ends)}/{len(watched.ends)}")
        print("cpu_service_s: the service process (the HTTP server, the job records); "
              "cpu_children_s: its children (the run process, the simulated controller, "
              "ur_rtde's worker, the next run's process warming up); cpu_readers_s: this "
              "process, whose reader clients share the machine's cores with the service")
        for e in watched.errors[:10]:
            print("  error:", e)
    finally:
        server.stop()


def run_disk_full(tmp: Path, size_mib: float, body: dict, time_scale: float) -> None:
    area = SizeLimitedArea(tmp / "full" / "runs", int(size_mib * (1 << 20)))
    try:
        cell = write_cell_yaml(tmp / "full", time_scale=time_scale,
                               output={"dir": str(area.path)})
        with area.limit_children():
            server = LiveServer(cell).start()
        try:
            print(f"\n## disk full: output area of {size_mib} MiB ({area.kind})")
            t = time.monotonic()
            job = run_to_end(server, **body)
            took = time.monotonic() - t
            log = read_run(job["mcap_path"])
            print(f"state {job['state']} after {took:.1f} s at step "
                  f"{job['progress'].get('step')}; error: {job['error']}")
            print(f"run log: {len(log.samples)} frames readable, truncated {log.truncated}, "
                  f"config kept {bool(log.config_text)}")
        finally:
            server.stop()
    finally:
        area.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--soak", type=int, default=0, metavar="N", help="consecutive runs")
    ap.add_argument("--readers", type=int, default=0, metavar="R", help="concurrent readers")
    ap.add_argument("--poll-s", type=float, default=0.2,
                    help="how often each polling reader asks for the job, list, transform [s]")
    ap.add_argument("--http-nice", type=int, default=None,
                    help="api.http_nice for the load run (default: the config's)")
    ap.add_argument("--reader-nice", type=int, default=0,
                    help="run the reader clients this many nice steps lower (as if elsewhere)")
    ap.add_argument("--settle-s", type=float, default=5.0,
                    help="idle time before each load run [s]: the next run's process warms up")
    ap.add_argument("--disk-full", action="store_true", help="a run on a full output area")
    ap.add_argument("--disk-mib", type=float, default=3.0, help="size of that area [MiB]")
    ap.add_argument("--n-poses", type=int, default=None,
                    help="stations per run (default: the config's, a one-click run)")
    ap.add_argument("--time-scale", type=float, default=20.0,
                    help="simulated seconds per wall second of the simulated arm")
    args = ap.parse_args()
    if not (args.soak or args.readers or args.disk_full):
        ap.error("choose at least one of --soak N, --readers R, --disk-full")
    body = {"n_poses": args.n_poses} if args.n_poses else {}
    with tempfile.TemporaryDirectory(prefix="handeye-bench-") as tmp:
        if args.soak:
            run_soak(Path(tmp), args.soak, body, args.time_scale)
        if args.readers:
            run_load(Path(tmp), args.readers, body, args.time_scale, args.poll_s, args.http_nice,
                     args.reader_nice, args.settle_s)
        if args.disk_full:
            run_disk_full(Path(tmp), args.disk_mib, body, args.time_scale)
    return 0


if __name__ == "__main__":
    sys.exit(main())
