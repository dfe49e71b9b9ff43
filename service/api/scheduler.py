"""Scheduled runs: 5-field cron expressions that start verify or recalibrate jobs.

Times are evaluated in the server's local time zone (``TZ``, else
``/etc/localtime``, else UTC). When a schedule comes due it joins a queue;
every tick starts the queued run that has waited longest (oldest due time
first; among runs due at the same time, the schedule that ran least recently,
then the name) as soon as no job drives the robot. The queue is bounded: one
entry per schedule (a schedule that comes due again while queued is recorded
as skipped, it runs once) and at most :data:`MAX_QUEUED` entries. Every due
time leaves a line in the schedule's history (``started``, ``queued``,
``skipped``, ``dropped``) in the store; the queue survives a restart. Fire
times missed while the service was down are not caught up (the next one is
computed at start-up). :meth:`Scheduler.tick` does one pass at the injected
clock's time, so tests fire a schedule by moving the clock;
:meth:`Scheduler.start` calls it from a background thread.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime, tzinfo
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

from croniter import CroniterError, croniter
from croniter.croniter import CroniterBadDateError

from service.api.jobs import (
    JobManager,
    NoActiveTransformError,
    RobotBusyError,
    ServiceStoppingError,
)
from service.api.store import Store
from service.api.store_errors import StoreError

log = logging.getLogger("handeye.scheduler")

SCHEDULE_MODES = ("verify", "recalibrate")
CRON_HORIZON_YEARS = 5  # a valid cron must fire within this (29 February does, every 4 years)
CRON_PATTERN = r"^\s*[0-9A-Za-z*/,?#-]+(?:\s+[0-9A-Za-z*/,?#-]+){4}\s*$"
MAX_QUEUED = 8
MAX_CRON_CHARS = 200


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
    """``expr`` normalised to single spaces; ValueError naming the problem.

    The one check of a cron expression (the API's request model calls it):
    five fields, each valid, and a date that matches (``0 0 30 2 *`` never
    comes due and is refused).
    """
    if len(expr) > MAX_CRON_CHARS:
        raise ValueError(f"a cron expression has at most {MAX_CRON_CHARS} characters")
    fields = expr.split()
    if len(fields) != 5:
        raise ValueError(
            f"expected 5 fields (minute hour day-of-month month day-of-week), got {len(fields)}"
        )
    norm = " ".join(fields)
    try:
        valid = croniter.is_valid(norm)
    except Exception:  # noqa: BLE001 - whatever croniter trips over is an invalid expression
        valid = False
    if not valid:
        raise ValueError(f"{norm!r} is not a valid cron expression")
    try:
        croniter(norm, datetime.now(UTC), max_years_between_matches=CRON_HORIZON_YEARS
                 ).get_next(float)
    except (CroniterError, ValueError, OverflowError):
        raise ValueError(
            f"{norm!r} never comes due: no date matches it within {CRON_HORIZON_YEARS} years "
            "(e.g. 30 February)"
        ) from None
    return norm


def next_fire_time(expr: str, after_s: float, tz: tzinfo = UTC) -> float:
    """The first time [unix s] strictly after ``after_s`` that ``expr`` matches in ``tz``.

    Raises
    ------
    ValueError : no date matches ``expr`` (e.g. day 30 of February).
    """
    base = datetime.fromtimestamp(after_s, tz)
    try:
        return float(croniter(expr, base).get_next(float))
    except CroniterBadDateError:
        raise ValueError(
            f"{expr!r} never comes due: no date matches its day of month and month"
        ) from None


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
            store.update_schedule(s["name"], next_run_at=self._next(s, now))

    def _next(self, s: dict, now: float) -> float | None:
        """The schedule's next fire time, ``None`` (never) for a cron that matches no date."""
        try:
            return next_fire_time(s["cron"], now, self.tz)
        except ValueError as e:
            log.warning("schedule %s: %s", s["name"], e)
            return None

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
            if not enabled and self.store.unqueue_schedule(name):
                self._history(name, now, now, "dropped", "schedule disabled while queued")
        return self.get(name)

    def get(self, name: str) -> dict | None:
        s = self.store.get_schedule(name)
        return None if s is None else self._public(s)

    def list(self) -> list[dict]:
        return [self._public(s) for s in self.store.list_schedules()]

    def delete(self, name: str) -> bool:
        with self._lock:
            self.store.unqueue_schedule(name)
            return self.store.delete_schedule(name)

    def history(self, name: str, limit: int = 100) -> list[dict]:
        """What the schedule's due times led to, newest first."""
        return [
            {"due_at": iso(h["due_at"]), "at": iso(h["at"]), "outcome": h["outcome"],
             "job_id": h["job_id"], "note": h["note"]}
            for h in self.store.schedule_history(name, limit)
        ]

    def _public(self, s: dict) -> dict:
        return {
            "name": s["name"], "cron": s["cron"], "mode": s["mode"], "enabled": s["enabled"],
            "timezone": str(getattr(self.tz, "key", None) or self.tz),
            "next_run_at": iso(s["next_run_at"]) if s["enabled"] else None,
            "last_run_at": iso(s["last_run_at"]), "last_job_id": s["last_job_id"],
            "last_note": s["last_note"], "runs": s["runs"], "skips": s["skips"],
            "created_at": iso(s["created_at"]), "updated_at": iso(s["updated_at"]),
            "queued_due_at": iso(self._queued().get(s["name"])),
        }

    def overdue_since(self, s: dict, now: float) -> float | None:
        """The oldest due time [unix s] of schedule ``s`` (a store row) that has passed
        without a run starting since: the first fire time after the later of the start
        of its last run and its last ``put``, when that is at or before ``now``.

        ``None`` when the schedule is disabled, when that fire time is still to come
        (nothing is overdue) or its cron matches no date. A run that starts covers every
        due time before it (a schedule due again while queued runs once). Fire times
        missed while the service was down count: the schedule really did not run then.
        """
        if not s["enabled"]:
            return None
        since = max(s["last_run_at"] or 0.0, s["updated_at"] or s["created_at"] or 0.0)
        try:
            due = next_fire_time(s["cron"], since, self.tz)
        except ValueError:
            return None
        return due if due <= now else None

    def queued_runs(self) -> list[dict]:
        """The runs waiting for the robot in the order they start:
        ``{"schedule", "mode", "due_at", "queued_at"}`` (ISO 8601 UTC)."""
        schedules = {s["name"]: s for s in self.store.list_schedules()}
        return [
            {"schedule": q["name"], "mode": (schedules.get(q["name"]) or {}).get("mode", "?"),
             "due_at": iso(q["due_at"]), "queued_at": iso(q.get("queued_at"))}
            for q in self._in_line(schedules)
        ]

    def _queued(self) -> dict[str, float]:
        return {q["name"]: q["due_at"] for q in self.store.schedule_queue()}

    def tick(self) -> list[dict]:
        """Queue the schedules that came due, then start the queued run first in line.

        Returns what this pass did, one entry per schedule it touched:
        ``{"name", "outcome", "job_id" | None, "note", "due_at"}`` with outcome
        ``started``, ``queued`` (waits for the robot), ``skipped`` (already
        queued, queue full, or nothing to verify) or ``dropped``. A schedule
        comes due at most once per tick however many of its times have passed.
        """
        with self._lock:
            now = self.clock()
            schedules = {s["name"]: s for s in self.store.list_schedules()}
            done: dict[str, dict] = {}
            new: set[str] = set()
            for s in schedules.values():
                if not s["enabled"] or s["next_run_at"] is None or s["next_run_at"] > now:
                    continue
                due = s["next_run_at"]
                self.store.update_schedule(s["name"], next_run_at=self._next(s, now))
                queued = self._queued()
                if s["name"] in queued:
                    done[s["name"]] = self._skip(
                        s, due, now, f"still queued since its time {iso(queued[s['name']])}; "
                        "it runs once")
                elif len(queued) >= MAX_QUEUED:
                    done[s["name"]] = self._skip(
                        s, due, now, f"the queue is full ({MAX_QUEUED} runs wait for the robot)")
                else:
                    self.store.queue_schedule(s["name"], due, now)
                    new.add(s["name"])
            for entry in self._in_line(schedules):
                s = schedules.get(entry["name"])
                if s is None or not s["enabled"]:
                    self.store.unqueue_schedule(entry["name"])
                    done[entry["name"]] = self._entry(entry["name"], entry["due_at"], now,
                                                      "dropped", "schedule gone or disabled")
                    continue
                outcome = self._start(s, entry["due_at"], now)
                if outcome is None:  # the robot is busy: everyone keeps their place
                    break
                done[s["name"]] = outcome
                if outcome["job_id"] is not None:
                    break
            for name in sorted(new - set(done)):
                due = self._queued()[name]
                busy = self.jobs.active_job_id
                note = (f"queued at {iso(now)}: job {busy} is driving the robot" if busy
                        else f"queued at {iso(now)}")
                log.info("schedule %s %s", name, note)
                done[name] = self._entry(name, due, now, "queued", note)
                self.store.update_schedule(name, last_note=note)
        return list(done.values())

    def _in_line(self, schedules: dict[str, dict]) -> list[dict]:
        """The queue in the order runs start: oldest due time first, then the schedule
        that ran least recently, then the name."""
        def key(q: dict) -> tuple:
            last = (schedules.get(q["name"]) or {}).get("last_run_at") or 0.0
            return (q["due_at"], last, q["name"])

        return sorted(self.store.schedule_queue(), key=key)

    def _entry(self, name: str, due: float, now: float, outcome: str, note: str,
               job_id: str | None = None) -> dict:
        self._history(name, due, now, outcome, note, job_id)
        return {"name": name, "outcome": outcome, "job_id": job_id, "note": note,
                "due_at": due}

    def _history(self, name: str, due: float, now: float, outcome: str, note: str,
                 job_id: str | None = None) -> None:
        self.store.add_schedule_history(name, due, now, outcome, note, job_id)

    def _skip(self, s: dict, due: float, now: float, why: str) -> dict:
        note = f"skipped at {iso(now)}: {why}"
        log.warning("schedule %s %s", s["name"], note)
        self.store.update_schedule(s["name"], last_note=note, skips=s["skips"] + 1)
        s["skips"] += 1
        return self._entry(s["name"], due, now, "skipped", note)

    def _start(self, s: dict, due: float, now: float) -> dict | None:
        """Start the queued run of ``s``; what happened, ``None`` when it must wait."""
        mode = "verify" if s["mode"] == "verify" else "calibrate"
        try:
            job_id = self.jobs.start(mode, trigger=f"schedule:{s['name']}")
        except (RobotBusyError, ServiceStoppingError):
            return None
        except NoActiveTransformError as e:
            self.store.unqueue_schedule(s["name"])
            return self._skip(s, due, now, str(e))
        self.store.unqueue_schedule(s["name"])
        waited = f" (due {iso(due)})" if due < now - 60 else ""
        note = f"started {mode} job {job_id} at {iso(now)}{waited}"
        log.info("schedule %s %s", s["name"], note)
        self.store.update_schedule(
            s["name"], last_run_at=now, last_job_id=job_id, last_note=note, runs=s["runs"] + 1
        )
        return self._entry(s["name"], due, now, "started", note, job_id)

    def start(self, interval_s: float = 1.0) -> None:
        """Tick every ``interval_s`` (wall time) in a daemon thread until :meth:`stop`."""
        if self._thread is not None:
            return
        self._stop.clear()

        def loop() -> None:
            down: str | None = None
            while not self._stop.wait(interval_s):
                try:
                    self.tick()
                except StoreError as e:  # nothing fires until the store is back
                    if str(e) != down:
                        log.warning("scheduler: the store cannot be used (%s); schedules "
                                    "wait", e)
                    down = str(e)
                    continue
                except Exception:
                    log.exception("scheduler tick failed")
                if down is not None:
                    log.info("scheduler: the store is back")
                    down = None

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
