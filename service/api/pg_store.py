"""The REST service's store on a shared PostgreSQL database (many cells, one history).

The same interface as :class:`service.api.store.Store` (SQLite), with every row
tagged by the cell's id and every query scoped to it. Queries are parameterised
(psycopg 3); the few with a caller-chosen column list are composed with
:mod:`psycopg.sql` identifiers from the fixed column tuples, never by pasting text.

One connection per service, shared by its threads behind a lock (as with
SQLite); several services write to one database at once, PostgreSQL's row
locks keep their writes apart. The connection holds a session advisory lock on
the cell's id for the service's life: a second service started for the same
cell is refused (:class:`CellTakenError`), so a scheduled job fires once per cell.

The connection outlives a restart of the server or a dropped link
(:class:`service.api.pg_connection.PgConnection`): the next use reconnects and
takes the cell's lock again, a use that lost its connection is made once more,
and a write is looked for before it is made again, so none lands twice. While
the server is down every use raises :class:`StoreError` (one line).

Schema migrations are the numbered ``.sql`` files in ``service/api/migrations``,
applied in order, each once, in one transaction with its row in
``schema_version`` (under a transaction advisory lock, so services starting
together do not race).
"""

from __future__ import annotations

import json
import re
import time
from importlib import resources
from typing import Any

import psycopg
from psycopg import sql

from service.api.pg_connection import NOT_LANDED, PgConnection, connect, one_line
from service.api.store import (
    _JOB_COLUMNS,
    _SCHEDULE_COLUMNS,
    ACTIVE_STATES,
    CellReader,
    _dumps,
    _job,
    _schedule,
)
from service.api.store_errors import CellTakenError, StoreError

__all__ = ["CellTakenError", "PgStore", "StoreError", "applied_versions", "connect", "migrate",
           "migrations"]

_MIGRATION_FILE = re.compile(r"^(\d{4})_([a-z0-9_]+)\.sql$")
_MIGRATE_LOCK = 0x68616E64  # "hand": serialises migrations of every service on the database
_CELL_LOCK_SPACE = 0x65796530  # "eye0": the key space of the per-cell locks
_JOB_JSON = ("options", "progress", "result")
_TAKE_BACK_WAIT_MS = 5000  # how long to wait for this service's own dead session to end


def migrations() -> list[tuple[int, str, str]]:
    """``(version, name, sql)`` of the package's migration files, oldest first."""
    out = []
    for entry in resources.files("service.api").joinpath("migrations").iterdir():
        m = _MIGRATION_FILE.match(entry.name)
        if m:
            out.append((int(m.group(1)), m.group(2), entry.read_text(encoding="utf-8")))
    return sorted(out)


def applied_versions(db: psycopg.Connection) -> list[int]:
    """The migration versions recorded in ``schema_version`` (none before the first)."""
    row = db.execute("SELECT to_regclass('schema_version') AS t").fetchone()
    if row["t"] is None:
        return []
    return [r["version"] for r in db.execute("SELECT version FROM schema_version ORDER BY 1")]


def migrate(db: psycopg.Connection) -> list[int]:
    """Apply the migrations not yet recorded; the versions applied now (oldest first)."""
    done: list[int] = []
    with db.transaction():
        db.execute("SELECT pg_advisory_xact_lock(%s)", (_MIGRATE_LOCK,))
        db.execute(
            "CREATE TABLE IF NOT EXISTS schema_version (version INTEGER PRIMARY KEY,"
            " name TEXT NOT NULL, applied_at DOUBLE PRECISION NOT NULL)"
        )
        have = set(applied_versions(db))
        for version, name, text in migrations():
            if version in have:
                continue
            db.execute(text.encode())  # a file of the package, not built from input
            db.execute("INSERT INTO schema_version (version, name, applied_at)"
                       " VALUES (%s, %s, %s)", (version, name, time.time()))
            done.append(version)
    return done


