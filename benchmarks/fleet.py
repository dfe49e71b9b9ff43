"""A fleet of simulated cells on one shared PostgreSQL store and one S3 archive, measured.

Run by hand (minutes; 2 cores make 20 cells very slow, a small fleet checks it)::

    .venv/bin/python benchmarks/fleet.py --cells 20 --minutes 10
    .venv/bin/python benchmarks/fleet.py --cells 3 --minutes 2 --outage

Each cell is a real ``serve`` process (:class:`tests.api.server_fixtures.LiveServer`) with its
own copy of ``configs/sim.yaml`` (time-scaled, its simulated controller on a random loopback
address of its own), its own ``cell.id`` and token, all on one throwaway PostgreSQL cluster
(``api.store``, :class:`tests.pg_fixtures.PgServer`) and one s3proxy
(``archive.url``, :class:`tests.s3_fixtures.S3Server`, credentials in the environment).
The cells, the measurements and the checks are :mod:`tests.api.fleet_harness`, shared with
the short version of this run in the tests (``tests/api/test_fleet_run.py``).
Each cell first runs one calibration (``POST /calibrations``; it is activated when
accepted), then a verify schedule every minute (``PUT /schedules/fleet-verify``,
``* * * * *``) for ``--minutes``. ``--outage`` (``--archive-outage-s S``, default 120 s)
stops the object store for S seconds in the middle of that window.

Reported, each figure with its unit:

- runs per cell and in all (jobs each service lists at ``GET /calibrations``);
- lost and duplicated rows: each service's jobs and each job's events (its event stream)
  against the rows of the shared store's ``jobs`` / ``events`` tables for that cell;
- failed writes: lines of the services' logs naming a store error, and jobs that failed;
- store-write latency p50 / p99 [ms]: a side process (this script, its own connection)
  times ``PgStore.add_event`` (one INSERT, committed: the write a run makes most) every
  ``--probe-s`` while the fleet runs, on a probe cell id whose rows are removed after;
  the services' own writes are not timed (they carry no timing);
- the archive backlog (``handeye_archive_backlog_runs`` of each ``/metrics``) over time
  and at the end, and whether every run log arrived (every job with a log ``uploaded``
  and its object in the bucket), after waiting up to ``--drain-s`` for the backlog;
- the fleet page's load time [ms]: ``GET /fleet.json`` (every cell's state from the store)
  and ``GET /fleet`` (the static page, whose script then fetches ``/fleet.json``) of the
  first cell's service, each timed ``--fleet-reads`` times after the fleet has stopped
  running (median and max); a browser's rendering is not included.

Exit 1 when a row is lost or duplicated, a write failed, a log did not reach the bucket or
the backlog did not drain.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.api.fleet_harness import (  # noqa: E402
    FINAL,
    BacklogSampler,
    FleetCell,
    WriteProbe,
    archive_check,
    calibrate,
    compare_rows,
    pct,
    set_schedules,
    start_archive,
    store_errors,
    time_fleet,
    wait_for,
)
from tests.pg_fixtures import PG_PASSWORD, PgServer  # noqa: E402

# main -------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=20, help="simulated cells (services)")
    ap.add_argument("--minutes", type=float, default=10.0, help="scheduled-verify window [min]")
    ap.add_argument("--outage", action="store_true",
                    help="stop the object store in the middle (for --archive-outage-s)")
    ap.add_argument("--archive-outage-s", type=float, default=None, metavar="S",
                    help="stop the object store for S seconds in the middle "
                         "(default 120 with --outage)")
    ap.add_argument("--time-scale", type=float, default=20.0,
                    help="simulated seconds per wall second of each simulated arm")
    ap.add_argument("--calibrate-poses", type=int, default=10,
                    help="stations of each cell's first calibration")
    ap.add_argument("--probe-s", type=float, default=0.5, help="write-probe period [s]")
    ap.add_argument("--sample-s", type=float, default=15.0, help="backlog sample period [s]")
    ap.add_argument("--drain-s", type=float, default=300.0,
                    help="how long to wait at the end for the backlog to reach 0 [s]")
    ap.add_argument("--fleet-reads", type=int, default=10, help="timed fleet page reads")
    args = ap.parse_args()
    outage_s = args.archive_outage_s
    if outage_s is None and args.outage:
        outage_s = 120.0
    if args.cells < 1 or args.minutes <= 0:
        ap.error("--cells must be >= 1 and --minutes > 0")

    try:  # fsync stays on (the default): the latency measured is a real commit's
        cluster = PgServer(max_connections=max(60, 6 * args.cells + 20), fsync=True)
    except RuntimeError as e:
        raise SystemExit(f"fleet: {e}") from None
    s3 = start_archive()
    cells: list[FleetCell] = []
    tmp = Path(tempfile.mkdtemp(prefix="handeye-fleet-"))
    bad = True
    try:
        db = cluster.new_database()
        store_url = cluster.url(db)
        bucket = s3.new_bucket()
        env = {"HANDEYE_PG_PASSWORD": PG_PASSWORD, **s3.env()}
        os.environ["HANDEYE_PG_PASSWORD"] = PG_PASSWORD
        print(f"# fleet: {args.cells} cells, {args.minutes:g} min of verifies every minute, "
              f"time scale {args.time_scale:g}, archive outage "
              f"{'none' if outage_s is None else f'{outage_s:g} s'}; {os.cpu_count()} cores",
              flush=True)
        t_start = time.monotonic()
        for i in range(args.cells):
            cell = FleetCell(tmp, i + 1, store_url, f"s3://{bucket}/fleet", env,
                             args.time_scale)
            cells.append(cell)
            cell.server.start(timeout_s=120)
        print(f"# {args.cells} services up in {time.monotonic() - t_start:.1f} s", flush=True)
        t0 = time.monotonic()
        calibrate(cells, args.calibrate_poses, timeout_s=900 + 60 * args.cells)
        print(f"# every cell calibrated (active transform) in {time.monotonic() - t0:.1f} s",
              flush=True)

        probe = WriteProbe(store_url, args.probe_s)
        sampler = BacklogSampler(cells, args.sample_s)
        probe.start()
        sampler.sample()
        sampler.start()
        set_schedules(cells, enabled=True)
        window_s = 60.0 * args.minutes
        t_window = time.monotonic()
        outage = None
        if outage_s is not None:
            time.sleep(max(0.0, (window_s - outage_s) / 2))
            s3.stop()
            t_down = time.monotonic() - sampler.t0
            print(f"# object store stopped at {t_down:.0f} s", flush=True)
            time.sleep(outage_s)
            s3.start()
            outage = (t_down, time.monotonic() - sampler.t0)
            print(f"# object store back at {outage[1]:.0f} s", flush=True)
        time.sleep(max(0.0, window_s - (time.monotonic() - t_window)))
        set_schedules(cells, enabled=False)  # no new verifies; the running ones end
        wait_for(lambda: all(j["state"] in FINAL for c in cells for j in c.jobs()),
                 "the last verifies to end", 600)
        t_drain = time.monotonic()
        drained = True
        try:
            wait_for(lambda: all(c.backlog() == 0 for c in cells), "the backlog to drain",
                     args.drain_s)
        except SystemExit:
            drained = False
        drain_s = time.monotonic() - t_drain
        sampler.halt.set()
        sampler.join(timeout=30)
        if time.monotonic() - sampler.t0 - sampler.samples[-1][0] > 1.0:
            sampler.sample()  # the backlog at the end
        probe.finish()

        import psycopg

        with psycopg.connect(store_url, password=PG_PASSWORD, autocommit=True) as admin:
            rows = compare_rows(cells, admin)
        errors = store_errors(cells)
        logs = archive_check(cells, s3, bucket)
        fleet = time_fleet(cells[0], args.fleet_reads)
        n_cells_page = len(cells[0].get("/fleet.json").json().get("cells", []))

        report(args, outage, rows, errors, probe, sampler, drained, drain_s,
               logs, fleet, n_cells_page)
        bad = (any(r["lost"] or r["dup"] or r["ev_lost"] or r["ev_dup"] for r in rows)
               or any(errors.values()) or probe.errors or logs[2] or not drained)
        return 1 if bad else 0
    finally:
        for c in cells:
            c.server.stop()
        s3.remove()
        cluster.remove()
        if bad:
            print(f"# the cells' configs, logs and runs are kept in {tmp}", flush=True)
        else:
            shutil.rmtree(tmp, ignore_errors=True)


def report(args, outage, rows, errors, probe, sampler, drained, drain_s, logs, fleet,
           n_cells_page) -> None:
    print()
    print(f"{'cell':<10} {'runs':>5} {'calib':>6} {'verify':>7} {'failed':>7} "
          f"{'lost_jobs':>10} {'dup_jobs':>9} {'lost_events':>12} {'dup_events':>11} "
          f"{'store_err_lines':>16}")
    tot = dict.fromkeys(("runs", "calib", "verify", "failed", "lost", "dup", "ev_lost",
                         "ev_dup", "err"), 0)
    for r in rows:
        jobs = r["jobs"]
        v = dict(runs=len(jobs), calib=sum(j["mode"] == "calibrate" for j in jobs),
                 verify=sum(j["mode"] == "verify" for j in jobs),
                 failed=sum(j["state"] != "succeeded" for j in jobs), lost=r["lost"],
                 dup=r["dup"], ev_lost=r["ev_lost"], ev_dup=r["ev_dup"],
                 err=len(errors[r["cell"]]))
        for k in tot:
            tot[k] += v[k]
        print(f"{r['cell']:<10} {v['runs']:>5} {v['calib']:>6} {v['verify']:>7} "
              f"{v['failed']:>7} {v['lost']:>10} {v['dup']:>9} {v['ev_lost']:>12} "
              f"{v['ev_dup']:>11} {v['err']:>16}")
    print(f"{'total':<10} {tot['runs']:>5} {tot['calib']:>6} {tot['verify']:>7} "
          f"{tot['failed']:>7} {tot['lost']:>10} {tot['dup']:>9} {tot['ev_lost']:>12} "
          f"{tot['ev_dup']:>11} {tot['err']:>16}")
    print("(runs, calib, verify, failed: jobs; lost/dup: rows of the shared store against "
          "the service's API; store_err_lines: log lines naming a store error)")
    lat = probe.latencies_ms
    print(f"\nstore write latency (PgStore.add_event from a side process, {len(lat)} writes "
          f"every {args.probe_s:g} s during the window): p50 {pct(lat, 50):.2f} ms, "
          f"p99 {pct(lat, 99):.2f} ms, max {max(lat, default=float('nan')):.2f} ms, "
          f"failed probe writes {len(probe.errors)}")
    print("\narchive backlog [runs] (handeye_archive_backlog_runs per cell, sum; "
          "t = s since the schedules were set)")
    for t, values in sampler.samples:
        mark = ""
        if outage and outage[0] <= t <= outage[1]:
            mark = "  <- store down"
        elif outage and t > outage[1]:
            mark = "  (store back)"
        shown = " ".join("-" if v is None else f"{v:g}" for v in values)
        known = [v for v in values if v is not None]
        print(f"  t {t:7.0f} s  sum {sum(known):4g}  [{shown}]{mark}")
    with_log, arrived, missing_logs, retried = logs
    print(f"backlog at the end: {sampler.samples[-1][1]} runs ("
          f"{'drained' if drained else 'NOT drained'} {drain_s:.0f} s after the last run)")
    print(f"run logs: {with_log} with a log, {arrived} uploaded and in the bucket, "
          f"{missing_logs} missing; {retried} of them uploaded after failed attempts "
          f"(the outage)")
    print(f"\nfleet page ({n_cells_page} cells, from {rows[0]['cell']}'s service, "
          f"{args.fleet_reads} reads each):")
    what = {"/fleet.json": "every cell's state, read from the shared store",
            "/fleet": "the static page; its script then fetches /fleet.json"}
    for path, ms in fleet.items():
        print(f"  GET {path:<12} median {statistics.median(ms):8.1f} ms  max {max(ms):8.1f} ms"
              f"  ({what[path]})")


if __name__ == "__main__":
    raise SystemExit(main())
