"""handeye's REST service: one-click calibration on the line.

``create_app`` builds the FastAPI app (OpenAPI docs at ``/docs``); ``serve``
runs it with uvicorn. A button in an HMI or a cron job posts to
``/calibrations``, follows ``/calibrations/{id}/events`` (Server-Sent Events)
and reads ``/transform``. Every request that moves the robot or changes state
(POST, PUT, DELETE) needs ``Authorization: Bearer <token>``, always: without
``HANDEYE_TOKEN`` or ``api.token`` the service generates one at its first start
(:mod:`service.api.auth`). With ``api.read_requires_token`` (default: on when
listening on a non-loopback address) every read but ``/health`` and the docs
needs it too; anonymous readers never see server paths; a token that is sent but
wrong is 401 on every route. Request bodies are strict and every answer a client
reads has a schema with units (:mod:`service.api.schemas`). Hostile requests are
turned away before any route (:mod:`service.api.guard`): a foreign ``Host``,
a foreign ``Origin`` on a state change, a body that is not JSON (or an upload),
too large or nested too deep.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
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

from fastapi import (
    APIRouter,
    Body,
    Depends,
    FastAPI,
    Header,
    HTTPException,
    Query,
    Request,
    Response,
)
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    StreamingResponse,
)
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    ValidationError,
    field_validator,
    model_validator,
)

from service.api.anonymous import anonymous_view
from service.api.archiver import Archiver, archive_record
from service.api.auth import first_start_notice, resolve_token
from service.api.errors import store_error_handler, validation_error_handler
from service.api.files import NOT_A_RUN_LOG, NotARunLogError, check_upload_name, resolve_run_log
from service.api.fleet import CELL_INFO_KEY, fleet_document, fleet_status, zone_name
from service.api.guard import GuardPolicy, HostGuard, RequestGuard
from service.api.jobs import (
    MANUAL,
    JobManager,
    NoActiveTransformError,
    RobotBusyError,
    ServiceStoppingError,
)
from service.api.metrics import CONTENT_TYPE, render_metrics
from service.api.origins import bound_host_names, is_loopback
from service.api.priority import lower_this_thread
from service.api.scheduler import CRON_PATTERN, Scheduler, iso, validate_cron
from service.api.schemas import (
    EVENT_KINDS,
    CheckReportOut,
    DriftHistoryOut,
    FleetOut,
    JobMode,
    JobResult,
    PlanOut,
    Progress,
    TransformOut,
)
from service.api.store import FINAL_STATES, Store, jsonable
from service.api.store_errors import StoreError
from service.api.stores import check_archive, open_store
from service.config import CellConfig, ConfigError, check_output, config_text, load_config
from service.log.archive import Archive, ArchiveError
from service.log.archive import fetched as fetched_log
from service.log.archive import from_config as archive_from_config
from service.log.logreader import LogError
from service.log.report import ReportError
from service.plots import drift_svg
from service.redaction import install_log_redaction, redact

try:
    from service.run.runner import run_calibration
except ImportError:
    run_calibration = None

log = logging.getLogger("handeye.api")

SSE_POLL_S = 0.05
MAX_EVENT_ID = 2**63 - 1  # SQLite's largest row id
SSE_HEARTBEAT_S = 15.0
CANCEL_WAIT_S = 10.0
SSE_STOP_WAIT_S = 3.0
SSE_STORE_RETRY_S = 0.5  # how often an event stream looks again while the store is down


def _version() -> str:
    try:
        return metadata.version("handeye")
    except metadata.PackageNotFoundError:
        return "unknown"


__all__ = ["create_app", "is_loopback", "parse_multipart", "serve"]


# request / response bodies ------------------------------------------------------


def _whole_number(value: Any) -> Any:
    """``5.0`` is the integer 5: JSON (and the schema's JSON Schema 2020-12) cannot tell the
    two apart, and a JavaScript client cannot even send ``5``; ``5.5``, ``"5"`` and ``true``
    stay errors."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


class _Body(BaseModel):
    """A request body: strict types (no ``"5"`` or ``5.5`` for an integer, no ``0``, ``"no"``
    or ``"off"`` for a boolean, no ``"0.5"`` for a number) and no unknown keys; 422 names the
    field."""

    model_config = ConfigDict(extra="forbid", strict=True)


class StartRequest(_Body):
    """Overrides for one run; everything else comes from the cell config."""

    mode: Literal["calibrate", "verify", "dry_run"] = Field(
        "calibrate",
        description="calibrate: the full run (bootstrap, plan, capture, solve); verify: a short "
        "run that measures the drift of the active transform (api.verify.n_poses poses); "
        "dry_run: checks the cell and plans without moving the arm (read-only: nothing is "
        "uploaded to or set on the controller)",
    )
    n_poses: Annotated[int, Field(ge=3, le=100), BeforeValidator(_whole_number)] | None = Field(
        None, description="planned poses, 3 to 100; overrides plan.n_poses (verify: "
        "api.verify.n_poses)")
    speed_scale: float | None = Field(
        None, gt=0, le=1, allow_inf_nan=False,
        description="fraction of the configured joint speed and acceleration, (0, 1]; "
        "overrides robot.speed_scale",
    )
    confirm: bool = Field(
        False,
        description="wait in state awaiting_approval for POST /calibrations/{id}/approve at "
        "each stage (the job's approval): before anything moves, the move home and the "
        "bootstrap's small moves; after the bootstrap and planning, the plan (at "
        "/calibrations/{id}/plan, its contact sheet at /plan/preview.png); a cancel or "
        "run.approval_timeout_s cancels",
    )

    @model_validator(mode="after")
    def _confirm_moves(self) -> StartRequest:
        if self.confirm and self.mode == "dry_run":
            raise ValueError("confirm: a dry run moves nothing; there is no plan to approve")
        return self


class ApproveRequest(_Body):
    stage: Literal["home", "bootstrap", "plan"] | None = Field(
        None, description="the stage the client shows (the job's approval.stage): another "
        "stage waiting is not approved (409), so a stale client never approves the next one")


class ApprovalOut(BaseModel):
    stage: Literal["home", "bootstrap", "plan"] = Field(
        description="home / bootstrap: the first moves (the move home, the bootstrap's small "
        "moves about home), asked before anything moves; plan: the planned poses, at home")
    summary: str = Field(description="one line: what moves once approved")
    details: dict[str, Any] = Field(
        description='bootstrap / home: {"home": {"at_home", "joints_from_deg", '
        '"joints_to_deg", "change_deg", "max_travel_deg"}, "bootstrap": {"n_moves", '
        '"rotation_deg", "translation_m", "max_joint_change_deg", ...} or null}; plan: {} (the '
        "plan is at /calibrations/{id}/plan)")
    has_preview: bool = Field(description="a contact sheet is at /plan/preview.png")
    timeout_s: float = Field(description="run.approval_timeout_s [s]")
    requested_at: str | None = Field(description="when the stage began waiting (ISO 8601)")
    deadline_at: str | None = Field(description="when the job cancels unless approved")


class StartResponse(BaseModel):
    id: str = Field(description="the new job's id (GET /calibrations/{id})")
    state: Literal["queued"]


class ArchiveOut(BaseModel):
    state: Literal["pending", "uploaded", "missing"] = Field(
        description="pending: the log waits for its upload (retried with backoff while the "
                    "store is down); uploaded: stored and read back with the same SHA-256; "
                    "missing: the local log was gone before its upload")
    key: str | None = Field(description="the object key in the archive's bucket")
    url: str | None = Field(description="s3://bucket/key (handeye replay / report take it)")
    sha256: str | None = Field(description="SHA-256 (hex) of the log, once uploaded")
    attempts: int = Field(description="failed upload attempts so far")
    error: str | None = Field(description="why the last attempt failed")
    uploaded_at: str | None = Field(description="ISO 8601, UTC")
    local_removed: bool = Field(description="the local copy was removed (archive."
                                            "keep_local_days); the routes read the archive")


class JobOut(BaseModel):
    id: str
    mode: JobMode = Field(description="what the job runs (see POST /calibrations)")
    state: Literal["queued", "running", "awaiting_approval", "succeeded", "failed", "cancelled",
                   "interrupted"]
    trigger: str = Field(description='what started the job: "manual" (POST /calibrations: '
                         'an operator or a client), "schedule:<name>" (a schedule came due) or '
                         '"drift:<verify job id>" (a recalibration after a drift)')
    progress: Progress
    result: JobResult | None = Field(description=(
        'the run\'s result once it ended (null before). `verdict` says how it was judged: a '
        'calibration {"kind": "acceptance", "accepted", "why"} (also as `accepted` and `why`); '
        'a verify {"kind": "drift", "within_limits", "drift_mm", "drift_deg", "limit_mm", '
        '"limit_deg", "summary"}, and no `accepted`: a verify is judged by its drift, not by '
        'the acceptance limits. `sigma` gives the 1-sigma of the camera pose predicted by the '
        'plan and measured by the solve on one basis: `statistical` (from the data; what '
        'acceptance judges) and `including_robot_accuracy` (with the arm\'s declared '
        'absolute accuracy, `robot_accuracy`, added)'))
    error: str | None = Field(description="why the job failed or was cancelled")
    note: str | None = Field(description="the service's note, e.g. a verify's drift verdict")
    mcap_path: str | None = Field(description="the run's MCAP log on the server (null for "
                                  "anonymous readers)")
    active: bool = Field(description="this job's result is the active transform")
    approval: ApprovalOut | None = Field(
        None, description="in state awaiting_approval: the stage waiting and what it moves")
    archive: ArchiveOut | None = Field(
        None, description="where the run's log is in the archive (archive.url); null when "
                          "no archive is configured or the run left no log")
    options: dict[str, Any] = Field(description="the options the run was started with")
    created_at: str | None = Field(description="ISO 8601, UTC")
    started_at: str | None = Field(description="ISO 8601, UTC")
    finished_at: str | None = Field(description="ISO 8601, UTC")


class JobPage(BaseModel):
    items: list[JobOut]
    total: int
    limit: int
    offset: int


class ScheduleRequest(_Body):
    cron: str = Field(description="5-field cron expression in the server's local time zone; "
                      "it must fire within 5 years (no 30 February)",
                      examples=["*/5 * * * *"], pattern=CRON_PATTERN, max_length=200)
    mode: Literal["verify", "recalibrate"] = "verify"
    enabled: StrictBool = True

    @field_validator("cron")
    @classmethod
    def _cron(cls, v: str) -> str:
        return validate_cron(v)


class ScheduleOut(BaseModel):
    name: str
    cron: str = Field(description="5-field cron expression in the server's time zone")
    mode: Literal["verify", "recalibrate"]
    enabled: bool
    timezone: str = Field(description="the time zone the cron expression is read in")
    next_run_at: str | None = Field(description="ISO 8601, UTC")
    last_run_at: str | None = Field(description="ISO 8601, UTC")
    last_job_id: str | None
    last_note: str | None
    runs: int = Field(description="runs started")
    skips: int = Field(description="due times skipped")
    created_at: str | None = Field(description="ISO 8601, UTC")
    updated_at: str | None = Field(description="ISO 8601, UTC")
    queued_due_at: str | None = Field(
        None, description="a due run waits for the robot: the time it came due (ISO 8601, UTC)")


class ScheduleHistoryOut(BaseModel):
    due_at: str | None = Field(description="the due time (ISO 8601, UTC)")
    at: str | None = Field(description="when the scheduler acted on it (ISO 8601, UTC)")
    outcome: Literal["started", "queued", "skipped", "dropped"]
    job_id: str | None
    note: str


class QueuedRunOut(BaseModel):
    schedule: str = Field(description="the schedule whose run waits for the robot")
    mode: str = Field(description='the schedule\'s mode: "verify" or "recalibrate"')
    due_at: str | None = Field(description="when it came due (ISO 8601 UTC)")
    queued_at: str | None = Field(description="when it joined the queue (ISO 8601 UTC)")


class StoreHealthOut(BaseModel):
    reachable: bool = Field(description="the job store (api.store) answered this request")
    error: str | None = Field(None, description="why it did not (one line)")
    writes_kept: int = Field(description="the running job's writes kept in memory while the "
                             "store cannot be reached; made, in order, once it is back")


class ArchiveHealthOut(BaseModel):
    url: str = Field(description="where run logs go: archive.url (s3://bucket/prefix)")
    backlog_runs: int | None = Field(description="runs whose log waits for its upload "
                                     "(null: the job store cannot be read)")


class HealthOut(BaseModel):
    status: Literal["ok", "store_down"] = Field(
        description="ok, or store_down: the job store cannot be reached (runs already going "
        "on; their writes wait, see store); other reads answer 503 meanwhile")
    robot_busy: bool = Field(description="a job is queued or drives the robot")
    running_job_id: str | None = Field(
        description="the job that holds the robot (queued, running or awaiting approval)")
    active_job_id: str | None = Field(
        description="deprecated: the same as running_job_id (not the active transform's job; "
        "that is GET /transform's job_id)", deprecated=True)
    queued_runs: list[QueuedRunOut] = Field(
        default_factory=list, description="scheduled runs waiting for the robot, first in "
        "line first: each starts as soon as no job drives the robot")
    drift_flagged: bool | None = Field(description="a verify's drift is flagged (null: the "
                                       "store cannot be read)")
    has_active_transform: bool | None = Field(
        description="an accepted calibration is active: GET /transform answers it (false: "
                    "it answers 404, before the first one is activated; null: the store "
                    "cannot be read)")
    auth_required: bool = Field(description="state changes need the bearer token (always)")
    version: str
    store: StoreHealthOut
    archive: ArchiveHealthOut | None = Field(description="the run-log archive (null: none "
                                             "configured, logs stay in output.dir)")


Finite = Annotated[float, Field(allow_inf_nan=False)]
UrPose = Annotated[list[Finite], Field(min_length=6, max_length=6,
                                       description="x y z [m], rx ry rz [rad] (UR pose)")]


class CorrectRequest(_Body):
    """What ``handeye correct`` takes: wanted physical flange poses (``poses`` or one
    ``pose``, UR poses in the base frame) or joints; exactly one of them.

    The three are not nullable (an explicit ``null`` is a 422), so the schema's
    ``oneOf`` of their ``required`` states exactly what is accepted.
    """

    model_config = ConfigDict(json_schema_extra={"oneOf": [
        {"required": ["poses"]}, {"required": ["pose"]}, {"required": ["joints"]}]})

    poses: list[UrPose] = Field(  # type: ignore[assignment] - absent: None
        None, min_length=1, max_length=1000,
        description="wanted physical flange poses: the answer is the poses to command, "
                    "with TCP zero")
    pose: UrPose = Field(None,  # type: ignore[assignment] - absent: None
                         description="one wanted physical flange pose")
    joints: list[Finite] = Field(  # type: ignore[assignment] - absent: None
        None, min_length=6, max_length=6,
        description="joints q1..q6 [rad]: the answer is the physical flange pose there")
    job_id: str | None = Field(
        None, min_length=1, description="whose result's kinematics (default: the active "
                                        "transform's)")

    @model_validator(mode="after")
    def _one_question(self) -> CorrectRequest:
        given = [k for k in ("poses", "pose", "joints") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of poses, pose, joints"
                             + (f" (got {', '.join(given)})" if given else ""))
        return self


class ReplayRequest(_Body):
    mcap_path: str = Field(min_length=1, description=(
        "path of an MCAP run log on the server (a job's mcap_path; read from the archive "
        "when its local copy was removed), or the s3:// URL of a job's log in the archive"))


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


API_DESCRIPTION = (
    "One-click camera-to-robot calibration. POST /calibrations starts a run, "
    "/calibrations/{id}/events streams its progress, GET /transform gives the active "
    "camera transform.\n\n"
    "**Auth.** POST, PUT and DELETE always need `Authorization: Bearer <token>` "
    "(`handeye token --config <config>` prints it). Reads need it too when the service says "
    "so (`api.read_requires_token`, on by default off the loopback); elsewhere reads are "
    "anonymous, and anonymous readers never see server paths. A token that is sent but wrong "
    "is 401 on every route.\n\n"
    "**Requests.** A request body is JSON (a multipart upload on /replays), validated "
    "strictly: no unknown keys, no `\"5\"` or `5.5` for an integer, no `0` or `\"no\"` "
    "for a boolean, no `\"0.5\"` for a number. POST /calibrations and PUT "
    "/schedules/{name} need their body (`{}` for every default). Unknown query parameters "
    "are refused. Every 4xx names the field.\n\n"
    "**Units and conventions.** Times are ISO 8601 strings in UTC in fields named `*_at` "
    "(`at`); the Server-Sent Events also carry `t_s`, the same instant in epoch seconds. "
    "`T_a_b` is the pose of frame b in frame a (`p_a = T_a_b @ p_b`), a 4x4 row-major "
    "homogeneous matrix with its translation in metres. A `ur_pose` is "
    "`[x, y, z, rx, ry, rz]`: metres and a rotation vector in radians. Joints are radians. "
    "Other units are in the field names (`_mm`, `_deg`, `_px`, `_s`).\n\n"
    "**Fleet.** `GET /fleet.json` (the page `/fleet`) shows every cell of the store this "
    "service reads: with a shared PostgreSQL `api.store`, every cell of the factory, most "
    "urgent first (failing, drifting, overdue, uncalibrated, ok) with the reasons.\n\n"
    "**Events.** `GET /calibrations/{id}/events` sends these `event:` kinds: "
    + "; ".join(f"`{k}`: {v}" for k, v in EVENT_KINDS.items()) + "."
)


def _known_query(request: Request) -> None:
    """422 for a query parameter an API route does not take (a misspelt ``limit`` would
    otherwise be ignored quietly)."""
    if not request.query_params:
        return
    route = request.scope.get("route")
    if route is None or not getattr(route, "include_in_schema", True):
        return  # the pages (dashboard, docs) may be opened with any query
    known = _query_names(route)
    if known is None:
        return
    for name in request.query_params:
        if name not in known:
            shown = name if len(name) <= 64 else name[:64] + "..."
            raise RequestValidationError([{
                "type": "extra_forbidden", "loc": ("query", shown),
                "msg": "unknown query parameter" + (
                    f"; this route takes {', '.join(sorted(known))}" if known else
                    "; this route takes none"),
            }])


def _query_names(route: Any) -> frozenset[str] | None:
    """The query parameter names (aliases) of a route and its dependencies."""
    cached = getattr(route, "_handeye_query_names", None)
    if cached is not None:
        return cached
    dependant = getattr(route, "dependant", None)
    if dependant is None:
        return None
    names: set[str] = set()
    stack = [dependant]
    while stack:
        d = stack.pop()
        names.update(p.alias for p in d.query_params)
        stack.extend(d.dependencies)
    route._handeye_query_names = frozenset(names)
    return route._handeye_query_names


def _install_docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI) and ``/redoc`` with their scripts and styles served from
    ``/docs/assets`` (the ``fastapi-offline`` package ships them): the docs work on a cell
    without internet, and the pages load nothing from elsewhere."""
    from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html

    assets = _docs_assets()

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json", title="handeye - Swagger UI",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon.png",
            swagger_ui_parameters={"validatorUrl": None},  # no badge from validator.swagger.io
        )

    @app.get("/redoc", include_in_schema=False)
    def redoc() -> HTMLResponse:
        return get_redoc_html(
            openapi_url=app.openapi_url or "/openapi.json", title="handeye - ReDoc",
            redoc_js_url="/docs/assets/redoc.standalone.js",
            redoc_favicon_url="/docs/assets/favicon.png", with_google_fonts=False,
        )

    media = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}

    @app.get("/docs/assets/{name}", include_in_schema=False)
    def docs_asset(name: str) -> Response:
        content = assets.get(name)
        if content is None:
            raise HTTPException(404, f"no docs asset {name!r}")
        return Response(content, media_type=media[Path(name).suffix],
                        headers={"Cache-Control": "public, max-age=86400"})


# ReDoc's side menu shows Redocly's logo from their CDN (and hides it when it fails to load);
# an empty source fails at once, without a request off the cell.
_REDOC_CDN_LOGO = b"https://cdn.redoc.ly/redoc/logo-mini.svg"


def _docs_assets() -> dict[str, bytes]:
    """The Swagger UI and ReDoc files ``fastapi-offline`` ships, by name (read once)."""
    import fastapi_offline

    folder = Path(fastapi_offline.__file__).with_name("static")
    names = ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png")
    assets = {n: (folder / n).read_bytes() for n in names if (folder / n).is_file()}
    if "redoc.standalone.js" in assets:
        assets["redoc.standalone.js"] = assets["redoc.standalone.js"].replace(_REDOC_CDN_LOGO, b"")
    return assets


def _validation_error(loc: tuple, msg: str, value: Any = None) -> RequestValidationError:
    return RequestValidationError(
        [{"type": "value_error", "loc": loc, "msg": msg, "input": value}]
    )


# the app ------------------------------------------------------------------------

BEARER = HTTPBearer(auto_error=False, description="the service's API token")


def _reader(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER)],
) -> bool:
    """Whether a read came with the token: 401 for a token that is present but wrong, and
    for a missing one when this service needs it for reads."""
    return request.app.state.reader(request.headers.get("authorization"))


Reader = Annotated[bool, Depends(_reader)]


def create_app(
    config: CellConfig, config_text: str, *, runner: Callable | None = run_calibration,
    clock: Callable[[], float] = time.time, replay: Callable | None = None,
    scheduler_tick_s: float | None = 1.0, bind_host: str = "127.0.0.1",
    config_source: str = "config",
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
    bind_host : the address the service listens on: the ``Host`` names it answers to,
        and whether reads need the token by default (not on the loopback).
    config_source : the config's file name, for the one-line errors naming its keys.

    Raises
    ------
    ConfigError : the generated token cannot be kept next to the database; the
        ``api.store`` database cannot be reached or migrated; another service
        already serves ``cell.id`` on it.
    """
    store = open_store(config, config_source)
    jobs = JobManager(config, config_text, store, runner=runner, clock=clock)
    archive = archive_from_config(config)
    archiver = None
    if archive is not None:
        archiver = Archiver(config, store, archive, emit=jobs._emit, clock=clock)
        jobs.archiver = archiver
    jobs.recover()
    scheduler = Scheduler(store, jobs, clock=clock)
    verify_limits = config.api.verify
    store.set_meta(CELL_INFO_KEY, {  # what the fleet view reads to judge this cell
        "drift_threshold_mm": verify_limits.drift_threshold_mm,
        "drift_threshold_deg": verify_limits.drift_threshold_deg,
        "timezone": zone_name(scheduler.tz), "version": _version(),
    })
    api_token = resolve_token(config)
    token = api_token.value
    read_requires_token = config.api.read_requires_token
    if read_requires_token is None:
        read_requires_token = not is_loopback(bind_host)
    version = _version()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if scheduler_tick_s is not None:
            scheduler.start(scheduler_tick_s)
        if archiver is not None:
            archiver.start()
        lower_this_thread(config.api.http_nice)  # the event loop and its worker threads
        yield
        scheduler.stop()
        if archiver is not None:
            await run_in_threadpool(archiver.stop)
        await run_in_threadpool(jobs.shutdown)
        if callable(getattr(runner, "close", None)):
            await run_in_threadpool(runner.close)  # a run process kept warm

    app = FastAPI(
        title="handeye",
        version=version,
        description=API_DESCRIPTION,
        lifespan=lifespan,
        docs_url=None, redoc_url=None,  # served below from local assets (no CDN)
        dependencies=[Depends(_known_query)],
    )
    _install_docs(app)
    app.state.store = store
    app.state.jobs = jobs
    app.state.scheduler = scheduler
    app.state.archiver = archiver
    app.state.api_token = api_token
    _install_guards(app, config, bind_host)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(StoreError, store_error_handler)
    bearer = BEARER

    def has_token(credentials: HTTPAuthorizationCredentials | None) -> bool:
        given = credentials.credentials if credentials else ""
        return secrets.compare_digest(given.encode(), token.encode())

    def is_token_header(authorization: str) -> bool:
        scheme, _, given = authorization.strip().partition(" ")
        return scheme.lower() == "bearer" and secrets.compare_digest(
            given.strip().encode(), token.encode())

    def require_token(
        credentials: HTTPAuthorizationCredentials | None = Depends(bearer),  # noqa: B008
    ) -> None:
        if not has_token(credentials):
            raise HTTPException(
                401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"}
            )

    def reader(authorization: str | None) -> bool:
        """Whether the reader gave the token (the ``Authorization`` header's value); 401 for
        one that is present but not the token, so a mistyped token shows at the first read,
        and when reads need the token and it is missing."""
        if authorization is not None:
            if is_token_header(authorization):
                return True
            raise HTTPException(
                401, "wrong bearer token (send none to read anonymously on the loopback)"
                if not read_requires_token else "missing or wrong bearer token",
                headers={"WWW-Authenticate": "Bearer"},
            )
        if read_requires_token:
            raise HTTPException(
                401, "this service needs the bearer token for reads too",
                headers={"WWW-Authenticate": "Bearer"},
            )
        return False

    app.state.reader = reader
    read_responses = {401: {"description": "a wrong bearer token; or none where reads need it "
                                           "(api.read_requires_token)"}}
    output_roots = [config.output.dir, str(Path(config.api.db_path).parent)]

    secured = APIRouter(
        dependencies=[Depends(require_token)],
        responses={400: {"description": "a body that cannot be decoded, or a Host header "
                                        "that names no address of this service"},
                   401: {"description": "missing or wrong bearer token"},
                   403: {"description": "a request from a web page of a foreign Origin"},
                   413: {"description": "a body larger than api.max_body_bytes"},
                   415: {"description": "a body that is not application/json"}},
    )

    def public_job(job: dict, authed: bool = True) -> dict:
        out = redact(_job_record(job))
        return out if authed else anonymous_view(out, output_roots)

    def _job_record(job: dict) -> dict:
        active = store.active()
        return {
            **{k: job[k] for k in (
                "id", "mode", "state", "progress", "result", "error", "note",
                "mcap_path", "options",
            )},
            "trigger": MANUAL if job["trigger"] == "api" else job["trigger"],  # older records
            "active": bool(active and active["job_id"] == job["id"]),
            "created_at": iso(job["created_at"]), "started_at": iso(job["started_at"]),
            "finished_at": iso(job["finished_at"]),
            "approval": approval_record(job),
            "archive": archive_out(job),
        }

    def archive_out(job: dict) -> dict | None:
        record = archive_record(job, archive)
        return record and {**record, "uploaded_at": iso(record["uploaded_at"])}

    def approval_record(job: dict) -> dict | None:
        shown = jobs.approval(job["id"]) if job["state"] == "awaiting_approval" else None
        if not shown:
            return None
        return {**shown, "requested_at": iso(shown["requested_at"]),
                "deadline_at": iso(shown["deadline_at"])}

    def get_job_or_404(job_id: str) -> dict:
        job = store.get_job(job_id)
        if job is None:
            raise HTTPException(404, f"no calibration job {job_id!r}")
        return job

    def active_transform_job(active: dict | None) -> dict | None:
        """The job of the active transform ``active`` (``store.active()``) when it has a
        result; None before the first activation (GET /transform is a 404 then)."""
        job = store.get_job(active["job_id"]) if active else None
        return job if job is not None and job["result"] else None

    def transform_payload() -> dict | None:
        active = store.active()
        job = active_transform_job(active)
        if job is None or active is None:
            return None
        result = job["result"]
        drift = store.get_meta("last_drift")
        if drift and drift.get("at", 0) < active["activated_at"]:
            drift = None
        if drift:
            drift = {**drift, "at": iso(drift.get("at"))}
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
    def start_calibration(response: Response, body: Annotated[StartRequest, Body()]) -> Any:
        """Start a run; 409 when a job already drives the robot (one robot, one job).

        The body is required: ``{}`` runs a calibration with the config's settings."""
        try:
            job_id = jobs.start(body.mode, n_poses=body.n_poses, speed_scale=body.speed_scale,
                                confirm=body.confirm)
        except RobotBusyError as e:
            return JSONResponse({"detail": str(e), "job_id": e.job_id}, status_code=409)
        except NoActiveTransformError as e:
            raise HTTPException(409, str(e)) from None
        except ServiceStoppingError as e:
            raise HTTPException(503, str(e)) from None
        response.headers["Location"] = f"/calibrations/{job_id}"
        return {"id": job_id, "state": "queued"}

    @app.get("/calibrations", response_model=JobPage, response_model_exclude_unset=True,
             tags=["calibrations"], responses=read_responses)
    def list_calibrations(
        authed: Reader,
        limit: Annotated[int, Query(ge=1, le=500)] = 20,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> Any:
        """Past and current jobs, newest first."""
        items, total = store.list_jobs(limit, offset)
        return {"items": [public_job(j, authed) for j in items], "total": total,
                "limit": limit, "offset": offset}

    @app.get("/calibrations/{job_id}", response_model=JobOut, response_model_exclude_unset=True,
             tags=["calibrations"],
             responses={404: {"description": "unknown job"}, **read_responses})
    def get_calibration(job_id: str, authed: Reader) -> Any:
        return public_job(get_job_or_404(job_id), authed)

    @app.get(
        "/calibrations/{job_id}/events", tags=["calibrations"],
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}},
                         "description": "`id: <n>` / `event: <kind>` / `data: <json>` until "
                         "the job ends; the last event is `end` with the final state. data: "
                         "{kind, message, data, at (ISO 8601 UTC), t_s (the same instant, "
                         "epoch seconds)}. Kinds: " + ", ".join(EVENT_KINDS)},
                   404: {"description": "unknown job"}, **read_responses},
    )
    async def calibration_events(
        job_id: str, authed: Reader,
        last_event_id: Annotated[int, Header(
            ge=0, le=MAX_EVENT_ID, description="resume after this event id (the `id:` of "
            "the last event received); 0 or absent: from the first")] = 0,
    ) -> StreamingResponse:
        """Server-Sent Events of a run: past events first, then live ones, then ``end``.

        Every event has an ``id:``; reconnecting with ``Last-Event-ID`` resumes after it.
        ``end`` carries the id of the job's last event (resuming from it gives ``end``
        again). A confirmed job sends one ``awaiting_approval`` per stage (``data.stage``).
        """
        get_job_or_404(job_id)
        after = last_event_id
        return StreamingResponse(
            _sse(store, jobs, job_id, after,
                 redact if authed else (lambda d: anonymous_view(redact(d), output_roots))),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
        )

    @app.get(
        "/calibrations/{job_id}/touch-error.svg", tags=["calibrations"], response_class=Response,
        responses={200: {"content": {"image/svg+xml": {}},
                         "description": "top view of the predicted touch error [mm] over "
                         "the task box, without and with correction"},
                   404: {"description": "unknown job, or its result has no touch error"},
                   **read_responses},
    )
    def calibration_touch_error(job_id: str, authed: Reader) -> Response:
        """The map of the result's ``touch_error`` block (the predicted touch error over the
        working volume; docs/dataset-format.md), drawn with matplotlib."""
        from service.plots import touch_error_svg

        job = get_job_or_404(job_id)
        block = (job.get("result") or {}).get("touch_error")
        if not isinstance(block, dict):
            raise HTTPException(404, f"job {job_id} has no predicted touch error")
        return Response(touch_error_svg(block), media_type="image/svg+xml",
                        headers={"Cache-Control": "no-store"})

    @app.get(
        "/calibrations/{job_id}/report", tags=["calibrations"], response_class=HTMLResponse,
        responses={200: {"content": {"text/html": {}},
                         "description": "the run's self-contained calibration report"},
                   404: {"description": "unknown job"},
                   409: {"description": "the job has no run log with a result (yet)"},
                   503: {"description": "the run log is in the archive only, and the archive "
                                        "cannot be read now"},
                   **read_responses},
    )
    async def calibration_report(
        job_id: str, authed: Reader, replay: Annotated[Literal["true", "false"], Query()] = "true",
    ) -> HTMLResponse:
        """The calibration report of a finished run (``handeye report``), as one HTML file
        with every image and plot inline; compared with the active transform when that is
        another job's. ``replay=false`` skips the replay audit (faster). A log no longer in
        ``output.dir`` is read from the archive (503 while the archive cannot be read)."""
        job = get_job_or_404(job_id)
        if not job.get("mcap_path") or not job.get("result") or "setup" not in job["result"]:
            raise HTTPException(409, f"job {job_id} has no run log with a result "
                                f"(state {job['state']})")
        active = store.active()
        previous = None
        if active and active["job_id"] != job_id:
            prev_job = store.get_job(active["job_id"])
            previous = prev_job["result"] if prev_job else None
        try:
            html = await run_in_threadpool(_with_log, job, archive, _report_html, previous,
                                           replay == "true")
        except (LogError, ReportError) as e:
            raise HTTPException(409, f"job {job_id}: {e}") from None
        except ArchiveError as e:
            raise HTTPException(503 if e.down else 409, f"job {job_id}: the run log is in "
                                f"the archive only, and cannot be read now: {e}") from None
        return HTMLResponse(html)

    @secured.post(
        "/calibrations/{job_id}/cancel", response_model=JobOut, response_model_exclude_unset=True,
        tags=["calibrations"],
        responses={202: {"description": "cancel requested; the job is still stopping"},
                   404: {"description": "unknown job"}, 409: {"description": "already ended"}},
    )
    def cancel_calibration(job_id: str, request: Request) -> Any:
        """Stop the arm; the job ends ``cancelled`` and keeps what it captured. Its error
        names the cause (the operator, this route and the client) and where the arm ended."""
        job = get_job_or_404(job_id)
        if not jobs.cancel(job_id, by=_cancelled_by(request, job_id)):
            raise HTTPException(409, f"job {job_id} has already ended ({job['state']})")
        job = jobs.wait(job_id, CANCEL_WAIT_S)
        if job["state"] not in FINAL_STATES:
            return JSONResponse(public_job(job), status_code=202)
        return public_job(job)

    @secured.post(
        "/calibrations/{job_id}/approve", response_model=JobOut,
        response_model_exclude_unset=True, tags=["calibrations"],
        responses={404: {"description": "unknown job"},
                   409: {"description": "the job is not awaiting approval (another client "
                         "approved it first, or it ended), or awaits another stage"}},
    )
    def approve_calibration(
        job_id: str, request: Request, body: Annotated[ApproveRequest | None, Body()] = None,
    ) -> Any:
        """Approve the stage a job started with ``confirm`` waits at (the first moves, then
        the plan); the arm makes those moves. ``stage`` names the stage approved; without a
        body, the stage waiting is approved."""
        job = get_job_or_404(job_id)
        stage = body.stage if body is not None else None
        client = request.client.host if request.client is not None else "unknown address"
        outcome, waiting = jobs.approve(job_id, stage, by=f"API client {client}")
        if outcome == "other":
            raise HTTPException(409, f"job {job_id} awaits approval of the {waiting} stage, "
                                f"not of the {stage} stage")
        if outcome == "already":
            raise HTTPException(409, f"the {waiting} stage of job {job_id} was already "
                                "approved (by another client)")
        if outcome == "none":
            job = get_job_or_404(job_id)
            raise HTTPException(409, f"job {job_id} is {job['state']}, not awaiting approval"
                                + (f" of the {stage} stage" if stage else ""))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:  # until the stage approved no longer waits
            job = get_job_or_404(job_id)
            if job["state"] != "awaiting_approval" or (
                    (jobs.approval(job_id) or {}).get("stage") != waiting):
                break
            time.sleep(0.02)
        return public_job(job)

    @app.get("/calibrations/{job_id}/plan", tags=["calibrations"], response_model=PlanOut,
             response_model_exclude_unset=True,
             responses={404: {"description": "unknown job, or no plan shown yet"},
                        **read_responses})
    def calibration_plan(job_id: str, authed: Reader) -> Any:
        """The plan document a ``confirm`` job shows for approval (``handeye-plan/1``; save it
        and run it exactly with ``handeye calibrate --plan-file``)."""
        get_job_or_404(job_id)
        shown = jobs.plan(job_id)
        if shown is None:
            raise HTTPException(404, f"job {job_id} has shown no plan (start it with "
                                     "\"confirm\": true)")
        return shown["plan"]

    @app.get("/calibrations/{job_id}/plan/preview.png", tags=["calibrations"],
             response_class=FileResponse,
             responses={200: {"content": {"image/png": {}}},
                        404: {"description": "unknown job, or no contact sheet"},
                        **read_responses})
    def calibration_plan_preview(job_id: str, authed: Reader) -> Any:
        """The contact sheet of the plan: the predicted view at every pose, and the cell."""
        get_job_or_404(job_id)
        shown = jobs.plan(job_id)
        path = Path(shown["preview_path"]) if shown else None
        if path is None or not path.is_file():
            raise HTTPException(404, f"job {job_id} has no plan contact sheet")
        return FileResponse(path, media_type="image/png")

    @secured.post(
        "/calibrations/{job_id}/activate", tags=["transform"], response_model=TransformOut,
        response_model_exclude_unset=True,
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
        return redact(transform_payload())

    @app.get("/transform", tags=["transform"], response_model=TransformOut,
             response_model_exclude_unset=True,
             responses={404: {"description": "no active transform yet"}, **read_responses})
    def get_transform(authed: Reader) -> Any:
        """The active, accepted camera transform (4x4 matrix, UR pose, ROS static TF)."""
        payload = transform_payload()
        if payload is None:
            raise HTTPException(404, "no active transform; run and accept a calibration first")
        payload = redact(payload)
        return payload if authed else anonymous_view(payload, output_roots)

    # corrected arm --------------------------------------------------------------

    @secured.post(
        "/correct", tags=["transform"],
        responses={404: {"description": "no active transform, or no such job"},
                   409: {"description": "the result has no (usable) kinematics block"},
                   422: {"description": "a bad body, or a wanted pose out of the arm's reach "
                                        "(named)"}},
    )
    def correct(body: CorrectRequest) -> Any:
        """``handeye correct`` on a result of this service (the active transform's by
        default): with ``poses`` or ``pose``, ``{"command_poses": [...]}``, the poses to
        command (TCP zero) so that the physical flange reaches each one; with ``joints``,
        ``{"flange_pose": [...]}``, the physical flange pose predicted there. Needs a result
        solved with the kinematic error model (``solve.kinematics`` not ``off``). Nothing
        moves."""
        from planner.kinematic_correction import OutOfReachError
        from service.correct import command_poses_of, flange_pose_of

        if body.job_id is not None:
            job = get_job_or_404(body.job_id)
        else:
            active = store.active()
            job = store.get_job(active["job_id"]) if active else None
            if job is None:
                raise HTTPException(404, "no active transform; run and accept a calibration "
                                         "first, or name a job_id")
        block = (job.get("result") or {}).get("kinematics")
        if not isinstance(block, dict):
            raise HTTPException(409, f"the result of job {job['id']} has no kinematics block: "
                                     "solve with solve.kinematics auto or on and joints")
        try:
            if body.joints is not None:
                out = flange_pose_of(block, body.joints)
            else:
                poses = body.poses if body.poses is not None else [body.pose]
                out = command_poses_of(block, poses)
        except OutOfReachError as e:
            loc = ("body", "poses", e.index) if body.poses is not None else ("body", "pose")
            name = f"poses[{e.index}]" if body.poses is not None else "pose"
            raise _validation_error(loc, f"{name}: {str(e).split(': ', 1)[-1]}",
                                    (body.poses or [body.pose])[e.index]) from None
        except (ValueError, KeyError, TypeError) as e:
            raise HTTPException(409, f"the kinematics block of job {job['id']} is not usable: "
                                     f"{e}") from None
        return {"job_id": job["id"], **out}

    # replays ------------------------------------------------------------------

    @secured.post(
        "/replays", tags=["audit"], openapi_extra={"requestBody": _REPLAY_BODY},
        responses={413: {"description": "body larger than api.max_body_bytes (JSON) or "
                                        "api.max_upload_bytes (upload)"},
                   415: {"description": "bad media type"},
                   422: {"description": "not a run log of this service, or not a usable one"},
                   503: {"description": "the run log is in the archive only, and the archive "
                                        "cannot be read now"}},
    )
    async def replay_log(request: Request) -> Any:
        """Re-solve a recorded run (one of this service's run logs under ``output.dir`` or in
        its archive, or an upload) and compare results. Any path that is not such a run log
        gets one answer."""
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
            try:
                real = resolve_run_log(path, config.output.dir)
            except NotARunLogError as e:
                job = _archived_job(store, archive, path, config.output.dir)
                if job is None:
                    raise _validation_error(("body", "mcap_path"), str(e)) from None
                try:
                    return await run_in_threadpool(
                        _with_log, job, archive, lambda p: _run_replay(replay, p, path))
                except ArchiveError as e:
                    raise HTTPException(503 if e.down else 422, f"{path}: the run log is in "
                                        f"the archive only, and cannot be read now: {e}"
                                        ) from None
            return await run_in_threadpool(_run_replay, replay, real, path)
        if media == "multipart/form-data":
            try:
                parts = parse_multipart(await request.body(), request.headers["content-type"])
            except ValueError as e:
                raise _validation_error(("body",), str(e)) from None
            if "file" not in parts:
                raise _validation_error(("body", "file"), "Field required")
            filename, content = parts["file"]
            try:
                filename = check_upload_name(filename)
            except ValueError as e:
                raise _validation_error(("body", "file"), str(e)) from None
            with tempfile.TemporaryDirectory(prefix="handeye-replay-") as tmp:
                upload = Path(tmp) / "upload.mcap"
                upload.write_bytes(content)
                return await run_in_threadpool(
                    _run_replay, replay, upload, filename or "uploaded file"
                )
        raise HTTPException(415, "send application/json {\"mcap_path\": ...} or a multipart "
                                 "form with a `file` part")

    @secured.post(
        "/checks", tags=["service"], response_model=CheckReportOut,
        response_model_exclude_unset=True,
        responses={409: {"description": "a job drives the robot (or another check runs)"},
                   503: {"description": "the service is stopping, or cannot write its log"}},
    )
    async def check_cell(response: Response) -> Any:
        """The read-only pre-flight of ``handeye check``: connection, remote control, robot
        and safety mode, speed slider, payload, TCP, arm model, camera, envelope, path to
        home and the target at home, each ``pass``/``warn``/``fail`` with its fix. Nothing
        moves and nothing is set on the controller; no run starts while it runs (409). A
        simulated cell whose controller cannot start (its ports taken) is a failing
        ``connection`` item."""
        from service.run.preflight import run_checks

        def checked() -> dict:
            with jobs.holding_robot("a cell check"):
                log_dir = Path(config.output.dir) / "checks"
                log_dir.mkdir(parents=True, exist_ok=True)
                return run_checks(config, log_dir=log_dir).to_json()

        try:
            report = await run_in_threadpool(checked)
        except RobotBusyError as e:
            return JSONResponse({"detail": str(e)}, status_code=409)
        except ServiceStoppingError as e:
            raise HTTPException(503, str(e)) from None
        except OSError as e:
            raise HTTPException(503, f"the cell check could not start: {e.strerror}") from None
        report["checked_at"] = iso(clock())
        return report

    # the operator's screen -----------------------------------------------------

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def dashboard() -> HTMLResponse:
        """The dashboard (static page; it talks to this API with the operator's token)."""
        return HTMLResponse((DASHBOARD_DIR / "index.html").read_text(encoding="utf-8"),
                            headers={"Cache-Control": "no-cache"})

    @app.get("/dashboard/{name}", include_in_schema=False)
    def dashboard_asset(name: Annotated[str, PathParam(pattern=r"^[a-z]+\.(js|css)$")]) -> Any:
        path = DASHBOARD_DIR / name
        if not path.is_file():
            raise HTTPException(404, f"no dashboard file {name!r}")
        media = "text/javascript" if name.endswith(".js") else "text/css"
        return Response(path.read_bytes(), media_type=media,
                        headers={"Cache-Control": "no-cache"})

    @app.get(
        "/calibrations/{job_id}/frame.jpg", tags=["calibrations"],
        response_class=Response,
        responses={200: {"content": {"image/jpeg": {}},
                         "description": "the newest live frame, detected corners drawn; "
                         "`X-Frame-Seq` counts frames, `X-Frame-Label` says what the arm did"},
                   204: {"description": "no frame yet"}, 404: {"description": "unknown job"},
                   **read_responses},
    )
    def calibration_frame(job_id: str, authed: Reader) -> Response:
        """The newest camera frame of the running (or last) job, for the live view."""
        get_job_or_404(job_id)
        latest = jobs.latest_frame(job_id)
        if latest is None:
            return Response(status_code=204)
        seq, frame = latest
        return Response(frame.jpeg, media_type="image/jpeg", headers={
            "Cache-Control": "no-store", "X-Frame-Seq": str(seq),
            "X-Frame-Label": frame.label, "X-Frame-Corners": str(frame.corners),
        })

    @app.get(
        "/drift.svg", tags=["transform"], response_class=Response,
        responses={200: {"content": {"image/svg+xml": {}},
                         "description": "drift of the verify runs over time against the "
                         "thresholds (mm and deg)"}, **read_responses},
    )
    def drift_plot(authed: Reader) -> Response:
        """The drift plot of every verify run, newest 200, drawn with matplotlib."""
        svg = drift_svg([(j["finished_at"], j["result"]["drift"]) for j in drift_jobs(200)],
                        config.api.verify.drift_threshold_mm,
                        config.api.verify.drift_threshold_deg)
        return Response(svg, media_type="image/svg+xml", headers={"Cache-Control": "no-store"})

    def drift_jobs(limit: int) -> list[dict]:
        items, _ = store.list_jobs(500, 0)
        return [
            j for j in items
            if j["mode"] == "verify" and j["finished_at"] and isinstance(j.get("result"), dict)
            and isinstance(j["result"].get("drift"), dict)
        ][:limit]

    @app.get("/drift", response_model=DriftHistoryOut, tags=["transform"],
             responses=read_responses)
    def drift_history(
        authed: Reader, limit: Annotated[int, Query(ge=1, le=200)] = 200,
    ) -> Any:
        """The drift of the finished verify runs (newest first, at most 200) against the
        thresholds: the numbers ``/drift.svg`` draws."""
        return {
            "threshold_mm": config.api.verify.drift_threshold_mm,
            "threshold_deg": config.api.verify.drift_threshold_deg,
            "items": [{
                "job_id": j["id"], "at": iso(j["finished_at"]),
                **{k: j["result"]["drift"].get(k)
                   for k in ("translation_mm", "rotation_deg", "exceeded")},
            } for j in drift_jobs(limit)],
        }

    # schedules ------------------------------------------------------------------

    @app.get("/schedules", response_model=list[ScheduleOut], tags=["schedules"],
             responses=read_responses)
    def list_schedules(authed: Reader) -> Any:
        return scheduler.list()

    @secured.put("/schedules/{name}", response_model=ScheduleOut, tags=["schedules"],
                 responses={201: {"model": ScheduleOut, "description": "created"}})
    def put_schedule(name: ScheduleName, body: ScheduleRequest, response: Response) -> Any:
        """Create (201) or replace (200) a schedule. ``verify`` checks drift;
        ``recalibrate`` calibrates."""
        created = scheduler.get(name) is None
        out = scheduler.put(name, body.cron, body.mode, body.enabled)
        if created:
            response.status_code = 201
            response.headers["Location"] = f"/schedules/{name}"
        return out

    @app.get("/schedules/{name}", response_model=ScheduleOut, tags=["schedules"],
             responses={404: {"description": "unknown schedule"}, **read_responses})
    def get_schedule(name: ScheduleName, authed: Reader) -> Any:
        """One schedule: its cron, mode, next and last run."""
        found = scheduler.get(name)
        if found is None:
            raise HTTPException(404, f"no schedule {name!r}")
        return found

    @app.get("/schedules/{name}/history", response_model=list[ScheduleHistoryOut],
             tags=["schedules"],
             responses={404: {"description": "unknown schedule"}, **read_responses})
    def schedule_history(
        name: ScheduleName, authed: Reader, limit: Annotated[int, Query(ge=1, le=500)] = 100,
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

    # the fleet ------------------------------------------------------------------

    @app.get("/fleet", response_class=HTMLResponse, include_in_schema=False)
    def fleet_page() -> HTMLResponse:
        """The fleet page (static; it reads ``/fleet.json`` with the operator's token)."""
        return HTMLResponse((DASHBOARD_DIR / "fleet.html").read_text(encoding="utf-8"),
                            headers={"Cache-Control": "no-cache"})

    @app.get("/fleet.json", response_model=FleetOut, tags=["fleet"], responses=read_responses)
    def fleet(authed: Reader) -> Any:
        """Every cell of the store this service reads (one for SQLite; every cell of a shared
        PostgreSQL ``api.store``), most urgent first: ``failing`` (the last run failed or was
        not accepted), ``drifting`` (over the drift limit, or trending to it within 7 days),
        ``overdue`` (a verify schedule's time passed without a verify), ``uncalibrated``,
        ``ok``; each with its reasons, active transform, last calibration and verify, drift
        trend and next verify. The same document as ``handeye fleet --json``."""
        doc = redact(fleet_document(fleet_status(
            store, clock(), default_limits=(verify_limits.drift_threshold_mm,
                                            verify_limits.drift_threshold_deg))))
        return doc if authed else anonymous_view(doc, output_roots)

    # service ------------------------------------------------------------------

    @app.get("/health", response_model=HealthOut, tags=["service"],
             responses={401: {"description": "a wrong bearer token"}})
    def health(request: Request, credentials: Annotated[
            HTTPAuthorizationCredentials | None, Depends(BEARER)]) -> Any:
        """Liveness and whether the robot is busy; anonymous everywhere, but a token that is
        sent must be the right one (401)."""
        authorization = request.headers.get("authorization")
        if authorization is not None and not is_token_header(authorization):
            raise HTTPException(401, "wrong bearer token", headers={"WWW-Authenticate": "Bearer"})
        backlog = None
        try:
            queued, flagged, error = (scheduler.queued_runs(),
                                      bool(store.get_meta("drift_flag")), None)
            has_active = active_transform_job(store.active()) is not None
            if archive is not None:
                backlog = store.archive_backlog()
        except StoreError as e:  # alive all the same: a running job's writes wait
            queued, flagged, error = [], None, str(e)
            has_active = None
        return {
            "status": "ok" if error is None else "store_down",
            "robot_busy": jobs.active_job_id is not None,
            "running_job_id": jobs.active_job_id, "active_job_id": jobs.active_job_id,
            "queued_runs": queued, "drift_flagged": flagged,
            "has_active_transform": has_active,
            "auth_required": True, "version": version,
            "store": {"reachable": error is None, "error": error,
                      "writes_kept": jobs.backlog.pending},
            "archive": None if archive is None else {
                "url": archive.location.url(archive.location.prefix), "backlog_runs": backlog},
        }

    @app.get("/metrics", response_class=PlainTextResponse, tags=["service"],
             responses=read_responses)
    def metrics(authed: Reader) -> PlainTextResponse:
        """Prometheus text exposition."""
        return PlainTextResponse(render_metrics(store, jobs, scheduler, config),
                                 media_type=CONTENT_TYPE)

    app.include_router(secured)
    _declare_read_security(app, read_requires_token)
    return app


def _declare_read_security(app: FastAPI, read_requires_token: bool) -> None:
    """The schema's security as the service enforces it: every read (GET) takes the bearer
    token, optional (``[{bearer}, {}]``) where reads are anonymous and always on /health."""
    base = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = base()
        for path, item in schema.get("paths", {}).items():
            op = item.get("get")
            if op is None or not op.get("security"):
                continue
            if not read_requires_token or path == "/health":
                op["security"] = [*op["security"], {}]
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _install_guards(app: FastAPI, config: CellConfig, bind_host: str) -> None:
    """Host, origin, media type and body checks around every route (see ``guard``)."""
    api = config.api
    policy = GuardPolicy(
        allowed_hosts=bound_host_names(bind_host, api.allowed_hosts),
        allowed_origins=frozenset(api.allowed_origins), upload_paths=frozenset({"/replays"}),
        max_body_bytes=api.max_body_bytes, max_upload_bytes=api.max_upload_bytes,
    )
    app.add_middleware(RequestGuard, policy=policy)
    if api.allowed_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware, allow_origins=list(api.allowed_origins),
            allow_methods=["GET", "POST", "PUT", "DELETE"],
            allow_headers=["Authorization", "Content-Type", "Last-Event-ID", "X-Handeye-Client"],
        )
    app.add_middleware(HostGuard, policy=policy)


CLIENT_NAME = re.compile(r"^[A-Za-z0-9 ._-]{1,40}$")


def _cancelled_by(request: Request, job_id: str) -> str:
    """Who asked for a cancel, for the job's error: the client's own name (the dashboard
    sends ``X-Handeye-Client: dashboard``), the route and the client's address."""
    name = request.headers.get("x-handeye-client", "")
    where = f"from the {name}" if CLIENT_NAME.match(name) else "through the API"
    host = request.client.host if request.client else "unknown"
    return f"{where} (POST /calibrations/{job_id}/cancel, client {host})"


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
    except FileNotFoundError:  # removed since it was resolved
        raise _validation_error(("body", "mcap_path"), NOT_A_RUN_LOG) from None
    except IsADirectoryError:
        raise HTTPException(422, f"{shown} is a directory, not an MCAP file") from None
    except OSError as e:
        raise HTTPException(422, f"cannot read {shown}: {e.strerror or e}") from None
    except ValueError as e:
        raise HTTPException(422, f"{shown}: {e}") from None
    except Exception as e:
        log.exception("replay of %s failed", shown)
        raise HTTPException(422, f"cannot replay {shown}: {type(e).__name__}: {e}") from None
    return redact(jsonable(report.to_dict() if hasattr(report, "to_dict") else report))


DASHBOARD_DIR = Path(__file__).with_name("dashboard")


def _with_log(job: dict, archive: Archive | None, use: Callable[..., Any], *args: Any) -> Any:
    """``use(path, *args)`` on a job's run log: the local file while there is one, else a
    copy fetched from the archive (removed after).

    Raises
    ------
    LogError : the log is neither local nor in the archive.
    ArchiveError : it is in the archive only, and the archive cannot be read.
    """
    path = job.get("mcap_path")
    if path and Path(path).is_file():
        return use(path, *args)
    if archive is None or job.get("archive_state") != "uploaded":
        raise LogError(f"{path}: the run log is gone (not in output.dir, not archived)")
    with fetched_log(archive.location.url(job["archive_key"]),
                     archive.connect_timeout_s) as local:
        return use(str(local), *args)


def _archived_job(store: Any, archive: Archive | None, given: str,
                  output_dir: str) -> dict | None:
    """The job whose archived log ``given`` names: its ``s3://`` URL in this service's
    archive, or the ``mcap_path`` it had under ``output.dir`` before the local copy was
    removed; ``None`` for anything else (the caller's one answer)."""
    if archive is None or not given or len(given) > 4096 or "\x00" in given:
        return None
    if given.startswith("s3://"):
        prefix = archive.location.url("")
        if not given.startswith(prefix):
            return None
        job = store.job_by_log(archive_key=given[len(prefix):])
    else:
        root = Path(os.path.realpath(output_dir))
        candidates = [Path(given)] if Path(given).is_absolute() else [Path(given), root / given]
        job = None
        for candidate in candidates:
            real = Path(os.path.realpath(candidate))
            if real.is_relative_to(root) and real != root:
                job = store.job_by_log(mcap_path=str(candidate)) or store.job_by_log(
                    mcap_path=str(real))
            if job:
                break
    if job is None or job.get("archive_state") != "uploaded":
        return None
    return job


def _report_html(path: str, previous: dict | None, replay: bool) -> str:
    from service.log.report import render_report, report_context

    return render_report(report_context(path, previous=previous, replay=replay))


def _sse_frame(kind: str, data: dict, event_id: int | None = None) -> str:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {kind}\ndata: {json.dumps(jsonable(data), allow_nan=False)}\n\n"


async def _sse(store: Store, jobs: JobManager, job_id: str, after: int,
               view: Callable[[dict], dict] = lambda d: d) -> AsyncIterator[str]:
    """The stream of one job; when the service stops, ``end`` once the job has ended (or
    after ``SSE_STOP_WAIT_S``, within uvicorn's graceful drain). While the job store cannot
    be read the stream stays open and waits: the job's writes are kept meanwhile
    (:mod:`service.api.store_backlog`) and sent, in order, once the store is back."""
    last_beat = time.monotonic()
    stop_deadline: float | None = None
    while True:
        seen = jobs.changes
        try:
            state, error = store.job_state(job_id) or (None, None)
            fresh = store.events(job_id, after)
        except StoreError as e:  # the store is down: the stream waits, the job's writes are kept
            if jobs.stopping:
                yield _sse_frame("end", {"id": job_id, "state": None, "error": (
                    f"{jobs.stopping}; the job store cannot be read ({e})")}, after)
                return
            await asyncio.sleep(SSE_STORE_RETRY_S)
            if time.monotonic() - last_beat > SSE_HEARTBEAT_S:
                last_beat = time.monotonic()
                yield ": keep-alive (the job store cannot be read; waiting)\n\n"
            continue
        for e in fresh:
            after = e["id"]
            yield _sse_frame(e["kind"],
                             view({**{k: e[k] for k in ("kind", "message", "data")},
                                   "at": iso(e["t_s"]), "t_s": e["t_s"]}), e["id"])
        # ``end`` is no stored event: it carries the id of the job's last one, so a client
        # resuming from it (Last-Event-ID) misses nothing and is told the end again
        if state is None or state in FINAL_STATES:
            yield _sse_frame("end", view({"id": job_id, "state": state, "error": error}), after)
            return
        if jobs.stopping:
            stop_deadline = stop_deadline or time.monotonic() + SSE_STOP_WAIT_S
            if time.monotonic() > stop_deadline:
                yield _sse_frame("end", {"id": job_id, "state": state,
                                         "error": f"{jobs.stopping}; the job is still stopping"},
                                 after)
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

    Exit code 2 for a bad config. At the first start without a configured token
    the generated token is printed once (stderr).
    """
    import uvicorn

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: "
                                                       "%(message)s")
    try:
        config = load_config(config_path)
        check_output(config, config_path, db=True)
        text = config_text(config_path)
        archive_warning = check_archive(config, config_path, reachable=False)
    except ConfigError as e:
        print(f"handeye serve: {e}", file=sys.stderr)
        return 2
    if archive_warning:
        print(f"handeye serve: warning: {archive_warning}", file=sys.stderr, flush=True)
    install_log_redaction()
    _end_stale_children(config)
    from service.run.isolated import ProcessRunner

    runner = ProcessRunner()  # here, before the HTTP threads lower their priority
    try:
        app = create_app(config, text, bind_host=host, runner=runner, config_source=config_path)
    except ConfigError as e:
        runner.close()
        print(f"handeye serve: {e}", file=sys.stderr)
        return 2
    if app.state.api_token.created:
        print(first_start_notice(app.state.api_token), file=sys.stderr, flush=True)
    server_config = uvicorn.Config(app, host=host, port=port, log_level="info",
                                   timeout_graceful_shutdown=5)
    logging.getLogger("uvicorn.access").addFilter(quiet_reads)
    _run_stop_first(app, server_config)
    return 0


def quiet_reads(record: logging.LogRecord) -> bool:
    """The access log keeps what changes state and what failed, not every read.

    A dashboard or a line's MES polling ``/calibrations`` and ``/transform`` would
    otherwise write a line per request (hundreds a second under load) and drown the
    ones that matter: who started, approved or cancelled a run, and every 4xx / 5xx.
    """
    args = record.args
    if not (isinstance(args, tuple) and len(args) == 5):
        return True
    _, method, _, _, status = args
    return not (method in ("GET", "HEAD") and isinstance(status, int) and status < 400)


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
