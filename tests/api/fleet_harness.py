"""The pieces of a fleet run shared by ``benchmarks/fleet.py`` and its short version in the
tests (``tests/api/test_fleet_run.py``): cells read over their HTTP API, the fleet's
calibrations and verify schedules, the side measurements (store-write probe, archive
backlog), and the checks (the store's rows against each service's API, every run log in
the bucket, the fleet page)."""

from __future__ import annotations

import re
import secrets
import shutil
import threading
import time
from pathlib import Path

import httpx

from tests.api.lifecycle_fixtures import write_cell_yaml
from tests.api.server_fixtures import LiveServer
from tests.s3_fixtures import S3Server, s3proxy_jar

SCHEDULE = "fleet-verify"
PROBE_CELL = "zz-bench-write-probe"
FINAL = ("succeeded", "failed", "cancelled", "interrupted")
STORE_ERROR = re.compile(r"psycopg|StoreError|OperationalError|could not (?:write|insert)|"
                         r"database .*(?:error|closed)|store: cannot write|"
                         r"store database cannot be reached|connection to the database broke",
                         re.IGNORECASE)
"""A log line that names a store error (a failed or a kept write, a lost connection)."""


# the shared parts -------------------------------------------------------------------


def start_archive() -> S3Server:
    java, jar = shutil.which("java"), s3proxy_jar()
    if java is None or jar is None:
        raise SystemExit("fleet: java or the s3proxy jar is missing (python3 dev.py fetches it)")
    return S3Server(jar, java).start()


# the cells --------------------------------------------------------------------------


class CellClient:
    """A cell's service read over its HTTP API: ``cell_id``, ``url`` and ``auth`` (the
    bearer header) come from the subclass."""

    cell_id: str
    auth: dict[str, str]

    @property
    def url(self) -> str:
        raise NotImplementedError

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


class FleetCell(CellClient):
    """One cell's ``serve`` process (the benchmark's): its config, token and ``LiveServer``."""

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

    def log_lines(self) -> list[str]:
        """What the service process logged."""
        return self.server.log().splitlines()


def wait_for(predicate, what: str, timeout_s: float, every_s: float = 2.0):
    """The first truthy ``predicate()``, polled every ``every_s`` [s]; SystemExit naming
    ``what`` after ``timeout_s`` [s] (a deadline, not a measure)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    raise SystemExit(f"fleet: timed out after {timeout_s:g} s waiting for {what}")


def calibrate(cells: list[CellClient], n_poses: int | None, timeout_s: float,
              poll_s: float = 2.0) -> None:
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
                       ["state"] in FINAL and j, f"{c.cell_id}'s calibration", timeout_s,
                       poll_s)
        if c.get("/transform").status_code != 200:
            raise SystemExit(f"fleet: {c.cell_id}: its calibration ended {job['state']} without "
                             f"an active transform ({job.get('error')})")


def set_schedules(cells: list[CellClient], enabled: bool) -> None:
    """Each cell's verify schedule, every minute (``* * * * *``), on or off."""
    for c in cells:
        r = httpx.put(c.url + f"/schedules/{SCHEDULE}", headers=c.auth, timeout=60,
                      json={"cron": "* * * * *", "mode": "verify", "enabled": enabled})
        if r.status_code not in (200, 201):
            raise SystemExit(f"fleet: {c.cell_id}: PUT /schedules {r.status_code}: {r.text}")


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

    def __init__(self, cells: list[CellClient], every_s: float) -> None:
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


def compare_rows(cells: list[CellClient], admin) -> list[dict]:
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


def stream_ids(cell: CellClient, job_id: str) -> list[int]:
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
    """Per cell: the lines of its service's log that name a store error."""
    return {c.cell_id: [ln for ln in c.log_lines() if STORE_ERROR.search(ln)] for c in cells}


def archive_check(cells: list[CellClient], s3: S3Server, bucket: str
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


def time_fleet(cell: CellClient, n: int) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"/fleet.json": [], "/fleet": []}
    for _ in range(n):
        for path in out:
            t0 = time.perf_counter()
            r = cell.get(path)
            out[path].append((time.perf_counter() - t0) * 1e3)
            if r.status_code != 200:
                raise SystemExit(f"fleet: GET {path} answered {r.status_code}: {r.text[:200]}")
    return out
