"""handeye's REST service: one-click calibration on the line.

``create_app`` builds the FastAPI app (OpenAPI docs at ``/docs``); ``serve``
runs it with uvicorn. A button in an HMI or a cron job posts to
``/calibrations``, follows ``/calibrations/{id}/events`` (Server-Sent Events)
and reads ``/transform``. Every request that moves the robot or changes state
(POST, PUT, DELETE) needs ``Authorization: Bearer <token>`` when a token is
configured (``HANDEYE_TOKEN`` wins over ``api.token``); without one the
service only binds to the loopback interface.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import os
import secrets
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from email.parser import HeaderParser
from importlib import metadata
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, FastAPI, HTTPException, Query, Request, Response
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from service.api.jobs import (
    JobManager,
    NoActiveTransformError,
    RobotBusyError,
    ServiceStoppingError,
)
from service.api.metrics import CONTENT_TYPE, render_metrics
from service.api.scheduler import Scheduler, iso, validate_cron
from service.api.store import FINAL_STATES, Store, jsonable
from service.config import CellConfig, ConfigError, config_text, load_config

try:
    from service.run.runner import run_calibration
except ImportError:
    run_calibration = None

log = logging.getLogger("handeye.api")

SSE_POLL_S = 0.05
SSE_HEARTBEAT_S = 15.0
CANCEL_WAIT_S = 10.0
SSE_STOP_WAIT_S = 3.0


def _version() -> str:
    try:
        return metadata.version("handeye")
    except metadata.PackageNotFoundError:
        return "unknown"


def configured_token(config: CellConfig) -> str | None:
    """The API token: ``HANDEYE_TOKEN`` if set and non-empty, else ``api.token``."""
    return os.environ.get("HANDEYE_TOKEN") or config.api.token or None


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


# request / response bodies ------------------------------------------------------


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StartRequest(_Body):
    """Overrides for one run; everything else comes from the cell config."""

    mode: Literal["calibrate", "verify", "dry_run"] = Field(
        "calibrate",
        description="calibrate: full run; verify: short drift check of the active transform; "
        "dry_run: plan and move without solving",
    )
    n_poses: int | None = Field(None, ge=3, le=100, description="overrides plan.n_poses")
    speed_scale: float | None = Field(
        None, gt=0, le=1, allow_inf_nan=False, description="overrides robot.speed_scale"
    )


class StartResponse(BaseModel):
    id: str
    state: str


class JobOut(BaseModel):
    id: str
    mode: str
    state: Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
    trigger: str = Field(description='"api", "schedule:<name>" or "drift:<verify job id>"')
    progress: dict[str, Any] = Field(description='{"step", "pose", "n_poses"} of the run')
    result: dict[str, Any] | None
    error: str | None
    note: str | None
    mcap_path: str | None
    active: bool = Field(description="this job's result is the active transform")
    options: dict[str, Any]
    created_at: str | None
    started_at: str | None
    finished_at: str | None


class JobPage(BaseModel):
    items: list[JobOut]
    total: int
    limit: int
    offset: int


class ScheduleRequest(_Body):
    cron: str = Field(description="5-field cron expression in the server's local time zone",
                      examples=["*/5 * * * *"])
    mode: Literal["verify", "recalibrate"] = "verify"
    enabled: bool = True

    @field_validator("cron")
    @classmethod
    def _cron(cls, v: str) -> str:
        return validate_cron(v)


class ScheduleOut(BaseModel):
    name: str
    cron: str
    mode: str
    enabled: bool
    timezone: str
    next_run_at: str | None
    last_run_at: str | None
    last_job_id: str | None
    last_note: str | None
    runs: int
    skips: int
    created_at: str | None
    updated_at: str | None
    queued_due_at: str | None = Field(
        None, description="a due run waits for the robot: the time it came due")


class ScheduleHistoryOut(BaseModel):
    due_at: str | None
    at: str | None
    outcome: Literal["started", "queued", "skipped", "dropped"]
    job_id: str | None
    note: str


class HealthOut(BaseModel):
    status: Literal["ok"]
    robot_busy: bool
    active_job_id: str | None
    drift_flagged: bool
    auth_required: bool
    version: str


class ReplayRequest(_Body):
    mcap_path: str = Field(min_length=1, description="path of an MCAP run log on the server")


_REPLAY_BODY = {
    "required": True,
    "content": {
        "application/json": {"schema": {
            "type": "object", "additionalProperties": False, "required": ["mcap_path"],
            "properties": {"mcap_path": {"type": "string", "minLength": 1}},
        }},
        "multipart/form-data": {"schema": {
            "type": "object", "required": ["file"],
            "properties": {"file": {"type": "string", "format": "binary"}},
        }},
    },
}

ScheduleName = Annotated[str, PathParam(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]


def parse_multipart(body: bytes, content_type: str) -> dict[str, tuple[str | None, bytes]]:
    """The parts of a ``multipart/form-data`` body: ``{name: (filename, content)}``.

    Raises
    ------
    ValueError : no boundary, or a part without headers or a name.
    """
    header = HeaderParser().parsestr(f"Content-Type: {content_type}\r\n\r\n")
    boundary = header.get_param("boundary")
    if not isinstance(boundary, str) or not boundary:
        raise ValueError("multipart body without a boundary")
    parts: dict[str, tuple[str | None, bytes]] = {}
    chunks = body.split(b"--" + boundary.encode("latin-1"))
    if len(chunks) < 3:
        raise ValueError("multipart body without a closing boundary")
    for chunk in chunks[1:]:
        if chunk.startswith(b"--"):
            break
        head, sep, content = chunk.removeprefix(b"\r\n").partition(b"\r\n\r\n")
        if not sep:
            raise ValueError("multipart part without headers")
        headers = HeaderParser().parsestr(head.decode("latin-1") + "\r\n\r\n")
        name = headers.get_param("name", header="content-disposition")
        if not isinstance(name, str):
            raise ValueError("multipart part without a name")
        parts[name] = (headers.get_filename(), content.removesuffix(b"\r\n"))
    return parts


def _validation_error(loc: tuple, msg: str, value: Any = None) -> RequestValidationError:
    return RequestValidationError(
        [{"type": "value_error", "loc": loc, "msg": msg, "input": value}]
    )


# the app ------------------------------------------------------------------------


def create_app(
    config: CellConfig, config_text: str, *, runner: Callable | None = run_calibration,
    clock: Callable[[], float] = time.time, replay: Callable | None = None,
    scheduler_tick_s: float | None = 1.0,
) -> FastAPI:
    """The REST service for one cell.

    Parameters
    ----------
    config, config_text : the cell config and its YAML text (logged with every run).
    runner : ``run_calibration``-compatible callable; ``None`` imports
        ``service.run.runner.run_calibration`` when a run starts.
    clock : unix time [s] for job times, activations and schedules.
    replay : ``replay_run``-compatible callable; ``None`` imports
        ``service.log.replay.replay_run`` on the first replay.
    scheduler_tick_s : how often the scheduler thread checks schedules [s]
        (wall time); ``None`` starts no thread (tests call ``app.state.scheduler.tick()``).
    """
    store = Store(config.api.db_path)
    jobs = JobManager(config, config_text, store, runner=runner, clock=clock)
    jobs.recover()
    scheduler = Scheduler(store, jobs, clock=clock)
    token = configured_token(config)
    version = _version()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if scheduler_tick_s is not None:
            scheduler.start(scheduler_tick_s)
        yield
        scheduler.stop()
        await run_in_threadpool(jobs.shutdown)

    app = FastAPI(
        title="handeye",
        version=version,
        description=(
            "One-click camera-to-robot calibration. POST /calibrations starts a run, "
            "/calibrations/{id}/events streams its progress, GET /transform gives the active "
            "camera transform. POST, PUT and DELETE need `Authorization: Bearer <token>` when "
            "the service has a token."
        ),
        lifespan=lifespan,
    )
    app.state.store = store
    app.state.jobs = jobs
    app.state.scheduler = scheduler
    bearer = HTTPBearer(auto_error=False, description="the service's API token")

    def require_token(
        credentials: HTTPAuthorizationCredentials | None = Depends(bearer),  # noqa: B008
    ) -> None:
        if token is None:
            return
        given = credentials.credentials if credentials else ""
        if not secrets.compare_digest(given.encode(), token.encode()):
            raise HTTPException(
                401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"}
            )

    secured = APIRouter(
        dependencies=[Depends(require_token)],
        responses={400: {"description": "a body that cannot be decoded"},
                   401: {"description": "missing or wrong bearer token"}},
    )

    def public_job(job: dict) -> dict:
        active = store.active()
        return {
            **{k: job[k] for k in (
                "id", "mode", "state", "trigger", "progress", "result", "error", "note",
                "mcap_path", "options",
            )},
            "active": bool(active and active["job_id"] == job["id"]),
            "created_at": iso(job["created_at"]), "started_at": iso(job["started_at"]),
            "finished_at": iso(job["finished_at"]),
        }

    def get_job_or_404(job_id: str) -> dict:
        job = store.get_job(job_id)
        if job is None:
            raise HTTPException(404, f"no calibration job {job_id!r}")
        return job

    def transform_payload() -> dict | None:
        active = store.active()
        job = store.get_job(active["job_id"]) if active else None
        if job is None or not job["result"]:
            return None
        result = job["result"]
        drift = store.get_meta("last_drift")
        if drift and drift.get("at", 0) < active["activated_at"]:
            drift = None
        name = _camera_name(result)
        parent, _, child = (name or "T__").removeprefix("T_").partition("_")
        return jsonable({
            "job_id": job["id"], "activated_at": iso(active["activated_at"]),
            "calibrated_at": iso(job["finished_at"]), "setup": result.get("setup"),
            "name": name, "parent_frame": parent or None, "child_frame": child or None,
            **_formats(result, name),
            "uncertainty": result.get("uncertainty"), "residuals": result.get("residuals"),
            "last_drift": drift,
            "drift_flagged": bool(store.get_meta("drift_flag")),
        })

    # calibrations ---------------------------------------------------------------

    @secured.post(
        "/calibrations", status_code=202, response_model=StartResponse,
        tags=["calibrations"],
        responses={409: {"description": "a job already drives the robot, or nothing to verify"},
                   503: {"description": "the service is stopping"}},
    )
    def start_calibration(
        response: Response, body: Annotated[StartRequest | None, Body()] = None,
    ) -> Any:
        """Start a run; 409 when a job already drives the robot (one robot, one job)."""
        body = body or StartRequest()
        try:
            job_id = jobs.start(body.mode, n_poses=body.n_poses, speed_scale=body.speed_scale)
        except RobotBusyError as e:
            return JSONResponse({"detail": str(e), "job_id": e.job_id}, status_code=409)
        except NoActiveTransformError as e:
            raise HTTPException(409, str(e)) from None
        except ServiceStoppingError as e:
            raise HTTPException(503, str(e)) from None
        response.headers["Location"] = f"/calibrations/{job_id}"
        return {"id": job_id, "state": "queued"}

    @app.get("/calibrations", response_model=JobPage, tags=["calibrations"])
    def list_calibrations(
        limit: Annotated[int, Query(ge=1, le=500)] = 20,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> Any:
        """Past and current jobs, newest first."""
        items, total = store.list_jobs(limit, offset)
        return {"items": [public_job(j) for j in items], "total": total,
                "limit": limit, "offset": offset}

    @app.get("/calibrations/{job_id}", response_model=JobOut, tags=["calibrations"],
             responses={404: {"description": "unknown job"}})
    def get_calibration(job_id: str) -> Any:
        return public_job(get_job_or_404(job_id))

    @app.get(
        "/calibrations/{job_id}/events", tags=["calibrations"],
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}},
                         "description": "`event: <kind>` / `data: <json>` until the job ends; "
                         "the last event is `end` with the final state"},
                   404: {"description": "unknown job"}},
    )
    async def calibration_events(job_id: str, request: Request) -> StreamingResponse:
        """Server-Sent Events of a run: past events first, then live ones, then ``end``.

        Every event has an ``id:``; reconnecting with ``Last-Event-ID`` resumes after it.
        """
        get_job_or_404(job_id)
        try:
            after = int(request.headers.get("last-event-id", "0"))
        except ValueError:
            after = 0
        return StreamingResponse(
            _sse(store, jobs, job_id, after), media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @secured.post(
        "/calibrations/{job_id}/cancel", response_model=JobOut,
        tags=["calibrations"],
        responses={202: {"description": "cancel requested; the job is still stopping"},
                   404: {"description": "unknown job"}, 409: {"description": "already ended"}},
    )
    def cancel_calibration(job_id: str) -> Any:
        """Stop the arm; the job ends ``cancelled`` and keeps what it captured."""
        job = get_job_or_404(job_id)
        if not jobs.cancel(job_id):
            raise HTTPException(409, f"job {job_id} has already ended ({job['state']})")
        job = jobs.wait(job_id, CANCEL_WAIT_S)
        if job["state"] not in FINAL_STATES:
            return JSONResponse(public_job(job), status_code=202)
        return public_job(job)

    @secured.post(
        "/calibrations/{job_id}/activate", tags=["transform"],
        responses={404: {"description": "unknown job"},
                   409: {"description": "not a succeeded, accepted calibration"}},
    )
    def activate_calibration(job_id: str) -> Any:
        """Make this job's accepted result the active camera transform."""
        get_job_or_404(job_id)
        try:
            jobs.activate(job_id)
        except ValueError as e:
            raise HTTPException(409, str(e)) from None
        return transform_payload()

    @app.get("/transform", tags=["transform"],
             responses={404: {"description": "no active transform yet"}})
    def get_transform() -> Any:
        """The active, accepted camera transform (4x4 matrix, UR pose, ROS static TF)."""
        payload = transform_payload()
        if payload is None:
            raise HTTPException(404, "no active transform; run and accept a calibration first")
        return payload

    # replays ------------------------------------------------------------------

    @secured.post(
        "/replays", tags=["audit"], openapi_extra={"requestBody": _REPLAY_BODY},
        responses={404: {"description": "no such file"}, 415: {"description": "bad media type"},
                   422: {"description": "not a usable run log"}},
    )
    async def replay_log(request: Request) -> Any:
        """Re-solve a recorded run (a file on the server, or an upload) and compare results."""
        media = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if media == "application/json":
            try:
                data = json.loads(await request.body())
                path = ReplayRequest.model_validate(data).mcap_path
            except ValidationError as e:
                raise RequestValidationError(
                    [{**err, "loc": ("body", *err["loc"])} for err in e.errors()]
                ) from None
            except ValueError as e:
                raise _validation_error(("body",), f"invalid JSON: {e}") from None
            return await run_in_threadpool(_run_replay, replay, path, path)
        if media == "multipart/form-data":
            try:
                parts = parse_multipart(await request.body(), request.headers["content-type"])
            except ValueError as e:
                raise _validation_error(("body",), str(e)) from None
            if "file" not in parts:
                raise _validation_error(("body", "file"), "Field required")
            filename, content = parts["file"]
            with tempfile.TemporaryDirectory(prefix="handeye-replay-") as tmp:
                upload = Path(tmp) / (Path(filename or "upload.mcap").name or "upload.mcap")
                upload.write_bytes(content)
                return await run_in_threadpool(
                    _run_replay, replay, upload, filename or "uploaded file"
                )
        raise HTTPException(415, "send application/json {\"mcap_path\": ...} or a multipart "
                                 "form with a `file` part")

    # schedules ------------------------------------------------------------------

    @app.get("/schedules", response_model=list[ScheduleOut], tags=["schedules"])
    def list_schedules() -> Any:
        return scheduler.list()

    @secured.put("/schedules/{name}", response_model=ScheduleOut, tags=["schedules"])
    def put_schedule(name: ScheduleName, body: ScheduleRequest) -> Any:
        """Create or replace a schedule. ``verify`` checks drift; ``recalibrate`` calibrates."""
        return scheduler.put(name, body.cron, body.mode, body.enabled)

    @app.get("/schedules/{name}/history", response_model=list[ScheduleHistoryOut],
             tags=["schedules"], responses={404: {"description": "unknown schedule"}})
    def schedule_history(
        name: ScheduleName, limit: Annotated[int, Query(ge=1, le=500)] = 100,
    ) -> Any:
        """What the schedule's due times led to, newest first: started, queued (the robot
        was busy), skipped (already queued, queue full, nothing to verify) or dropped."""
        if scheduler.get(name) is None:
            raise HTTPException(404, f"no schedule {name!r}")
        return scheduler.history(name, limit)

    @secured.delete("/schedules/{name}", status_code=204, tags=["schedules"],
                    responses={404: {"description": "unknown schedule"}})
    def delete_schedule(name: ScheduleName) -> Response:
        if not scheduler.delete(name):
            raise HTTPException(404, f"no schedule {name!r}")
        return Response(status_code=204)

    # service ------------------------------------------------------------------

    @app.get("/health", response_model=HealthOut, tags=["service"])
    def health() -> Any:
        return {
            "status": "ok", "robot_busy": jobs.active_job_id is not None,
            "active_job_id": jobs.active_job_id,
            "drift_flagged": bool(store.get_meta("drift_flag")),
            "auth_required": token is not None, "version": version,
        }

    @app.get("/metrics", response_class=PlainTextResponse, tags=["service"])
    def metrics() -> PlainTextResponse:
        """Prometheus text exposition."""
        return PlainTextResponse(render_metrics(store, jobs), media_type=CONTENT_TYPE)

    app.include_router(secured)
    return app


