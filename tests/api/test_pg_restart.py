"""The PostgreSQL store under a server that restarts, stops or ends its connection: the
next use reconnects, takes the cell's lock again, and every write lands exactly once
(a real cluster of this module's own, restarted with ``pg_ctl``)."""

from __future__ import annotations

import pytest

from service.api.pg_store import CellTakenError, PgStore, StoreError
from tests.pg_fixtures import PG_PASSWORD

T0 = 1_750_000_000.0


@pytest.fixture
def url(pg_server_of_own, monkeypatch) -> str:
    monkeypatch.setenv("HANDEYE_PG_PASSWORD", PG_PASSWORD)
    return pg_server_of_own.url(pg_server_of_own.new_database())


@pytest.fixture
def store(url):
    s = PgStore(url, "cell-a")
    yield s
    s.close()


def _write_run(store: PgStore, k: int) -> None:
    """One job's rows: the job, two events, its end with an activation, a history line."""
    job_id = f"j{k}"
    store.create_job({"id": job_id, "mode": "verify", "state": "queued", "trigger": "api",
                      "options": {}, "progress": {}, "created_at": T0 + k})
    store.add_event(job_id, "step", "started", {"k": k}, T0 + k)
    store.add_event(job_id, "log", "ended", {"k": k}, T0 + k + 0.5)
    assert store.finish_job(job_id, activate_at=T0 + k, state="succeeded",
                            finished_at=T0 + k + 1)
    store.add_schedule_history("nightly", T0 + k, T0 + k, "started", "ok", job_id=job_id)


def _counts(url: str) -> dict[str, list[tuple[str, int]]]:
    """Per table: ``(job_id, rows)`` of cell-a, read on a connection of the test's own."""
    import psycopg
    from psycopg import sql

    out = {}
    with psycopg.connect(url, password=PG_PASSWORD, autocommit=True) as db:
        for table, key in (("jobs", "id"), ("events", "job_id"), ("activations", "job_id"),
                           ("schedule_history", "job_id")):
            rows = db.execute(sql.SQL("SELECT {k}, COUNT(*) FROM {t} WHERE cell_id = 'cell-a'"
                                      " GROUP BY 1 ORDER BY 1").format(
                k=sql.Identifier(key), t=sql.Identifier(table))).fetchall()
            out[table] = [(r[0], r[1]) for r in rows]
    return out


def test_writes_after_a_restart_land_once_each_and_none_is_lost(pg_server_of_own, url, store):
    for k in range(3):
        _write_run(store, k)
    pg_server_of_own.restart()
    for k in range(3, 6):
        _write_run(store, k)
    ids = sorted(f"j{k}" for k in range(6))
    assert _counts(url) == {
        "jobs": [(i, 1) for i in ids], "events": [(i, 2) for i in ids],
        "activations": [(i, 1) for i in ids], "schedule_history": [(i, 1) for i in ids]}
    assert store.reconnects == 1
    assert store.list_jobs(10, 0)[1] == 6


def test_the_cell_is_taken_again_after_a_restart(pg_server_of_own, url, store):
    pg_server_of_own.restart()
    store.set_meta("k", 1)  # the first use after the restart reconnects
    with pytest.raises(CellTakenError, match="already served"):
        PgStore(url, "cell-a")


def test_a_store_whose_cell_was_taken_while_it_was_away_refuses_to_write(
        pg_server_of_own, url, store):
    pg_server_of_own.restart()
    intruder = PgStore(url, "cell-a")  # a second service for the cell got in first
    try:
        with pytest.raises(CellTakenError, match="cell 'cell-a' is already served"):
            store.set_meta("k", 1)
        assert intruder.get_meta("k") is None
    finally:
        intruder.close()


def test_while_the_server_is_down_a_use_raises_one_line_then_the_next_after_start_lands(
        pg_server_of_own, url, store):
    store.set_meta("before", 1)
    pg_server_of_own.stop()
    try:
        with pytest.raises(StoreError) as down:
            store.set_meta("during", 2)
        text = str(down.value)
        assert "cannot be reached" in text and "\n" not in text and PG_PASSWORD not in text
    finally:
        pg_server_of_own.start()
    store.set_meta("after", 3)
    assert [store.get_meta(k) for k in ("before", "during", "after")] == [1, None, 3]


def test_a_connection_the_server_ends_is_replaced_before_the_next_write(
        pg_server_of_own, url, store):
    store.add_event("j0", "log", "one", {}, T0)
    with pg_server_of_own.admin() as admin:
        [(pid,)] = admin.execute("SELECT pid FROM pg_stat_activity WHERE datname = %s AND"
                                 " application_name = 'handeye'", (url.rsplit("/", 1)[1],)
                                 ).fetchall()
        admin.execute("SELECT pg_terminate_backend(%s, 5000)", (pid,))
    store.add_event("j0", "log", "two", {}, T0 + 1)
    assert [e["message"] for e in store.events("j0")] == ["one", "two"]
    assert store.reconnects == 1


