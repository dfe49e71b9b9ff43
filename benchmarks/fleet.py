"""A fleet of simulated cells on one shared PostgreSQL store and one S3 archive, measured.

Run by hand (minutes; 2 cores make 20 cells very slow, a small fleet checks it)::

    .venv/bin/python benchmarks/fleet.py --cells 20 --minutes 10
    .venv/bin/python benchmarks/fleet.py --cells 3 --minutes 2 --outage

Each cell is a real ``serve`` process (:class:`tests.api.server_fixtures.LiveServer`) with its
own copy of ``configs/sim.yaml`` (time-scaled, its simulated controller on a random loopback
address of its own), its own ``cell.id`` and token, all on one throwaway PostgreSQL cluster
(``api.store``, :class:`tests.pg_fixtures.PgServer`) and one s3proxy
(``archive.url``, :class:`tests.s3_fixtures.S3Server`, credentials in the environment).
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
import re
import secrets
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.api.lifecycle_fixtures import write_cell_yaml  # noqa: E402
from tests.api.server_fixtures import LiveServer  # noqa: E402
from tests.pg_fixtures import PG_PASSWORD, PgServer  # noqa: E402
from tests.s3_fixtures import S3Server, s3proxy_jar  # noqa: E402

SCHEDULE = "fleet-verify"
PROBE_CELL = "zz-bench-write-probe"
FINAL = ("succeeded", "failed", "cancelled", "interrupted")
STORE_ERROR = re.compile(r"psycopg|StoreError|OperationalError|could not (?:write|insert)|"
                         r"database .*(?:error|closed)", re.IGNORECASE)


# the shared parts -------------------------------------------------------------------


def start_archive() -> S3Server:
    java, jar = shutil.which("java"), s3proxy_jar()
    if java is None or jar is None:
        raise SystemExit("fleet: java or the s3proxy jar is missing (python3 dev.py fetches it)")
    return S3Server(jar, java).start()


# the cells --------------------------------------------------------------------------


class FleetCell:
    """One cell's service: its config, token and ``LiveServer``."""

    def __init__(self, tmp: Path, index: int, store_url: str, archive_url: str,
                 env: dict[str, str], time_scale: float) -> None:
        self.cell_id = f"cell-{index:02d}"
        self.token = f"fleet-{secrets.token_hex(12)}"
        self.auth = {"Authorization": f"Bearer {self.token}"}
        path = write_cell_yaml(
            tmp / self.cell_id, time_scale=time_scale,
            api={"store": store_url, "token": self.token},
            archive={"url": archive_url, "retry_initial_s": 2.0, "retry_max_s": 20.0,
                     "connect_timeout_s": 2.0},
            cell={"id": self.cell_id})
        self.server = LiveServer(path, env=env)

    @property
    def url(self) -> str:
        return self.server.url

    def get(self, path: str, **kw) -> httpx.Response:
        return httpx.get(self.url + path, headers=self.auth, timeout=60, **kw)

    def jobs(self) -> list[dict]:
        items, offset = [], 0
        while True:
            page = self.get("/calibrations", params={"limit": 100, "offset": offset}).json()
            items += page["items"]
            offset += len(page["items"])
            if not page["items"] or offset >= page["total"]:
                return items

    def backlog(self) -> float | None:
        try:
            text = self.get("/metrics").text
        except httpx.HTTPError:
            return None
        m = re.search(r"^handeye_archive_backlog_runs\{[^}]*\} (\S+)$", text, re.MULTILINE)
        return float(m.group(1)) if m else None