def take_cell(db: psycopg.Connection, cell_id: str, previous_pid: int | None = None) -> None:
    """Take cell ``cell_id``'s lock on the session ``db`` for the session's life.

    ``previous_pid`` is this service's own former session (a reconnect): when the
    link dropped without the server noticing yet, that session still holds the
    lock, so it is ended (only when it is the one holding this cell's lock).

    Raises
    ------
    CellTakenError : another session holds the lock.
    """
    def attempt() -> bool:
        return db.execute("SELECT pg_try_advisory_lock(%s, hashtext(%s)) AS ok",
                          (_CELL_LOCK_SPACE, cell_id)).fetchone()["ok"]

    if attempt():
        return
    if previous_pid is not None:
        holder = db.execute(
            "SELECT pid FROM pg_locks WHERE locktype = 'advisory' AND granted"
            " AND classid = %s::int4::oid AND objid = hashtext(%s)::oid"
            " AND objsubid = 2", (_CELL_LOCK_SPACE, cell_id)).fetchone()
        if holder is not None and holder["pid"] == previous_pid:
            db.execute("SELECT pg_terminate_backend(%s, %s)", (previous_pid, _TAKE_BACK_WAIT_MS))
            if attempt():
                return
    raise CellTakenError(f"cell {cell_id!r} is already served by another running service "
                         "on this database (stop it, or give this one its own cell.id)")