def _self_terminating_insert(db, note: str):
    """Insert a row (committed: autocommit), then have the server end this very session:
    the write landed, its caller sees only a broken connection."""
    db.execute("INSERT INTO meta (cell_id, key, value) VALUES ('cell-a', %s, '1')", (note,))
    db.execute("SELECT pg_terminate_backend(pg_backend_pid())")


def test_a_write_that_landed_before_its_connection_broke_is_not_made_again(url, store):
    from service.api.pg_connection import NOT_LANDED

    attempts = []

    def work(db):
        attempts.append(db.info.backend_pid)
        if len(attempts) == 1:
            _self_terminating_insert(db, "once")
        return "written"

    def landed(db):
        row = db.execute("SELECT 1 FROM meta WHERE key = 'once'").fetchone()
        return "found" if row else NOT_LANDED

    assert store._conn.run(work, landed) == "found"
    assert len(attempts) == 1
    assert store._all("SELECT COUNT(*) AS n FROM meta WHERE key = 'once'") == [{"n": 1}]


def test_a_use_whose_connection_broke_is_made_once_more_on_a_new_one(url, store):
    pids = []

    def work(db):
        pids.append(db.info.backend_pid)
        if len(pids) == 1:
            db.execute("SELECT pg_terminate_backend(pg_backend_pid())")
        return db.execute("SELECT 41 + 1 AS n").fetchone()["n"]

    assert store._conn.run(work) == 42
    assert len(pids) == 2 and pids[0] != pids[1]


def _until(predicate, what: str, timeout_s: float = 20.0) -> None:
    import time

    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not {what} within {timeout_s:g} s")
        time.sleep(0.02)


def _running_cell(tmp_path, url: str):
    """A cell on the store at ``url`` whose (fake) run has started and waits to be
    released; the cell and the job's id."""
    from .server_fixtures import Cell, FakeRunner

    cell = Cell(tmp_path, runner=FakeRunner(block=True), cell_id="cell-a", store=url)
    cell.jobs.backlog.retry_s = 0.05
    job_id = cell.start()
    assert cell.runner.started.wait(10)
    return cell, job_id


def test_a_run_goes_on_while_the_store_is_down_and_its_writes_land_in_order_once_back(
        pg_server_of_own, url, tmp_path):
    cell, job_id = _running_cell(tmp_path, url)
    pg_server_of_own.stop()
    try:
        cell.runner.release.set()  # the run ends while the store is down
        _until(lambda: cell.jobs.active_job_id is None, "ended")
        health = cell.client.get("/health").json()
        assert health["status"] == "store_down" and health["store"]["writes_kept"] >= 4
        answer = cell.client.get(f"/calibrations/{job_id}")
        assert answer.status_code == 503
        assert "api.store" in answer.json()["detail"] and "kept" in answer.json()["detail"]
    finally:
        pg_server_of_own.start()
    _until(lambda: cell.jobs.backlog.pending == 0, "written")
    job = cell.client.get(f"/calibrations/{job_id}").json()
    assert job["state"] == "succeeded" and cell.client.get("/transform").json()["job_id"] == job_id
    events = cell.app.state.store.events(job_id)
    n = cell.config.plan.n_poses
    note = events.pop(2)  # first written once the store is back: before what it speaks of
    assert [e["message"] for e in events] == [
        "bootstrap: a few small rotations", f"pose 1 of {n}", f"pose {n} of {n}",
        "accepted", "job succeeded"]
    assert note["kind"] == "store" and note["data"]["kept"] >= 4
    assert "could not be reached" in note["message"]
    assert cell.client.get("/health").json()["store"] == {
        "reachable": True, "error": None, "writes_kept": 0}
    cell.app.state.store.close()


def test_a_job_s_event_stream_waits_through_the_outage_and_then_sends_every_event_once(
        pg_server_of_own, url, tmp_path):
    import threading

    cell, job_id = _running_cell(tmp_path, url)
    seen: list[str] = []
    opened = threading.Event()

    def follow() -> None:
        with cell.client.stream("GET", f"/calibrations/{job_id}/events") as r:
            opened.set()
            seen.extend(line.removeprefix("event: ") for line in r.iter_lines()
                        if line.startswith("event: "))

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    assert opened.wait(10)
    pg_server_of_own.stop()
    try:
        cell.runner.release.set()
        _until(lambda: cell.jobs.active_job_id is None, "ended")
    finally:
        pg_server_of_own.start()
    reader.join(30)
    assert not reader.is_alive()
    assert seen == ["step", "pose", "store", "pose", "result", "log", "end"]
    cell.app.state.store.close()
