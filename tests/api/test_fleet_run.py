"""A short fleet run, the tests' version of ``benchmarks/fleet.py`` (its pieces are
:mod:`tests.api.fleet_harness`): three cells on one real PostgreSQL store and one real
s3proxy archive, each calibrated, then verified by its every-minute schedule a few times on
a clock that runs 60 times faster than the wall's.

Each cell is an app served by a real uvicorn in this process, its runs made by the fake
runner (each writes a log file), so the run takes seconds: what it checks is the fleet's
store and archive, not the simulated arm (the benchmark's cells run that).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import psycopg
import yaml

from service.api.app import create_app
from service.config import parse_config
from tests.api.fleet_harness import (
    FINAL,
    STORE_ERROR,
    CellClient,
    archive_check,
    calibrate,
    compare_rows,
    set_schedules,
    wait_for,
)
from tests.api.http_fixtures import ThreadServer, free_loopback_address
from tests.api.server_fixtures import FakeRunner, sim_doc
from tests.pg_fixtures import PG_PASSWORD

TOKEN = "fleet-run-token-0123456789"
CELLS = ("cell-01", "cell-02", "cell-03")
VERIFIES = 3  # scheduled verifies each cell makes
CLOCK_SCALE = 60.0  # a cron minute per wall second
WAIT_S = 60.0  # a deadline, not a measure


class ScaledClock:
    """Unix time [s] that runs ``scale`` times faster than the wall's, from now on."""

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.t0, self.m0 = time.time(), time.monotonic()

    def __call__(self) -> float:
        return self.t0 + (time.monotonic() - self.m0) * self.scale


class ServedCell(CellClient):
    """A cell's app on the shared store and archive, served on a loopback address of its own
    (its scheduler ticking every 0.2 s of wall time)."""

    def __init__(self, tmp: Path, cell_id: str, store_url: str, archive_url: str,
                 clock: ScaledClock) -> None:
        self.cell_id = cell_id
        self.auth = {"Authorization": f"Bearer {TOKEN}"}
        doc = sim_doc(tmp, cell_id=cell_id, token=TOKEN, store=store_url)
        doc["archive"] = {"url": archive_url, "retry_initial_s": 1.0, "retry_max_s": 5.0,
                          "connect_timeout_s": 2.0}
        host, port = free_loopback_address()
        self.app = create_app(parse_config(doc, source=f"{cell_id}.yaml"), yaml.safe_dump(doc),
                              runner=FakeRunner(), clock=clock, scheduler_tick_s=0.2,
                              bind_host=host)
        self.server = ThreadServer(self.app, host, port)

    @property
    def url(self) -> str:
        return self.server.url


def test_a_small_fleet_keeps_every_row_once_archives_every_log_and_lists_every_cell(
        pg_url, s3_server, s3_env, tmp_path, caplog):
    caplog.set_level(logging.WARNING)
    clock = ScaledClock(CLOCK_SCALE)
    cells = [ServedCell(tmp_path / c, c, pg_url, f"s3://{s3_env}/fleet", clock) for c in CELLS]
    try:
        for c in cells:
            c.server.start()
        calibrate(cells, None, WAIT_S, poll_s=0.1)
        set_schedules(cells, enabled=True)
        wait_for(lambda: all(sum(j["trigger"] == "schedule:fleet-verify" and j["state"] in FINAL
                                 for j in c.jobs()) >= VERIFIES for c in cells),
                 f"{VERIFIES} scheduled verifies of each cell", WAIT_S, every_s=0.2)
        set_schedules(cells, enabled=False)
        wait_for(lambda: all(j["state"] in FINAL for c in cells for j in c.jobs()),
                 "the last verifies to end", WAIT_S, every_s=0.2)
        wait_for(lambda: all(c.backlog() == 0 for c in cells), "the archive backlog to drain",
                 WAIT_S, every_s=0.2)

        with psycopg.connect(pg_url, password=PG_PASSWORD, autocommit=True) as admin:
            rows = compare_rows(cells, admin)
        assert [(r["cell"], r["lost"], r["dup"], r["ev_lost"], r["ev_dup"]) for r in rows] == [
            (c, 0, 0, 0, 0) for c in CELLS]
        jobs = [j for r in rows for j in r["jobs"]]
        assert {j["state"] for j in jobs} == {"succeeded"}
        assert all(sum(j["mode"] == "verify" for j in r["jobs"]) >= VERIFIES for r in rows)
        assert [m for m in caplog.messages if STORE_ERROR.search(m)] == []
        assert [c.app.state.jobs.backlog.pending for c in cells] == [0, 0, 0]

        with_log, arrived, missing, _ = archive_check(cells, s3_server, s3_env)
        assert (with_log, arrived, missing) == (len(jobs), len(jobs), 0)

        fleet = cells[0].get("/fleet.json").json()["cells"]
        assert sorted(c["cell_id"] for c in fleet) == list(CELLS)
        assert all(c["active_transform"] and c["last_verify"] for c in fleet)
        assert cells[0].get("/fleet").status_code == 200
    finally:
        for c in cells:
            if c.server.server.started:
                c.server.stop()
            c.app.state.store.close()