class PgStore:
    """The service's rows of cell ``cell_id`` in the PostgreSQL database at ``url``.

    Opening applies pending migrations and takes the cell's lock; every new
    connection after a restart or a drop takes it again.

    Raises
    ------
    StoreError : the database cannot be reached or migrated.
    CellTakenError : another service holds this cell id on this database.
    """

    def __init__(self, url: str, cell_id: str):
        self.url = url
        self.cell_id = cell_id
        self._last_event_id = 0
        self._conn = PgConnection(url, on_connect=lambda db, pid: take_cell(db, cell_id, pid))
        try:
            self._conn.run(migrate)
        except psycopg.Error as e:
            self._conn.close()
            raise StoreError(one_line(e)) from None
        except StoreError:
            self._conn.close()
            raise

    @classmethod
    def reader(cls, url: str) -> PgStore:
        """A read-only view of every cell of the database at ``url`` (``handeye fleet``):
        no migration, no cell lock, no cell of its own (read through :meth:`cell`).

        Raises
        ------
        StoreError : the database cannot be reached, or holds no handeye tables.
        """
        conn = PgConnection(url)
        try:
            versions = conn.run(applied_versions)
        except psycopg.Error as e:
            conn.close()
            raise StoreError(one_line(e)) from None
        if not versions:
            conn.close()
            raise StoreError("the database holds no handeye tables (no service has used it; "
                             "handeye migrate creates them)")
        return cls._view(url, None, conn)

    @classmethod
    def _view(cls, url: str, cell_id: str | None, conn: PgConnection) -> PgStore:
        view = cls.__new__(cls)
        view.url, view.cell_id, view._conn, view._last_event_id = url, cell_id, conn, 0
        return view

    @property
    def reconnects(self) -> int:
        """How many times the store's connection was replaced (restarts, drops)."""
        return self._conn.reconnects

    def close(self) -> None:
        self._conn.close()

    # cells ------------------------------------------------------------------

    def cells(self) -> list[str]:
        """The ids of every cell with rows on this database (jobs, schedules or meta)."""
        rows = self._all("SELECT cell_id FROM jobs UNION SELECT cell_id FROM schedules"
                         " UNION SELECT cell_id FROM meta ORDER BY 1")
        return [r["cell_id"] for r in rows]

    def cell(self, cell_id: str) -> CellReader:
        """The read-only rows of cell ``cell_id`` (any cell of the database, through this
        store's connection); KeyError for a cell with no rows."""
        if cell_id not in self.cells():
            raise KeyError(f"no cell {cell_id!r} on this database")
        return CellReader(cell_id, PgStore._view(self.url, cell_id, self._conn))

    def _exec(self, query: Any, params: tuple | dict = (), landed: Any = None) -> int:
        """Run a statement; how many rows it touched. ``landed(db)``: see
        :meth:`PgConnection.run` (for a write that must not be made twice)."""
        return self._conn.run(lambda db: db.execute(query, params).rowcount, landed)

    def _all(self, query: Any, params: tuple | dict = (), landed: Any = None) -> list[dict]:
        return self._conn.run(lambda db: db.execute(query, params).fetchall(), landed)

    def _found(self, query: Any, params: tuple | dict, result: Any) -> Any:
        """A ``landed`` check: ``result`` when ``query`` finds a row, else NOT_LANDED."""
        def check(db: psycopg.Connection) -> Any:
            return result if db.execute(query, params).fetchone() is not None else NOT_LANDED
        return check

    # jobs -------------------------------------------------------------------

    def create_job(self, job: dict) -> None:
        """Insert a job; ``job`` has every column of the ``jobs`` table."""
        row = {c: job.get(c) for c in _JOB_COLUMNS}
        for c in _JOB_JSON:
            row[c] = None if row[c] is None else _dumps(row[c])
        query = sql.SQL("INSERT INTO jobs (cell_id, {cols}) VALUES (%(_cell)s, {marks})").format(
            cols=sql.SQL(", ").join(map(sql.Identifier, _JOB_COLUMNS)),
            marks=sql.SQL(", ").join(map(sql.Placeholder, _JOB_COLUMNS)),
        )
        self._exec(query, {**row, "_cell": self.cell_id}, landed=self._found(
            "SELECT 1 FROM jobs WHERE cell_id = %s AND id = %s", (self.cell_id, row["id"]), None))

    def update_job(self, job_id: str, **fields: Any) -> None:
        unknown = set(fields) - set(_JOB_COLUMNS)
        if unknown:
            raise KeyError(f"no job column(s) {sorted(unknown)}")
        if not fields:
            return
        row = {c: (_dumps(v) if c in _JOB_JSON and v is not None else v) for c, v in fields.items()}
        query = sql.SQL("UPDATE jobs SET {sets} WHERE cell_id = %(_cell)s AND id = %(_id)s").format(
            sets=_assignments(row),
        )
        self._exec(query, {**row, "_cell": self.cell_id, "_id": job_id})

    def finish_job(self, job_id: str, activate_at: float | None = None, **fields: Any) -> bool:
        """Write a job's final fields and, given ``activate_at``, activate it; atomically.

        ``False`` (nothing written) when the job is no longer queued or running. A
        job already closed with this very ``finished_at`` was closed by this call's
        attempt whose connection broke as it committed: ``True``, nothing written twice.
        """
        def work(db: psycopg.Connection) -> bool:
            with db.transaction():
                row = db.execute(
                    "SELECT state, finished_at FROM jobs WHERE cell_id = %s AND id = %s"
                    " FOR UPDATE", (self.cell_id, job_id),
                ).fetchone()
                if row is None:
                    return False
                if row["state"] not in ACTIVE_STATES:
                    return (fields.get("finished_at") is not None
                            and row["finished_at"] == fields["finished_at"]
                            and row["state"] == fields.get("state"))
                self.update_job(job_id, **fields)
                if activate_at is not None:
                    self.activate(job_id, activate_at)
            return True

        return self._conn.run(work)

    def get_job(self, job_id: str) -> dict | None:
        rows = self._all(
            "SELECT * FROM jobs WHERE cell_id = %s AND id = %s", (self.cell_id, job_id)
        )
        return _job(_strip(rows[0])) if rows else None

    def job_state(self, job_id: str) -> tuple[str, str | None] | None:
        """``(state, error)`` of a job, or ``None``."""
        rows = self._all(
            "SELECT state, error FROM jobs WHERE cell_id = %s AND id = %s", (self.cell_id, job_id)
        )
        return (rows[0]["state"], rows[0]["error"]) if rows else None

    def list_jobs(self, limit: int, offset: int) -> tuple[list[dict], int]:
        """A page of jobs, newest first, and the total count."""
        rows = self._all(
            "SELECT * FROM jobs WHERE cell_id = %s ORDER BY created_at DESC, seq DESC"
            " LIMIT %s OFFSET %s", (self.cell_id, limit, offset),
        )
        total = self._all("SELECT COUNT(*) AS n FROM jobs WHERE cell_id = %s", (self.cell_id,))
        return [_job(_strip(r)) for r in rows], int(total[0]["n"])

    def last_job(self, mode: str | None = None, state: str | None = None) -> dict | None:
        """The newest job with this mode and state (either may be ``None`` for any)."""
        rows = self._all(
            "SELECT * FROM jobs WHERE cell_id = %(cell)s"
            " AND (%(mode)s::text IS NULL OR mode = %(mode)s)"
            " AND (%(state)s::text IS NULL OR state = %(state)s)"
            " ORDER BY created_at DESC, seq DESC LIMIT 1",
            {"cell": self.cell_id, "mode": mode, "state": state},
        )
        return _job(_strip(rows[0])) if rows else None

    def finished_jobs(self, mode: str | None = None, limit: int = 20) -> list[dict]:
        """Finished jobs of ``mode`` (``None``: any), newest end first, at most ``limit``."""
        rows = self._all(
            "SELECT * FROM jobs WHERE cell_id = %(cell)s AND finished_at IS NOT NULL"
            " AND (%(mode)s::text IS NULL OR mode = %(mode)s)"
            " ORDER BY finished_at DESC, seq DESC LIMIT %(limit)s",
            {"cell": self.cell_id, "mode": mode, "limit": limit},
        )
        return [_job(_strip(r)) for r in rows]

    def count_by_state(self) -> dict[str, int]:
        rows = self._all(
            "SELECT state, COUNT(*) AS n FROM jobs WHERE cell_id = %s GROUP BY state",
            (self.cell_id,),
        )
        return {r["state"]: int(r["n"]) for r in rows}

    def mark_interrupted(self, now: float, reason: str) -> list[str]:
        """Mark every queued/running job of this cell ``interrupted`` (at start-up); their ids."""
        rows = self._all(
            "UPDATE jobs SET state = 'interrupted', error = %s, finished_at = %s"
            " WHERE cell_id = %s AND state = ANY(%s) RETURNING id, seq",
            (reason, now, self.cell_id, list(ACTIVE_STATES)),
        )
        return [r["id"] for r in sorted(rows, key=lambda r: r["seq"])]

    # the archive ---------------------------------------------------------------

    def archive_jobs(self, state: str, limit: int = 100, local: bool = False) -> list[dict]:
        """Jobs of this cell whose log has archive state ``state``, oldest finished first;
        with ``local`` only those whose local copy was not removed."""
        rows = self._all(
            "SELECT * FROM jobs WHERE cell_id = %s AND archive_state = %s"
            " AND (NOT %s OR local_removed_at IS NULL)"
            " ORDER BY finished_at, seq LIMIT %s", (self.cell_id, state, local, limit),
        )
        return [_job(_strip(r)) for r in rows]

    def archive_backlog(self) -> int:
        """How many of this cell's runs' logs wait for their upload."""
        rows = self._all("SELECT COUNT(*) AS n FROM jobs WHERE cell_id = %s"
                         " AND archive_state = 'pending'", (self.cell_id,))
        return int(rows[0]["n"])

    def job_by_log(self, mcap_path: str | None = None, archive_key: str | None = None
                   ) -> dict | None:
        """The newest job of this cell whose log was ``mcap_path`` or is ``archive_key``."""
        rows = self._all(
            "SELECT * FROM jobs WHERE cell_id = %(cell)s AND ((mcap_path = %(p)s::text)"
            " OR (archive_key = %(k)s::text)) ORDER BY created_at DESC, seq DESC LIMIT 1",
            {"cell": self.cell_id, "p": mcap_path, "k": archive_key},
        )
        return _job(_strip(rows[0])) if rows else None

    # events -----------------------------------------------------------------

    def add_event(self, job_id: str, kind: str, message: str, data: dict, t_s: float) -> int:
        row = (self.cell_id, job_id, kind, message, _dumps(data), float(t_s))

        def landed(db: psycopg.Connection) -> Any:  # the same event, written after the last
            found = db.execute(
                "SELECT id FROM events WHERE cell_id = %s AND job_id = %s AND kind = %s"
                " AND message = %s AND data = %s AND t_s = %s AND id > %s ORDER BY id LIMIT 1",
                (*row, self._last_event_id)).fetchone()
            return [found] if found else NOT_LANDED

        rows = self._all(
            "INSERT INTO events (cell_id, job_id, kind, message, data, t_s)"
            " VALUES (%s, %s, %s, %s, %s, %s) RETURNING id", row, landed=landed,
        )
        self._last_event_id = max(self._last_event_id, int(rows[0]["id"]))
        return int(rows[0]["id"])

    def events(self, job_id: str, after_id: int = 0) -> list[dict]:
        """The job's events with an id above ``after_id``, oldest first."""
        rows = self._all(
            "SELECT id, kind, message, data, t_s FROM events"
            " WHERE cell_id = %s AND job_id = %s AND id > %s ORDER BY id",
            (self.cell_id, job_id, after_id),
        )
        return [{**r, "data": json.loads(r["data"])} for r in rows]

    # activations --------------------------------------------------------------

    def activate(self, job_id: str, now: float) -> None:
        row = (self.cell_id, job_id, now)
        self._exec("INSERT INTO activations (cell_id, job_id, activated_at) VALUES (%s, %s, %s)",
                   row, landed=self._found("SELECT 1 FROM activations WHERE cell_id = %s"
                                           " AND job_id = %s AND activated_at = %s", row, None))

    def active(self) -> dict | None:
        """``{"job_id", "activated_at"}`` of the active transform, or ``None``."""
        rows = self._all(
            "SELECT job_id, activated_at FROM activations WHERE cell_id = %s"
            " ORDER BY id DESC LIMIT 1", (self.cell_id,),
        )
        return dict(rows[0]) if rows else None

    # schedules ----------------------------------------------------------------

    def put_schedule(self, schedule: dict) -> None:
        """Insert or replace a schedule (every column, as SQLite's ``INSERT OR REPLACE``)."""
        row = {c: schedule.get(c) for c in _SCHEDULE_COLUMNS}
        row["enabled"] = int(bool(row["enabled"]))
        row["runs"] = row["runs"] or 0
        row["skips"] = row["skips"] or 0
        rest = [c for c in _SCHEDULE_COLUMNS if c != "name"]
        query = sql.SQL(
            "INSERT INTO schedules (cell_id, {cols}) VALUES (%(_cell)s, {marks})"
            " ON CONFLICT (cell_id, name) DO UPDATE SET {sets}"
        ).format(
            cols=sql.SQL(", ").join(map(sql.Identifier, _SCHEDULE_COLUMNS)),
            marks=sql.SQL(", ").join(map(sql.Placeholder, _SCHEDULE_COLUMNS)),
            sets=sql.SQL(", ").join(
                sql.SQL("{c} = EXCLUDED.{c}").format(c=sql.Identifier(c)) for c in rest
            ),
        )
        self._exec(query, {**row, "_cell": self.cell_id})

    def update_schedule(self, name: str, **fields: Any) -> None:
        unknown = set(fields) - set(_SCHEDULE_COLUMNS)
        if unknown:
            raise KeyError(f"no schedule column(s) {sorted(unknown)}")
        if not fields:
            return
        if "enabled" in fields:
            fields["enabled"] = int(bool(fields["enabled"]))
        query = sql.SQL(
            "UPDATE schedules SET {sets} WHERE cell_id = %(_cell)s AND name = %(_name)s"
        ).format(sets=_assignments(fields))
        self._exec(query, {**fields, "_cell": self.cell_id, "_name": name})

    def get_schedule(self, name: str) -> dict | None:
        rows = self._all("SELECT * FROM schedules WHERE cell_id = %s AND name = %s",
                         (self.cell_id, name))
        return _schedule(_strip(rows[0])) if rows else None

    def list_schedules(self) -> list[dict]:
        rows = self._all("SELECT * FROM schedules WHERE cell_id = %s ORDER BY name",
                         (self.cell_id,))
        return [_schedule(_strip(r)) for r in rows]

    def delete_schedule(self, name: str) -> bool:
        key = (self.cell_id, name)
        return self._exec("DELETE FROM schedules WHERE cell_id = %s AND name = %s", key,
                          landed=self._gone("schedules", key)) > 0

    # schedule queue and history ------------------------------------------------

    def queue_schedule(self, name: str, due_at: float, queued_at: float) -> bool:
        """Queue a due run of schedule ``name``; ``False`` when one is already queued."""
        row = (self.cell_id, name, due_at, queued_at)
        return self._exec(
            "INSERT INTO schedule_queue (cell_id, name, due_at, queued_at)"
            " VALUES (%s, %s, %s, %s) ON CONFLICT DO NOTHING", row,
            landed=self._found("SELECT 1 FROM schedule_queue WHERE cell_id = %s AND name = %s"
                               " AND due_at = %s AND queued_at = %s", row, 1),
        ) > 0

    def unqueue_schedule(self, name: str) -> bool:
        key = (self.cell_id, name)
        return self._exec("DELETE FROM schedule_queue WHERE cell_id = %s AND name = %s", key,
                          landed=self._gone("schedule_queue", key)) > 0

    def schedule_queue(self) -> list[dict]:
        """Queued runs ``{"name", "due_at", "queued_at"}``, oldest due first."""
        rows = self._all(
            "SELECT name, due_at, queued_at FROM schedule_queue WHERE cell_id = %s"
            " ORDER BY due_at, queued_at, name", (self.cell_id,),
        )
        return [dict(r) for r in rows]

    def add_schedule_history(self, name: str, due_at: float, at: float, outcome: str,
                             note: str, job_id: str | None = None) -> int:
        row = (self.cell_id, name, due_at, at, outcome, job_id, note)

        def landed(db: psycopg.Connection) -> Any:
            found = db.execute(
                "SELECT id FROM schedule_history WHERE cell_id = %s AND name = %s"
                " AND due_at = %s AND at = %s AND outcome = %s"
                " AND job_id IS NOT DISTINCT FROM %s AND note = %s ORDER BY id DESC LIMIT 1",
                row).fetchone()
            return [found] if found else NOT_LANDED

        rows = self._all(
            "INSERT INTO schedule_history (cell_id, name, due_at, at, outcome, job_id, note)"
            " VALUES (%s, %s, %s, %s, %s, %s, %s) RETURNING id", row, landed=landed,
        )
        return int(rows[0]["id"])

    def schedule_history(self, name: str | None = None, limit: int = 100) -> list[dict]:
        """What due times led to (newest first), of one schedule or of all."""
        rows = self._all(
            "SELECT id, name, due_at, at, outcome, job_id, note FROM schedule_history"
            " WHERE cell_id = %(cell)s AND (%(name)s::text IS NULL OR name = %(name)s)"
            " ORDER BY id DESC LIMIT %(limit)s",
            {"cell": self.cell_id, "name": name, "limit": limit},
        )
        return [dict(r) for r in rows]

    # meta ---------------------------------------------------------------------

    def get_meta(self, key: str) -> Any:
        rows = self._all("SELECT value FROM meta WHERE cell_id = %s AND key = %s",
                         (self.cell_id, key))
        return json.loads(rows[0]["value"]) if rows else None

    def set_meta(self, key: str, value: Any) -> None:
        self._exec(
            "INSERT INTO meta (cell_id, key, value) VALUES (%s, %s, %s)"
            " ON CONFLICT (cell_id, key) DO UPDATE SET value = EXCLUDED.value",
            (self.cell_id, key, _dumps(value)),
        )


    def _gone(self, table: str, key: tuple) -> Any:
        """A ``landed`` check for a delete of the row ``(cell_id, name)`` of ``table``:
        gone is taken as deleted by the lost attempt (1 row), else NOT_LANDED."""
        query = sql.SQL("SELECT 1 FROM {} WHERE cell_id = %s AND name = %s").format(
            sql.Identifier(table))

        def check(db: psycopg.Connection) -> Any:
            return NOT_LANDED if db.execute(query, key).fetchone() is not None else 1
        return check


def _assignments(fields: dict) -> sql.Composed:
    return sql.SQL(", ").join(
        sql.SQL("{} = {}").format(sql.Identifier(c), sql.Placeholder(c)) for c in fields
    )


def _strip(row: dict) -> dict:
    """A row without the columns the SQLite store has not (``cell_id``, ``seq``)."""
    return {k: v for k, v in row.items() if k not in ("cell_id", "seq")}
