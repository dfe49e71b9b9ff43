"""Prometheus text exposition (format 0.0.4) of the service's state.

Every figure is read from the store, so counters survive a restart. A gauge
with no value yet (no verify run, no active transform) is left out rather
than exported as NaN.

Every sample carries the label ``cell_id``: the config's ``cell.id``, else
:data:`DEFAULT_CELL_ID`, so a fleet's alerts and dashboards
(``configs/monitoring/``) tell the cells apart without relabelling. The
limits the alerts compare against are exported too (the drift thresholds of
``api.verify``), so a rule never disagrees with the config.
"""

from __future__ import annotations

from collections.abc import Callable

from service.api.jobs import MODES, JobManager
from service.api.scheduler import MAX_QUEUED, Scheduler
from service.api.store import FINAL_STATES, Store
from service.config import CellConfig

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
DEFAULT_CELL_ID = "default"  # the cell_id label of a service whose config sets no cell.id


def _number(v: object) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


class _Exposition:
    """Metric families in the text format; ``cell_id`` is added to every sample."""

    def __init__(self, cell_id: str) -> None:
        self.cell_id = cell_id
        self.lines: list[str] = []

    def metric(self, name: str, kind: str, help_text: str,
               samples: list[tuple[dict[str, str], float | None]]) -> None:
        self.lines.append(f"# HELP {name} {help_text}")
        self.lines.append(f"# TYPE {name} {kind}")
        for labels, value in samples:
            if value is None:
                continue
            label_text = ",".join(
                f'{k}="{_escape(v)}"' for k, v in {"cell_id": self.cell_id, **labels}.items()
            )
            self.lines.append(f"{name}{{{label_text}}} {value!r}")

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def _escape(v: str) -> str:
    return v.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _last_ended(store: Store, mode: str) -> dict | None:
    """The newest job of ``mode`` in a final state, in the store's order (newest created)."""
    newest = store.last_job(mode=mode)
    if newest is None or newest["state"] in FINAL_STATES:
        return newest
    # a run of this mode is under way (one at a time): the newest ended one is older
    ended = [j for s in FINAL_STATES if (j := store.last_job(mode=mode, state=s)) is not None]
    return max(ended, key=lambda j: j["created_at"]) if ended else None