def wait_for(predicate, what: str, timeout_s: float, every_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    raise SystemExit(f"fleet: timed out after {timeout_s:g} s waiting for {what}")


def calibrate(cells: list[FleetCell], n_poses: int | None, timeout_s: float) -> None:
    """One calibration per cell, all at once; every cell must end with an active transform."""
    body = {"n_poses": n_poses} if n_poses else {}
    started = {}
    for c in cells:
        r = httpx.post(c.url + "/calibrations", json=body, headers=c.auth, timeout=60)
        if r.status_code != 202:
            raise SystemExit(f"fleet: {c.cell_id}: POST /calibrations {r.status_code}: {r.text}")
        started[c.cell_id] = r.json()["id"]
    for c in cells:
        job = wait_for(lambda c=c: (j := c.get(f"/calibrations/{started[c.cell_id]}").json())
                       ["state"] in FINAL and j, f"{c.cell_id}'s calibration", timeout_s)
        if c.get("/transform").status_code != 200:
            raise SystemExit(f"fleet: {c.cell_id}: its calibration ended {job['state']} without "
                             f"an active transform ({job.get('error')})")


# the side measurements --------------------------------------------------------------


class WriteProbe(threading.Thread):
    """Times ``PgStore.add_event`` on a probe cell id every ``every_s`` [s] until stopped."""

    def __init__(self, url: str, every_s: float) -> None:
        super().__init__(daemon=True)
        from service.api.pg_store import PgStore

        self.store = PgStore(url, PROBE_CELL)
        self.every_s = every_s
        self.latencies_ms: list[float] = []
        self.errors: list[str] = []
        self.halt = threading.Event()

    def run(self) -> None:
        n = 0
        while not self.halt.wait(self.every_s):
            n += 1
            t0 = time.perf_counter()
            try:
                self.store.add_event("probe", "log", f"probe write {n}", {"n": n}, time.time())
            except Exception as e:  # noqa: BLE001 - a failed write is a finding, not a crash
                self.errors.append(str(e).splitlines()[0])
                continue
            self.latencies_ms.append((time.perf_counter() - t0) * 1e3)

    def finish(self) -> None:
        self.halt.set()
        self.join(timeout=30)
        self.store._exec("DELETE FROM events WHERE cell_id = %s", (PROBE_CELL,))
        self.store.close()


class BacklogSampler(threading.Thread):
    """Every ``every_s`` [s]: (elapsed [s], the backlog of each cell [runs])."""

    def __init__(self, cells: list[FleetCell], every_s: float) -> None:
        super().__init__(daemon=True)
        self.cells, self.every_s = cells, every_s
        self.samples: list[tuple[float, list[float | None]]] = []
        self.halt = threading.Event()
        self.t0 = time.monotonic()

    def sample(self) -> None:
        self.samples.append((time.monotonic() - self.t0, [c.backlog() for c in self.cells]))

    def run(self) -> None:
        while not self.halt.wait(self.every_s):
            self.sample()


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


# the check --------------------------------------------------------------------------


def compare_rows(cells: list[FleetCell], admin) -> list[dict]:
    """Per cell: the jobs and events its API names against the shared store's rows."""
    out = []
    for c in cells:
        jobs = c.jobs()
        api_ids = [j["id"] for j in jobs]
        rows = admin.execute("SELECT id, count(*) FROM jobs WHERE cell_id = %s GROUP BY id",
                             (c.cell_id,)).fetchall()
        db_ids = {r[0]: r[1] for r in rows}
        lost = len(set(api_ids) - set(db_ids)) + len(set(db_ids) - set(api_ids))
        dup = sum(n - 1 for n in db_ids.values()) + (len(api_ids) - len(set(api_ids)))
        ev_lost = ev_dup = 0
        for job_id in api_ids:
            ids = stream_ids(c, job_id)
            n_db = admin.execute("SELECT count(*) FROM events WHERE cell_id = %s AND job_id = %s",
                                 (c.cell_id, job_id)).fetchone()[0]
            ev_dup += len(ids) - len(set(ids))
            ev_lost += abs(n_db - len(set(ids)))
        out.append({"cell": c.cell_id, "jobs": jobs, "lost": lost, "dup": dup,
                    "ev_lost": ev_lost, "ev_dup": ev_dup})
    return out


def stream_ids(cell: FleetCell, job_id: str) -> list[int]:
    """The ``id:`` of every stored event a finished job's event stream sends (not ``end``)."""
    ids, current = [], None
    with httpx.stream("GET", f"{cell.url}/calibrations/{job_id}/events", headers=cell.auth,
                      timeout=60) as r:
        for line in r.iter_lines():
            if line.startswith("id: "):
                current = int(line.removeprefix("id: "))
            elif line.startswith("event: "):
                if line == "event: end":
                    break
                ids.append(current)
    return ids


def store_errors(cells: list[FleetCell]) -> dict[str, list[str]]:
    return {c.cell_id: [ln for ln in c.server.log().splitlines() if STORE_ERROR.search(ln)]
            for c in cells}


def archive_check(cells: list[FleetCell], s3: S3Server, bucket: str
                  ) -> tuple[int, int, int, int]:
    """(runs with a log, uploaded with their object in the bucket, missing, uploaded after
    at least one failed attempt)."""
    keys = set()
    client = s3.client()
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=bucket):
        keys |= {o["Key"] for o in page.get("Contents", [])}
    with_log = arrived = retried = 0
    for c in cells:
        for j in c.jobs():
            a = j.get("archive")
            if not a:
                continue
            with_log += 1
            ok = a.get("state") == "uploaded" and a.get("key") in keys
            arrived += ok
            retried += ok and a.get("attempts", 0) > 0
    return with_log, arrived, with_log - arrived, retried


def time_fleet(cell: FleetCell, n: int) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"/fleet.json": [], "/fleet": []}
    for _ in range(n):
        for path in out:
            t0 = time.perf_counter()
            r = cell.get(path)
            out[path].append((time.perf_counter() - t0) * 1e3)
            if r.status_code != 200:
                raise SystemExit(f"fleet: GET {path} answered {r.status_code}: {r.text[:200]}")
    return out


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
        for c in cells:
            r = httpx.put(c.url + f"/schedules/{SCHEDULE}", headers=c.auth, timeout=60,
                          json={"cron": "* * * * *", "mode": "verify"})
            if r.status_code not in (200, 201):
                raise SystemExit(f"fleet: {c.cell_id}: PUT /schedules {r.status_code}: {r.text}")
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
        for c in cells:  # no new verifies; the running ones end
            httpx.put(c.url + f"/schedules/{SCHEDULE}", headers=c.auth, timeout=60,
                      json={"cron": "* * * * *", "mode": "verify", "enabled": False})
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
