"""Calibration jobs: one robot, one job at a time, each run in a worker thread.

A :class:`JobManager` starts a run through the runner callable (the contract
of ``service.run.runner.run_calibration``), stores every event the run emits,
keeps the job's progress, and on the run's end records its state and result,
activates an accepted calibration (``api.auto_activate``), and for a
``verify`` run judges the drift of the active transform against the
configured thresholds, then flags it or starts a recalibration
(``api.verify.on_drift``).

A run's writes go through a :class:`service.api.store_backlog.StoreBacklog`:
while the store cannot be reached the run goes on, its writes are kept in
order and made when the store is back, each job whose writes were kept
first saying so in a ``store`` event (how long, why). Starting a run needs the
store (its job row is written first): :meth:`JobManager.start` raises
:class:`service.api.store_errors.StoreError` while it is down.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

from service.api.priority import ThreadLauncher
from service.api.store import ACTIVE_STATES, Store, jsonable
from service.api.store_backlog import Outage, StoreBacklog
from service.api.store_errors import StoreError
from service.config import CellConfig
from service.run.acceptance import drift_verdict
from service.run.events import Approval, cancel_cause, request_cancel

log = logging.getLogger("handeye.jobs")

Runner = Callable[..., Any]
MODES = ("calibrate", "verify", "dry_run")
VERIFY_DROPS = ("accepted", "why", "acceptance", "formats")
"""Keys a verify's result does not keep: it is judged by its drift only (no acceptance), and
its camera pose is a measurement of the active transform's drift, not one to paste into a
robot program (no ``formats``, the paste-ready forms a calibration's result carries)."""
INTERRUPTED_REASON = "service stopped during the run"
MANUAL = "manual"  # the trigger of a run an operator or client started (POST /calibrations)


def interrupted_reason(service_pid: int | None) -> str:
    """Why a job left running by a service process that is gone was closed."""
    return INTERRUPTED_REASON + (f" (pid {service_pid})" if service_pid else "") + (
        "; the controller's watchdog stopped the arm where it stood (the next run moves it "
        "home first)")


class RobotBusyError(RuntimeError):
    """Another job drives the robot; ``job_id`` names it."""

    def __init__(self, job_id: str | None, by: str | None = None):
        who = by or f"job {job_id}"
        super().__init__(f"{who} is driving the robot; one robot runs one job at a time")
        self.job_id = job_id


class NoActiveTransformError(RuntimeError):
    """A verify run needs an active transform to check."""


class ServiceStoppingError(RuntimeError):
    """The service is stopping: no new run starts."""


def _default_runner() -> Runner:
    from service.run.runner import run_calibration

    return run_calibration


def _run_options(**fields: Any) -> Any:
    try:
        from service.run.runner import RunOptions
    except ImportError:
        return SimpleNamespace(**fields)
    return RunOptions(**fields)


def _event_fields(event: Any) -> tuple[str, str, dict, float]:
    if isinstance(event, dict):
        d = event
    elif hasattr(event, "to_dict"):
        d = event.to_dict()
    else:
        d = vars(event)
    data = d.get("data") or {}
    return (
        str(d.get("kind", "log")), str(d.get("message", "")),
        data if isinstance(data, dict) else {"value": data}, float(d.get("t_s", time.time())),
    )


class JobManager:
    """Starts, tracks and cancels runs; see the module docstring.

    Parameters
    ----------
    config, config_text : the cell and its YAML text, handed to every run.
    store : where jobs, events and activations live.
    runner : ``run_calibration``-compatible callable, or ``None`` to import it
        from ``service.run.runner`` at each run.
    clock : unix time [s].
    """

    def __init__(
        self, config: CellConfig, config_text: str, store: Store,
        runner: Runner | None = None, clock: Callable[[], float] = time.time,
    ):
        self.config = config
        self.config_text = config_text
        self.store = store
        self.runner = runner
        self.clock = clock
        self._lock = threading.Lock()
        self._done = threading.Condition(self._lock)
        self._active_id: str | None = None
        self._holder: str | None = None  # a read-only cell check holding the robot
        self._cancel: dict[str, threading.Event] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._frames: dict[str, Any] = {}
        self._frame_seq: dict[str, int] = {}
        self._approvals: dict[str, _Waiting] = {}  # the stage waiting, per job
        self.changes = 0
        self.stopping: str | None = None
        self._launcher = ThreadLauncher()  # runs keep this priority, not the HTTP threads'
        self.archiver: Any = None  # service.api.archiver.Archiver with an archive.url
        self.backlog = StoreBacklog(on_back=self._note_outage, clock=clock)
        self._progress: dict[str, dict] = {}  # of the running job (written, maybe late)
        self._mcap: dict[str, str] = {}  # the running job's log, once the run names it

    # queries ------------------------------------------------------------------

    @property
    def active_job_id(self) -> str | None:
        return self._active_id

    def active_result(self) -> dict | None:
        """The result JSON of the active transform, or ``None``."""
        active = self.store.active()
        if active is None:
            return None
        job = self.store.get_job(active["job_id"])
        return job["result"] if job else None

    def latest_frame(self, job_id: str) -> tuple[int, Any] | None:
        """The newest live frame of a job (``service.run.liveframes.LiveFrame``) and its
        sequence number, or ``None``; kept in memory for the newest job only."""
        with self._lock:
            frame = self._frames.get(job_id)
            return None if frame is None else (self._frame_seq[job_id], frame)

    def _on_frame(self, job_id: str, frame: Any) -> None:
        with self._lock:
            seq = self._frame_seq.get(job_id, 0) + 1
            self._frames = {job_id: frame}
            self._frame_seq = {job_id: seq}

    def recover(self) -> list[str]:
        """Mark the jobs a dead process left queued/running ``interrupted``; their ids.

        Each carries the reason with the pid of the service process that ran it
        and keeps the newest MCAP log found in its output folder.
        """
        ids = self.store.mark_interrupted(self.clock(), INTERRUPTED_REASON)
        for job_id in ids:
            job = self.store.get_job(job_id)
            options = (job["options"] or {}) if job else {}
            reason = interrupted_reason(options.get("service_pid"))
            out_dir = options.get("out_dir")
            logs = sorted(Path(out_dir).glob("*.mcap"), key=lambda p: p.stat().st_mtime) if (
                out_dir and Path(out_dir).is_dir()
            ) else []
            self.store.update_job(job_id, error=reason)
            if logs and not job["mcap_path"]:
                self.store.update_job(job_id, mcap_path=str(logs[-1]))
            self._emit(job_id, "error", reason)
            if self.archiver is not None:
                mcap = (self.store.get_job(job_id) or {}).get("mcap_path")
                archive_fields = self.archiver.enqueue_fields(job_id, mcap)
                if archive_fields:
                    self.store.update_job(job_id, **archive_fields)
                    self.archiver.announce(job_id, archive_fields["archive_key"])
                    self.archiver.wake()
            log.warning("job %s was interrupted by a stop of the service", job_id)
        return ids

    # commands -----------------------------------------------------------------

    def activate(self, job_id: str) -> None:
        """Make a succeeded, accepted calibration the active transform.

        Raises
        ------
        KeyError : no such job.
        ValueError : the job is not a succeeded, accepted calibration (the reason).
        """
        job = self.store.get_job(job_id)
        if job is None:
            raise KeyError(job_id)
        if job["mode"] != "calibrate":
            raise ValueError(f"job {job_id} is a {job['mode']} run; only calibrations activate")
        if job["state"] != "succeeded":
            raise ValueError(f"job {job_id} is {job['state']}; only a succeeded run activates")
        if not (job["result"] or {}).get("accepted"):
            why = "; ".join((job["result"] or {}).get("why") or []) or "not accepted"
            raise ValueError(f"job {job_id}'s result was not accepted: {why}")
        self.store.set_meta("drift_flag", None)
        self.store.activate(job_id, self.clock())
        self.changes += 1

    def start(
        self, mode: str = "calibrate", n_poses: int | None = None,
        speed_scale: float | None = None, trigger: str = MANUAL, confirm: bool = False,
    ) -> str:
        """Queue a run and start its worker; the new job's id.

        Raises
        ------
        RobotBusyError : a job is queued or running.
        NoActiveTransformError : ``mode == "verify"`` with nothing to verify.
        """
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        with self._lock:
            self._raise_if_busy("no new run starts")  # first: a queued verify waits its turn
            reference = None
            if mode == "verify":
                reference = self.active_result()
                if reference is None:
                    raise NoActiveTransformError("no active transform to verify; calibrate first")
                if n_poses is None:
                    n_poses = self.config.api.verify.n_poses
            job_id = uuid.uuid4().hex
            options = {
                "mode": mode, "n_poses": n_poses, "speed_scale": speed_scale,
                "out_dir": str(Path(self.config.output.dir) / job_id),
                "service_pid": os.getpid(),
            }
            if confirm:
                options["confirm"] = True
            progress = {"step": None, "pose": 0, "n_poses": n_poses or self.config.plan.n_poses}
            self.store.create_job({
                "id": job_id, "mode": mode, "state": "queued", "trigger": trigger,
                "options": options, "progress": progress, "created_at": self.clock(),
            })
            self._progress = {job_id: progress}
            self._mcap = {}
            self._active_id = job_id
            cancel = threading.Event()
            self._cancel[job_id] = cancel
            thread = threading.Thread(
                target=self._work, args=(job_id, options, reference, cancel),
                name=f"handeye-job-{job_id[:8]}", daemon=True,
            )
            self._threads[job_id] = thread
            self.changes += 1
            if self.stopping:  # halted while this job was being created
                cancel.set()
        self._launcher.start(thread)
        return job_id

    def _raise_if_busy(self, refused: str) -> None:
        """Under ``self._lock``: refuse while the service stops or the robot is taken."""
        if self.stopping:
            raise ServiceStoppingError(f"{self.stopping}: {refused}")
        if self._active_id is not None:
            raise RobotBusyError(self._active_id)
        if self._holder is not None:
            raise RobotBusyError(None, by=self._holder)

    @contextlib.contextmanager
    def holding_robot(self, what: str) -> Iterator[None]:
        """Keep runs from starting while ``what`` (a read-only cell check) talks to the
        controller; :class:`RobotBusyError` when a job or another check has it."""
        with self._lock:
            self._raise_if_busy("the cell is not checked now")
            self._holder = what
        try:
            yield
        finally:
            with self._lock:
                self._holder = None

    def cancel(self, job_id: str, by: str = "") -> bool:
        """Ask a queued or running job to stop; ``False`` when it has already ended.

        ``by`` says who asked, e.g. ``"from the dashboard (POST /calibrations/<id>/cancel,
        client 127.0.0.1)"``; the job's error and its events then say
        "cancelled by the operator <by>" and where the arm ended.
        """
        with self._lock:
            event = self._cancel.get(job_id)
            if event is None or job_id != self._active_id:
                return False
            request_cancel(event, f"cancelled by the operator {by}".strip())
            return True

    def wait(self, job_id: str, timeout_s: float | None = None) -> dict | None:
        """Wait until the job has ended (or the timeout passed); the job's record."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._done:
            while self._active_id == job_id:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._done.wait(left)
        return self.store.get_job(job_id)

    def halt(self, reason: str) -> None:
        """Stop at once: refuse new runs and cancel every job (its run stops the arm).

        Safe to call from a signal handler: it takes no lock and writes nothing;
        the jobs record ``cancelled`` with ``reason`` as they end.
        """
        self.stopping = reason
        for event in list(self._cancel.values()):
            request_cancel(event, reason)
        self.changes += 1

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Cancel the running job (the arm stops) and wait for it to end."""
        job_id = self._active_id
        if job_id is not None:
            log.warning("service stopping: cancelling job %s", job_id)
            with self._lock:
                event = self._cancel.get(job_id)
            if event is not None:
                request_cancel(event, self.stopping or "the service was stopped")
            self.wait(job_id, timeout_s)

    # worker -------------------------------------------------------------------

    def _write(self, job_id: str, call: Callable[[], Any],
               then: Callable[[Any], None] | None = None) -> None:
        """Make a job's store write now, or keep it until the store is back (in order)."""
        self.backlog.write(job_id, call, then)

    def _emit(self, job_id: str, kind: str, message: str, data: dict | None = None) -> None:
        event = (job_id, kind, message, {"source": "service", **(data or {})}, self.clock())
        self._write(job_id, lambda: self.store.add_event(*event))
        self.changes += 1

    def _on_event(self, job_id: str, event: Any) -> None:
        kind, message, data, t_s = _event_fields(event)
        self._write(job_id, lambda: self.store.add_event(job_id, kind, message, data, t_s))
        updates: dict[str, Any] = {}
        progress = {k: data[k] for k in ("step", "pose", "n_poses") if k in data}
        if progress:
            merged = {**self._progress.get(job_id, {}), **progress}
            self._progress[job_id] = merged
            updates["progress"] = merged
        if isinstance(data.get("mcap_path"), str):
            updates["mcap_path"] = self._mcap[job_id] = data["mcap_path"]
        if updates:
            self._write(job_id, lambda: self.store.update_job(job_id, **updates))
        self.changes += 1

    def _note_outage(self, job_id: str, outage: Outage) -> None:
        """Say on a job whose writes were kept that the store was away, and why: written
        straight to the store, before those writes (StoreError: still away)."""
        n = outage.kept[job_id]
        self.store.add_event(
            job_id, "store",
            f"the job store could not be reached for {outage.duration_s:.1f} s "
            f"({outage.error}); {n} of this job's writes were kept and are made now",
            {"source": "service", "outage_s": round(outage.duration_s, 3), "kept": n,
             "error": outage.error}, self.clock())
        self.changes += 1

    def _work(self, job_id: str, options: dict, reference: dict | None,
              cancel: threading.Event) -> None:
        fields: dict[str, Any]
        activate_at = None
        drift_exceeded = False
        try:
            started_at = self.clock()
            self._write(job_id, lambda: self.store.update_job(job_id, state="running",
                                                              started_at=started_at))
            self.changes += 1
            if cancel.is_set():
                cause = cancel_cause(cancel) or "cancelled"
                fields = {"state": "cancelled",
                          "error": f"{cause}, before the run started; nothing moved"}
            else:
                fields, drift_exceeded = self._run(job_id, options, reference, cancel)
                if self._accepted_calibration(options["mode"], fields) and (
                    self.config.api.auto_activate
                ):
                    activate_at = self.clock()
        except Exception as e:  # a bug in the runner or the service: the job fails, never the API
            log.error("job %s failed unexpectedly:\n%s", job_id, traceback.format_exc())
            fields = {"state": "failed", "error": f"{type(e).__name__}: {e}"}
        try:
            self._emit(job_id, "log", f"job {fields['state']}", {"state": fields["state"]})
            if activate_at is not None:
                self._write(job_id, lambda: self.store.set_meta("drift_flag", None))
            archived = self._archive_fields(job_id, fields)
            end = {"finished_at": self.clock(), **fields}
            self._write(job_id,
                        lambda: self.store.finish_job(job_id, activate_at=activate_at, **end),
                        then=lambda closed: self._ended(job_id, fields["state"], closed,
                                                        archived))
        except Exception:
            log.error("job %s: cannot record its end:\n%s", job_id, traceback.format_exc())
        finally:
            with self._done:
                self._active_id = None
                self._cancel.pop(job_id, None)
                self._threads.pop(job_id, None)
                self.changes += 1
                self._done.notify_all()
        if drift_exceeded and self.config.api.verify.on_drift == "recalibrate":
            self._recalibrate_after(job_id, fields.get("note"))

    def _ended(self, job_id: str, state: str, closed: bool, archived: bool) -> None:
        """Once a job's end is in the store: wake the archiver for its log, or say that
        another process had closed the job first."""
        if not closed:
            log.warning("job %s: ended %s but another process had already closed it",
                        job_id, state)
        elif archived:
            self.archiver.wake()

    def _archive_fields(self, job_id: str, fields: dict) -> bool:
        """Add to a job's final ``fields`` the columns marking its log ``pending`` for the
        archive (written with the job's end); whether it waits for an upload. Never
        raises: the archive never fails a run."""
        if self.archiver is None:
            return False
        try:
            mcap = fields.get("mcap_path") or self._mcap.get(job_id)
            archive_fields = self.archiver.enqueue_fields(job_id, mcap)
            if archive_fields:
                self.archiver.announce(job_id, archive_fields["archive_key"])
                fields.update(archive_fields)
            return bool(archive_fields)
        except Exception:  # noqa: BLE001 - the run's end is recorded whatever happens here
            log.error("job %s: its log is not queued for the archive:\n%s", job_id,
                      traceback.format_exc())
            return False

    def _run(self, job_id: str, options: dict, reference: dict | None,
             cancel: threading.Event) -> tuple[dict, bool]:
        runner = self.runner or _default_runner()
        extra = {"approve": self._approval_gate(job_id, cancel)} if options.get("confirm") else {}
        run_options = _run_options(
            mode=options["mode"], n_poses=options["n_poses"],
            speed_scale=options["speed_scale"], out_dir=Path(options["out_dir"]),
            reference=reference, on_frame=lambda frame: self._on_frame(job_id, frame),
            **extra,
        )
        outcome = runner(
            self.config, self.config_text, run_options,
            lambda event: self._on_event(job_id, event), cancel,
        )
        result = jsonable(outcome.result) if outcome.result is not None else None
        fields: dict[str, Any] = {
            "state": outcome.state, "result": result, "error": outcome.error,
        }
        if cancel.is_set() and outcome.state in ("failed", "cancelled"):
            fields.update(state="cancelled", error=self._cancelled_error(cancel, outcome))
        if outcome.mcap_path:
            fields["mcap_path"] = str(outcome.mcap_path)
        drift_exceeded = False
        if options["mode"] == "verify" and outcome.state == "succeeded" and result:
            drift_exceeded, note = self._judge_drift(job_id, result)
            fields["note"] = note
            fields["result"] = result
        return fields, drift_exceeded

    def _cancelled_error(self, cancel: threading.Event, outcome: Any) -> str:
        """The error of a cancelled job: its real cause first (the operator and the route,
        the service's stop, the approval timeout), then where the arm ended."""
        cause = cancel_cause(cancel) or self.stopping or "cancelled"
        arm = getattr(outcome, "arm", None)
        if outcome.state == "failed":  # the stop broke a move: the run's own message says more
            return f"{cause}; the arm was stopped ({outcome.error})"
        return f"{cause}; {arm}" if arm else f"{cause}; the arm was stopped ({outcome.error})"

    @staticmethod
    def _accepted_calibration(mode: str, fields: dict) -> bool:
        result = fields.get("result") or {}
        return mode == "calibrate" and fields["state"] == "succeeded" and (
            result.get("accepted") is True
        )

    def _judge_drift(self, job_id: str, result: dict) -> tuple[bool, str]:
        verify = self.config.api.verify
        drift = result.get("drift") or {}
        mm, deg = drift.get("translation_mm"), drift.get("rotation_deg")
        if mm is None or deg is None:
            result["verdict"] = drift_verdict(None, None, verify.drift_threshold_mm,
                                              verify.drift_threshold_deg)
            for key in VERIFY_DROPS:
                result.pop(key, None)
            return False, "the verify run reported no drift figure"
        verdict = drift_verdict(mm, deg, verify.drift_threshold_mm, verify.drift_threshold_deg)
        exceeded = not verdict["within_limits"] or bool(drift.get("exceeded"))
        if exceeded and verdict["within_limits"]:  # the run's own, stricter judgement
            verdict.update(within_limits=False,
                           summary=verdict["summary"].replace("within the limits",
                                                              "limits exceeded"))
        drift["exceeded"] = exceeded
        result["drift"] = drift
        result["verdict"] = verdict
        for key in VERIFY_DROPS:
            result.pop(key, None)
        figures = (
            f"drift of the active transform {mm:.3f} mm, {deg:.4f} deg"
            f" (thresholds {verify.drift_threshold_mm} mm, {verify.drift_threshold_deg} deg)"
        )
        record = {"job_id": job_id, "translation_mm": mm, "rotation_deg": deg,
                  "exceeded": exceeded, "at": self.clock()}
        self._write(job_id, lambda: self.store.set_meta("last_drift", record))
        if not exceeded:
            note = f"{figures}: within limits"
        elif verify.on_drift == "flag":
            self._write(job_id, lambda: self.store.set_meta("drift_flag", record))
            note = f"{figures}: exceeded; flagged, the active transform is unchanged"
        else:
            note = f"{figures}: exceeded; recalibrating"
        self._emit(job_id, "log", note, {"drift": drift})
        return exceeded, note

    def _recalibrate_after(self, verify_id: str, verify_note: str | None) -> None:
        try:
            new_id = self.start("calibrate", trigger=f"drift:{verify_id}")
        except (RobotBusyError, StoreError) as e:
            note = f"drift exceeded but no recalibration started: {e}"
            try:
                self.store.set_meta("drift_flag", self.store.get_meta("last_drift"))
            except StoreError:
                log.error("job %s: %s; the drift is not flagged either (the store is down)",
                          verify_id, note)
        else:
            note = f"drift exceeded: recalibration job {new_id} started"
        full = f"{verify_note}; {note}" if verify_note else note
        self._write(verify_id, lambda: self.store.update_job(verify_id, note=full))
        self._emit(verify_id, "log", note)

    # the operator's approval, stage by stage (``"confirm": true``) ------------------------

    def _approval_gate(self, job_id: str, cancel: threading.Event) -> Callable[..., bool]:
        """The run's ``approve`` callable for a job started with ``confirm``.

        Called once per stage (:mod:`service.run.approval`: ``bootstrap`` or ``home``
        before the first motion, then ``plan``). Each call records the stage
        (:meth:`approval`; a plan also at :meth:`plan`), puts the job in state
        ``awaiting_approval``, sends one ``awaiting_approval`` event naming the
        stage, and blocks until :meth:`approve` (True), a cancel or
        ``run.approval_timeout_s`` (False; the run then ends cancelled).
        """

        def gate(doc: dict, preview_path: Path | None) -> Approval:
            stage = str(doc.get("stage", "plan"))
            summary = str(doc.get("summary", ""))
            timeout_s = self.config.run.approval_timeout_s
            now = self.clock()
            waiting = _Waiting(stage)
            event = waiting.event
            if stage == "plan":
                shown = {"plan": jsonable(doc.get("plan", doc)),
                         "preview_path": None if preview_path is None else str(preview_path)}
                self._write(job_id, lambda: self.store.set_meta(_plan_key(job_id), shown))
            details = {k: v for k, v in doc.items() if k not in ("stage", "summary", "plan")}
            asked = jsonable({
                "stage": stage, "summary": summary, "details": details,
                "has_preview": preview_path is not None, "timeout_s": timeout_s,
                "requested_at": now, "deadline_at": now + timeout_s})
            self._write(job_id, lambda: self.store.set_meta(_approval_key(job_id), asked))
            with self._lock:
                self._approvals[job_id] = waiting
            self._write(job_id, lambda: self.store.update_job(job_id, state="awaiting_approval"))
            plan = stage == "plan"
            what = "the plan" if plan else f"the {stage} moves"
            self._emit(job_id, "awaiting_approval",
                       f"{what} {'waits' if plan else 'wait'} for approval ({summary}); "
                       f"approve within {timeout_s:g} s "
                       "(run.approval_timeout_s), or cancel",
                       {"state": "awaiting_approval", "stage": stage, "summary": summary,
                        "timeout_s": timeout_s})
            deadline = time.monotonic() + timeout_s
            try:
                while not event.wait(0.05):
                    if cancel.is_set():
                        return Approval(False, by="cancelled")
                    if time.monotonic() >= deadline:
                        cause = (f"{what} {'was' if plan else 'were'} not approved within "
                                 f"{timeout_s:g} s (run.approval_timeout_s)")
                        self._emit(job_id, "error", f"{cause}; cancelling")
                        request_cancel(cancel, cause)
                        return Approval(False, by=f"nobody within {timeout_s:g} s "
                                                  "(run.approval_timeout_s)")
                self._write(job_id, lambda: self.store.update_job(job_id, state="running"))
                self._emit(job_id, "log", f"{what} approved by {waiting.by}",
                           {"state": "running", "approved": stage, "by": waiting.by})
                return Approval(True, by=waiting.by)
            finally:
                with self._lock:
                    if job_id in self._approvals and self._approvals[job_id].event is event:
                        self._approvals.pop(job_id)
                self._write(job_id, lambda: self.store.set_meta(_approval_key(job_id), None))

        return gate

    def approve(self, job_id: str, stage: str | None = None, by: str = "API client"
                ) -> tuple[Literal["approved", "already", "other", "none"], str | None]:
        """Approve the stage a job waits at; ``(outcome, the stage concerned)``.

        ``"approved"``: this call approved that stage. ``"already"``: that stage
        was approved by an earlier call (another client) and the run has not yet
        gone on. ``"other"``: another stage than ``stage`` waits (it is named,
        and not approved: a stale client never approves a later stage).
        ``"none"``: nothing waits. Without ``stage`` the stage waiting is
        approved. Each stage is approved once, under the lock. ``by`` names who
        approved (``"API client 10.0.0.7"``); the run log records it.
        """
        with self._lock:
            waiting = self._approvals.get(job_id)
            if waiting is None:
                return "none", None
            named = stage is None or stage == waiting.stage
            if waiting.event.is_set():
                return ("already", waiting.stage) if named else ("none", None)
            if not named:
                return "other", waiting.stage
            # the job runs from its approval on: written here, before the run can go on to
            # ask for its next stage, so an approving client reads "running" at once
            self._write(job_id, lambda: self.store.update_job(job_id, state="running"))
            waiting.by = by
            waiting.event.set()
            return "approved", waiting.stage

    def approval(self, job_id: str) -> dict | None:
        """The stage a job waits at: ``{"stage", "summary", "details", "has_preview",
        "timeout_s", "requested_at", "deadline_at"}`` (unix times [s]), or None."""
        return self.store.get_meta(_approval_key(job_id))

    def plan(self, job_id: str) -> dict | None:
        """``{"plan": <plan document>, "preview_path": ...}`` of a job that showed its plan."""
        return self.store.get_meta(_plan_key(job_id))


@dataclass
class _Waiting:
    """A stage waiting for its approval: set ``event`` once approved, ``by`` whom."""

    stage: str
    event: threading.Event = field(default_factory=threading.Event)
    by: str | None = None


def is_active_state(state: str) -> bool:
    return state in ACTIVE_STATES



def _plan_key(job_id: str) -> str:
    return f"plan:{job_id}"


def _approval_key(job_id: str) -> str:
    return f"approval:{job_id}"