def _camera_name(result: dict) -> str | None:
    from solver.problem import unknown_names

    try:
        return unknown_names(result.get("setup"))[0]
    except ValueError:
        return None


def _formats(result: dict, name: str | None) -> dict:
    from service.formats import transform_formats

    try:
        return transform_formats(result)
    except (KeyError, ValueError, TypeError) as e:
        log.debug("cannot format the stored result (%s); using its stored formats", e)
    if isinstance(result.get("formats"), dict):
        return result["formats"]
    return {"matrix": result.get(name), "ur_pose": result.get(f"{name}_ur_pose")}


def _run_replay(replay: Callable | None, path: str | Path, shown: str | Path) -> dict:
    if replay is None:
        try:
            from service.log.replay import replay_run as replay
        except ImportError as e:
            raise HTTPException(503, f"replay is not available in this build: {e}") from None
    try:
        report = replay(path)
    except FileNotFoundError:
        raise HTTPException(404, f"no such file on the server: {shown}") from None
    except IsADirectoryError:
        raise HTTPException(422, f"{shown} is a directory, not an MCAP file") from None
    except OSError as e:
        raise HTTPException(422, f"cannot read {shown}: {e.strerror or e}") from None
    except ValueError as e:
        raise HTTPException(422, f"{shown}: {e}") from None
    except Exception as e:
        log.exception("replay of %s failed", shown)
        raise HTTPException(422, f"cannot replay {shown}: {type(e).__name__}: {e}") from None
    return jsonable(report.to_dict() if hasattr(report, "to_dict") else report)


