"""Scheduled runs: 5-field cron expressions that start verify or recalibrate jobs.

Times are evaluated in the server's local time zone (``TZ``, else
``/etc/localtime``, else UTC). A schedule whose time comes while a job drives
the robot is skipped with a note, never queued; fire times missed while the
service was down are not caught up (the next one is computed at start-up).
:meth:`Scheduler.tick` does one pass at the injected clock's time, so tests
fire a schedule by moving the clock; :meth:`Scheduler.start` calls it from a
background thread.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime, tzinfo
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from croniter import croniter

from service.api.jobs import JobManager, NoActiveTransformError, RobotBusyError
from service.api.store import Store

log = logging.getLogger("handeye.scheduler")

SCHEDULE_MODES = ("verify", "recalibrate")


def local_timezone() -> tzinfo:
    """The zone of ``TZ``, else of ``/etc/localtime``, else UTC."""
    name = os.environ.get("TZ")
    if name:
        try:
            return ZoneInfo(name.lstrip(":"))
        except (ZoneInfoNotFoundError, ValueError):
            log.warning("TZ=%r is not a known time zone; schedules use UTC", name)
            return UTC
    try:
        with open("/etc/localtime", "rb") as f:
            return ZoneInfo.from_file(f, key="localtime")
    except (OSError, ValueError):
        return UTC


def validate_cron(expr: str) -> str:
    """``expr`` normalised to single spaces; ValueError naming the problem."""
    fields = expr.split()
    if len(fields) != 5:
        raise ValueError(
            f"expected 5 fields (minute hour day-of-month month day-of-week), got {len(fields)}"
        )
    norm = " ".join(fields)
    if not croniter.is_valid(norm):
        raise ValueError(f"{norm!r} is not a valid cron expression")
    return norm


def next_fire_time(expr: str, after_s: float, tz: tzinfo = UTC) -> float:
    """The first time [unix s] strictly after ``after_s`` that ``expr`` matches in ``tz``."""
    base = datetime.fromtimestamp(after_s, tz)
    return float(croniter(expr, base).get_next(float))


def iso(t: float | None) -> str | None:
    """Unix seconds as ISO 8601 UTC, ``None`` stays ``None``."""
    if t is None:
        return None
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="milliseconds")


class Scheduler:
    """Fires the stored schedules through a :class:`JobManager`."""

    def __init__(
        self, store: Store, jobs: JobManager, clock: Callable[[], float] = time.time,
        tz: tzinfo | None = None,
    ):
        self.store = store
        self.jobs = jobs
        self.clock = clock
        self.tz = tz or local_timezone()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        now = clock()
        for s in store.list_schedules():
            store.update_schedule(s["name"], next_run_at=next_fire_time(s["cron"], now, self.tz))

    def put(self, name: str, cron: str, mode: str, enabled: bool = True) -> dict:
        """Create or replace a schedule; ValueError for a bad cron or mode."""
        if mode not in SCHEDULE_MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {SCHEDULE_MODES}")
        cron = validate_cron(cron)
        now = self.clock()
        with self._lock:
            old = self.store.get_schedule(name) or {}
            self.store.put_schedule({
                **old, "name": name, "cron": cron, "mode": mode, "enabled": enabled,
                "created_at": old.get("created_at", now), "updated_at": now,
                "next_run_at": next_fire_time(cron, now, self.tz),
            })
        return self.get(name)

    def get(self, name: str) -> dict | None:
        s = self.store.get_schedule(name)
        return None if s is None else self._public(s)

    def list(self) -> list[dict]:
        return [self._public(s) for s in self.store.list_schedules()]

    def delete(self, name: str) -> bool:
        with self._lock:
            return self.store.delete_schedule(name)

    def _public(self, s: dict) -> dict:
        return {
            "name": s["name"], "cron": s["cron"], "mode": s["mode"], "enabled": s["enabled"],
            "timezone": str(getattr(self.tz, "key", None) or self.tz),
            "next_run_at": iso(s["next_run_at"]) if s["enabled"] else None,
            "last_run_at": iso(s["last_run_at"]), "last_job_id": s["last_job_id"],
            "last_note": s["last_note"], "runs": s["runs"], "skips": s["skips"],
            "created_at": iso(s["created_at"]), "updated_at": iso(s["updated_at"]),
        }

    def tick(self) -> list[dict]:
        """Fire every enabled schedule whose time has come; what each firing did.

        Each entry is ``{"name", "job_id" | None, "note"}``; a schedule fires at
        most once per tick however many of its times have passed.
        """
        fired = []
        with self._lock:
            now = self.clock()
            for s in self.store.list_schedules():
                if not s["enabled"]:
                    continue
                if s["next_run_at"] is None or s["next_run_at"] > now:
                    continue
                fired.append(self._fire(s, now))
                self.store.update_schedule(
                    s["name"], next_run_at=next_fire_time(s["cron"], now, self.tz)
                )
        return fired

    def _fire(self, s: dict, now: float) -> dict:
        mode = "verify" if s["mode"] == "verify" else "calibrate"
        try:
            job_id = self.jobs.start(mode, trigger=f"schedule:{s['name']}")
        except (RobotBusyError, NoActiveTransformError) as e:
            note = f"skipped at {iso(now)}: {e}"
            log.warning("schedule %s %s", s["name"], note)
            self.store.update_schedule(
                s["name"], last_run_at=now, last_job_id=None, last_note=note, skips=s["skips"] + 1
            )
            return {"name": s["name"], "job_id": None, "note": note}
        note = f"started {mode} job {job_id} at {iso(now)}"
        log.info("schedule %s %s", s["name"], note)
        self.store.update_schedule(
            s["name"], last_run_at=now, last_job_id=job_id, last_note=note, runs=s["runs"] + 1
        )
        return {"name": s["name"], "job_id": job_id, "note": note}

    def start(self, interval_s: float = 1.0) -> None:
        """Tick every ``interval_s`` (wall time) in a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            return
        self._stop.clear()

        def loop() -> None:
            while not self._stop.wait(interval_s):
                try:
                    self.tick()
                except Exception:
                    log.exception("scheduler tick failed")

        self._thread = threading.Thread(target=loop, name="handeye-scheduler", daemon=True)
        self._thread.start()

    def halt(self) -> None:
        """Fire nothing from now on (signal-handler safe; :meth:`stop` joins the thread)."""
        self._stop.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