def render_metrics(store: Store, jobs: JobManager, scheduler: Scheduler,
                   config: CellConfig) -> str:
    """The ``/metrics`` body.

    Parameters
    ----------
    store, jobs, scheduler : the service's; ``scheduler.clock`` gives "now" for the
        seconds a schedule is overdue.
    config : the cell config: ``cell.id`` (the ``cell_id`` label) and the drift
        thresholds ``api.verify.drift_threshold_mm`` / ``_deg``.
    """
    out = _Exposition(config.cell.id or DEFAULT_CELL_ID)
    now = scheduler.clock()
    counts = store.count_by_state()
    out.metric(
        "handeye_runs_total", "counter", "Runs that ended, by final state.",
        [({"state": s}, float(counts.get(s, 0))) for s in FINAL_STATES],
    )
    out.metric(
        "handeye_run_failures_total", "counter", "Runs that ended in state failed.",
        [({}, float(counts.get("failed", 0)))],
    )
    ended = {m: _last_ended(store, m) for m in MODES}
    out.metric(
        "handeye_last_run_failed", "gauge",
        "1 when the newest ended run of this mode ended in state failed, else 0.",
        [({"mode": m}, None if j is None else float(j["state"] == "failed"))
         for m, j in ended.items()],
    )
    succeeded = {m: store.last_job(mode=m, state="succeeded") for m in MODES}
    out.metric(
        "handeye_last_success_timestamp_seconds", "gauge",
        "When the newest succeeded run of this mode ended [unix s].",
        [({"mode": m}, _number((j or {}).get("finished_at"))) for m, j in succeeded.items()],
    )
    out.metric(
        "handeye_robot_busy", "gauge", "1 while a job drives the robot.",
        [({}, 1.0 if jobs.active_job_id else 0.0)],
    )
    active = store.active()
    drift = store.get_meta("last_drift") or {}
    if active is None or (_number(drift.get("at")) or 0.0) < active["activated_at"]:
        drift = {}  # no transform, or the drift was that of one active before
    out.metric(
        "handeye_last_drift_mm", "gauge",
        "Translation drift of the active transform at its last verify run [mm]; absent "
        "until a verify ran after its activation.",
        [({}, _number(drift.get("translation_mm")))],
    )
    out.metric(
        "handeye_last_drift_deg", "gauge",
        "Rotation drift of the active transform at its last verify run [deg]; absent "
        "until a verify ran after its activation.",
        [({}, _number(drift.get("rotation_deg")))],
    )
    verify = config.api.verify
    out.metric(
        "handeye_drift_threshold_mm", "gauge",
        "Translation drift a verify run accepts, api.verify.drift_threshold_mm [mm].",
        [({}, float(verify.drift_threshold_mm))],
    )
    out.metric(
        "handeye_drift_threshold_deg", "gauge",
        "Rotation drift a verify run accepts, api.verify.drift_threshold_deg [deg].",
        [({}, float(verify.drift_threshold_deg))],
    )
    out.metric(
        "handeye_drift_flagged", "gauge",
        "1 when a verify run found drift above the thresholds since the last activation.",
        [({}, 1.0 if store.get_meta("drift_flag") else 0.0)],
    )
    last = store.last_job(mode="calibrate", state="succeeded")
    residuals = ((last or {}).get("result") or {}).get("residuals") or {}
    out.metric(
        "handeye_last_reprojection_rms_px", "gauge",
        "Reprojection RMS of the last succeeded calibration [px].",
        [({}, _number(residuals.get("reprojection_rms_px")))],
    )
    active_job = store.get_job(active["job_id"]) if active else None
    unc = ((active_job or {}).get("result") or {}).get("uncertainty") or {}
    out.metric(
        "handeye_active_translation_sigma_mm", "gauge",
        "1-sigma translation uncertainty of the active camera transform [mm].",
        [({}, _number(unc.get("translation_mm_1sigma")))],
    )
    out.metric(
        "handeye_active_rotation_sigma_deg", "gauge",
        "1-sigma rotation uncertainty of the active camera transform [deg].",
        [({}, _number(unc.get("rotation_deg_1sigma")))],
    )
    out.metric(
        "handeye_active_activated_timestamp_seconds", "gauge",
        "When the active transform was activated [unix s].",
        [({}, _number(active["activated_at"]) if active else None)],
    )
    if jobs.config.archive.url is not None:  # left out when no archive is configured
        out.metric(
            "handeye_archive_backlog_runs", "gauge",
            "Finished runs whose log waits for its upload to the archive (archive.url).",
            [({}, float(store.archive_backlog()))],
        )
    schedules = store.list_schedules()
    skips = sum(s["skips"] for s in schedules)
    out.metric(
        "handeye_schedule_skips_total", "counter",
        f"Scheduled due times that started no run: the queue was full ({MAX_QUEUED} runs "
        "waiting for the robot), the schedule was still queued from an earlier due time, or "
        "a verify had nothing active to verify (a busy robot queues the run instead).",
        [({}, float(skips))],
    )

    def per_schedule(value: Callable[[dict], float | None]
                     ) -> list[tuple[dict[str, str], float | None]]:
        return [({"schedule": s["name"], "mode": s["mode"]}, value(s)) for s in schedules]

    out.metric(
        "handeye_schedule_next_run_timestamp_seconds", "gauge",
        "When the enabled schedule comes due next [unix s].",
        per_schedule(lambda s: _number(s["next_run_at"]) if s["enabled"] else None),
    )
    out.metric(
        "handeye_schedule_last_run_timestamp_seconds", "gauge",
        "When the schedule last started a run [unix s].",
        per_schedule(lambda s: _number(s["last_run_at"])),
    )

    def overdue(s: dict) -> float | None:
        if not s["enabled"]:
            return None
        due = scheduler.overdue_since(s, now)
        return 0.0 if due is None else float(now - due)

    out.metric(
        "handeye_schedule_overdue_seconds", "gauge",
        "Seconds since the enabled schedule's oldest due time that has not started a run "
        "(0: none; counted from its last run's start or its last change) [s].",
        per_schedule(overdue),
    )
    return out.text()