def _sse_frame(kind: str, data: dict, event_id: int | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {kind}\ndata: {json.dumps(jsonable(data), allow_nan=False)}\n\n"


async def _sse(store: Store, jobs: JobManager, job_id: str, after: int) -> AsyncIterator[str]:
    """The stream of one job; when the service stops, ``end`` once the job has ended (or
    after ``SSE_STOP_WAIT_S``, within uvicorn's graceful drain)."""
    last_beat = time.monotonic()
    stop_deadline: float | None = None
    while True:
        seen = jobs.changes
        job = store.get_job(job_id)
        for e in store.events(job_id, after):
            after = e["id"]
            yield _sse_frame(e["kind"], {k: e[k] for k in ("kind", "message", "data", "t_s")},
                             e["id"])
        if job is None or job["state"] in FINAL_STATES:
            yield _sse_frame("end", {
                "id": job_id, "state": job["state"] if job else None,
                "error": job["error"] if job else None,
            })
            return
        if jobs.stopping:
            stop_deadline = stop_deadline or time.monotonic() + SSE_STOP_WAIT_S
            if time.monotonic() > stop_deadline:
                yield _sse_frame("end", {"id": job_id, "state": job["state"],
                                         "error": f"{jobs.stopping}; the job is still stopping"})
                return
        waited = 0.0
        while jobs.changes == seen and waited < 1.0 and not (jobs.stopping and waited > 0.2):
            await asyncio.sleep(SSE_POLL_S)
            waited += SSE_POLL_S
        if time.monotonic() - last_beat > SSE_HEARTBEAT_S:
            last_beat = time.monotonic()
            yield ": keep-alive\n\n"


def serve(config_path: str, host: str = "127.0.0.1", port: int = 8000) -> int:
    """Load the config and run the service with uvicorn until stopped; the exit code.

    Refuses (exit code 2) a non-loopback ``host`` when no token is configured.
    """
    import uvicorn

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                                                       "%(message)s")
    try:
        config = load_config(config_path)
        text = config_text(config_path)
    except ConfigError as e:
        print(f"handeye serve: {e}", file=sys.stderr)
        return 2
    token = configured_token(config)
    if token is None and not is_loopback(host):
        print(
            f"handeye serve: refusing to listen on {host} without an API token: anyone on the "
            "network could move the robot. Set HANDEYE_TOKEN (or api.token in the config), "
            "or listen on 127.0.0.1.",
            file=sys.stderr,
        )
        return 2
    if token is None:
        log.warning(
            "no API token configured: listening on %s only; any local user can start runs. "
            "Set HANDEYE_TOKEN to serve on the network.", host,
        )
    _end_stale_children(config)
    app = create_app(config, text)
    _run_stop_first(app, uvicorn.Config(app, host=host, port=port, log_level="info",
                                        timeout_graceful_shutdown=5))
    return 0


def _run_stop_first(app: FastAPI, config: Any) -> None:
    """uvicorn's ``run``, with SIGTERM / SIGINT stopping the arm before the drain."""
    from service.api.shutdown import StopFirstServer

    StopFirstServer(config, app).run()


def _end_stale_children(config: CellConfig) -> None:
    """Record this service's children; end those a killed predecessor left running."""
    from service.procs import start_service_registry

    for r in start_service_registry(config.api.db_path):
        log.warning("ended a stale %s (pid %s) of the service pid %s", r.get("role"),
                    r.get("pid"), (r.get("owner") or {}).get("pid"))
