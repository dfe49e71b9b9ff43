"""The calibration report: one self-contained HTML file per run (and a PDF of it),
laid out as the record a quality engineer files.

Everything comes from the run's MCAP log, so a report can be made for any run,
months later: a header block (run id, cell, the run's start and duration, the
verdict; the report's own generation time labelled as such), each acceptance
limit against its measured value (pass/fail), the robot (model and serial
number from the controller) and the camera (driver, device, model, serial),
the intrinsics used and whether they were refined, every approval (stage, who,
when), the result, a per-sample table (bootstrap samples marked) with a
residual bar chart, each image as a thumbnail with its detected and
reprojected corners and magnified residual vectors, the coverage of the
stations, the estimated noise in plain words with units, the hashes and the
replay verdict, and the event log. A run that failed, was cancelled or was
interrupted is filed too: what it captured and why it ended (the cause, where
the arm stood), marked NOT A CALIBRATION RESULT. Plots are drawn with
matplotlib and embedded as PNG data URIs, so the file needs nothing else to
open, mail or print. ``--pdf`` prints the same page with headless Chromium
(A4, the run id and page numbers on every page).
"""

from __future__ import annotations

import base64
import hashlib
import io
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import jinja2
import matplotlib
import yaml

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from service.formats import result_pose_formats  # noqa: E402
from service.log.logreader import LogError, LoggedSample, RunLog, read_run  # noqa: E402
from solver.problem import Intrinsics, mount_motion, unknown_names  # noqa: E402
from solver.projection import project_points  # noqa: E402
from solver.quality import predicted_camera_target  # noqa: E402
from solver.transforms import transform_error  # noqa: E402

TEMPLATE = Path(__file__).with_name("templates") / "report.html.j2"
THUMB_WIDTH_PX = 360
RESIDUAL_DRAWN_PX = 18.0
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "chrome")


class ReportError(ValueError):
    """A report cannot be made; the message says why in one line."""


@dataclass
class Thumbnail:
    """One sample's picture for the report."""

    index: int
    data_uri: str
    used: bool
    reason: str | None
    rms_px: float | None
    label: str = ""
    bootstrap: bool = False


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _png_uri(fig: plt.Figure) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _jpeg_uri(image: np.ndarray) -> str:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ReportError("could not encode a thumbnail")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def _intrinsics(result: dict, log: RunLog) -> Intrinsics | None:
    cam = result.get("camera")
    if isinstance(cam, dict) and "K" in cam:
        return Intrinsics(K=cam["K"], dist=cam.get("dist", [0.0] * 5), width=cam["width"],
                          height=cam["height"], model=cam.get("distortion_model", "plumb_bob"))
    return log.intrinsics


def reprojected_corners(log: RunLog, result: dict) -> dict[int, np.ndarray]:
    """Each detected sample's corners predicted by the result through its reported
    robot pose, ``{sample index: (N, 2) [px]}``."""
    x_name, y_name = unknown_names(result["setup"])
    X, Y = np.asarray(result[x_name], float), np.asarray(result[y_name], float)
    intr = _intrinsics(result, log)
    out = {}
    for s in log.samples:
        det = s.detection()
        if det is None or intr is None:
            continue
        C = predicted_camera_target(X, Y, mount_motion(result["setup"], s.T_base_flange))
        out[s.index] = project_points(det.points_target_m, C, intr)
    return out


def residual_gain(log: RunLog, reprojected: dict[int, np.ndarray]) -> float:
    """One magnification for every thumbnail's residual vectors: the largest
    residual of the run is drawn ``RESIDUAL_DRAWN_PX`` long on a thumbnail."""
    longest = 0.0
    for s in log.samples:
        rep = reprojected.get(s.index)
        if rep is None or s.corners_px is None or s.image is None:
            continue
        scale = THUMB_WIDTH_PX / s.image.shape[1]
        longest = max(longest, float(np.max(np.linalg.norm(rep - s.corners_px, axis=1))) * scale)
    return RESIDUAL_DRAWN_PX / longest if longest > 0 else 1.0


def thumbnail(sample: LoggedSample, reprojected: np.ndarray | None, reason: str | None,
              gain: float) -> str:
    """A JPEG data URI of the sample's image (``THUMB_WIDTH_PX`` wide) with detected
    corners (green circles), the residual vectors to the reprojected corners
    (magenta arrows, magnified ``gain`` times) and the rejection reason (red)."""
    img = sample.image
    if img is None:
        img = np.zeros((240, 320), np.uint8)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
    scale = THUMB_WIDTH_PX / img.shape[1]
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    if sample.corners_px is not None:
        det = sample.corners_px * scale
        for u, v in det:
            cv2.circle(img, (round(u), round(v)), 3, (60, 220, 60), 1, cv2.LINE_AA)
        if reprojected is not None:
            res = (reprojected * scale) - det
            for (u, v), (du, dv) in zip(det, res, strict=True):
                cv2.arrowedLine(img, (round(u), round(v)),
                                (round(u + gain * du), round(v + gain * dv)),
                                (220, 60, 220), 1, cv2.LINE_AA, tipLength=0.3)
    if reason:
        cv2.putText(img, reason[:48], (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (40, 40, 230), 1, cv2.LINE_AA)
    return _jpeg_uri(img)


def residual_chart(result: dict) -> str:
    """Bar chart of each used sample's reprojection RMS [px] and AX=ZB residuals."""
    per = result.get("per_sample") or []
    idx = [p["index"] for p in per]
    fig, axes = plt.subplots(1, 3, figsize=(11, 2.8))
    for ax, key, label in zip(
        axes,
        ("reprojection_rms_px", "rotation_deg", "translation_mm"),
        ("reprojection RMS [px]", "rotation residual [deg]", "translation residual [mm]"),
        strict=True,
    ):
        vals = [p.get(key) or 0.0 for p in per]
        ax.bar([str(i) for i in idx], vals, color="#3b7dd8")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("sample", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return _png_uri(fig)


def coverage_chart(log: RunLog, result: dict) -> str | None:
    """Top (x-y) and side (x-z) views in the base frame [m]: where the camera and the
    target were at each station, with the camera's optical axis; None when the log holds
    no frame (a result logged without its frames has no station to draw)."""
    if not log.samples:
        return None
    setup = result["setup"]
    x_name, y_name = unknown_names(setup)
    X, Y = np.asarray(result[x_name], float), np.asarray(result[y_name], float)
    cams, tgts = [], []
    for s in log.samples:
        T = s.T_base_flange
        if setup == "eye_to_hand":
            cams.append(X)
            tgts.append(T @ Y)
        else:
            cams.append(T @ X)
            tgts.append(Y)
    cams, tgts = np.asarray(cams), np.asarray(tgts)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (a, b), name in zip(axes, ((0, 1), (0, 2)), ("top view (x-y)", "side view (x-z)"),
                                strict=True):
        ax.scatter(tgts[:, a, 3], tgts[:, b, 3], s=18, c="#e07b39", label="target")
        ax.scatter(cams[:, a, 3], cams[:, b, 3], s=18, c="#3b7dd8", marker="^", label="camera")
        axis = cams[:, :3, 2] * 0.1
        ax.quiver(cams[:, a, 3], cams[:, b, 3], axis[:, a], axis[:, b], color="#3b7dd8",
                  angles="xy", scale_units="xy", scale=1, width=0.004)
        for s, t in zip(log.samples, tgts, strict=True):
            ax.annotate(str(s.index), (t[a, 3], t[b, 3]), fontsize=6, color="#804020")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("xyz"[a] + " [m]", fontsize=8)
        ax.set_ylabel("xyz"[b] + " [m]", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return _png_uri(fig)


def _change(result: dict, previous: dict | None) -> dict | None:
    if not previous:
        return None
    x_name, _ = unknown_names(result["setup"])
    if x_name not in previous:
        return None
    dr, dt = transform_error(np.asarray(result[x_name]), np.asarray(previous[x_name]))
    return {"rotation_deg": dr, "translation_mm": dt}


def _replay_verdict(path: Path) -> dict:
    from service.log.replay import replay_run

    try:
        rep = replay_run(path)
    except Exception as e:  # the report still shows the log; the verdict says why
        return {"agree": False, "summary": f"replay failed: {e}", "differences": {}}
    if rep.agree:
        summary = "the logged frames re-detect and re-solve to the logged result"
    else:
        summary = "the logged frames do NOT reproduce the logged result"
    if rep.notes:
        summary += " (" + "; ".join(rep.notes) + ")"
    return {"agree": rep.agree, "summary": summary, "differences": rep.differences}


NOT_A_RESULT = "NOT A CALIBRATION RESULT"

# The result's noise figures in plain words: (key, or a prefix ending in "*"; name; unit;
# decimals, or "yes/no", or "p"). The key's meaning in full: service.formats.NOISE_KEYS.
NOISE_ROWS: tuple[tuple[str, str, str, int | str], ...] = (
    ("pixel_px", "corner noise, 1-sigma per image coordinate", "px", 3),
    ("robot_rotation_deg", "reported flange orientation noise, 1-sigma per axis", "deg", 4),
    ("robot_translation_mm", "reported flange position noise, 1-sigma per axis", "mm", 3),
    ("variance_factor", "variance factor of the final fit (about 1 when the noise model "
                        "fits)", "", 2),
    ("robot_prior_factor", "robot-pose prior used, as a multiple of the estimated robot "
                           "noise (0: poses taken as exact)", "×", 2),
    ("robot_prior_specification_p", "p-value: the chosen robot-pose prior fits no worse "
                                    "than the estimated noise", "", "p"),
    ("cv_rms_px_prior_*", "held-out reprojection RMS with the robot-pose prior × {}", "px", 3),
    ("intrinsics_refined", "camera intrinsics refined jointly in the solve", "", "yes/no"),
    ("intrinsics_likelihood_ratio", "likelihood ratio for refining the intrinsics "
                                    "(chi-square)", "", 1),
    ("cv_rms_px_intrinsics_*", "held-out reprojection RMS with the {} intrinsics", "px", 3),
)


def fixed(value: Any, decimals: int) -> str:
    """``value`` with ``decimals`` decimals; a non-zero value that would show as zero
    reads ``< 0.001`` (so no figure prints as ``5.72958e-07`` or as a false 0)."""
    if value is None:
        return "–"
    v = float(value)
    if not np.isfinite(v):
        return "–"
    step = 10.0 ** -decimals
    if v != 0.0 and abs(v) < step / 2:
        return f"{'-' if v < 0 else ''}< {step:.{decimals}f}"
    return f"{v:.{decimals}f}"


def _noise_row(key: str) -> tuple[str, str, int | str]:
    for pattern, name, unit, fmt in NOISE_ROWS:
        if pattern == key:
            return name, unit, fmt
        if pattern.endswith("*") and key.startswith(pattern[:-1]):
            return name.format(key[len(pattern) - 1:]), unit, fmt
    return key.replace("_", " "), "", 4


def noise_rows(noise: dict) -> list[dict[str, str]]:
    """The result's ``noise`` as ``[{"name", "value", "unit"}]`` in plain words."""
    rows = []
    for key, value in noise.items():
        name, unit, fmt = _noise_row(key)
        if fmt == "yes/no":
            text = "–" if value is None else ("yes" if float(value) else "no")
        elif fmt == "p":
            text = "–" if value is None else (
                "< 0.001" if float(value) < 1e-3 else f"{float(value):.3f}")
        else:
            text = fixed(value, int(fmt))
        rows.append({"name": name, "value": text, "unit": unit})
    return rows


def _config_doc(log: RunLog) -> dict:
    try:
        doc = yaml.safe_load(log.config_text or "") or {}
    except yaml.YAMLError:
        return {}
    return doc if isinstance(doc, dict) else {}


def acceptance_rows(result: dict, config_doc: dict) -> list[dict[str, Any]]:
    """One row per acceptance limit: ``{"quantity", "limit", "measured", "passed"}``.

    The limits are those the run judged with (``result["acceptance"]["limits"]``),
    else the config's ``acceptance`` section; the figures those the run judged
    (the statistical 1-sigma, see :mod:`service.run.acceptance`).
    """
    from service.config import AcceptanceConfig
    from service.run.acceptance import statistical_sigma

    judged = result.get("acceptance") or {}
    limits = judged.get("limits")
    if not limits:
        try:
            limits = AcceptanceConfig(**(config_doc.get("acceptance") or {})).model_dump()
        except (TypeError, ValueError):
            limits = AcceptanceConfig().model_dump()
    rot, trans = statistical_sigma(result)
    rot = judged.get("rotation_deg_1sigma", rot)
    trans = judged.get("translation_mm_1sigma", trans)
    basis = judged.get("judged", "statistical")
    rms = result["residuals"]["reprojection_rms_px"]
    used = len(result.get("samples_used") or [])
    rows = [
        (f"camera rotation 1-sigma ({basis})", "≤", limits["max_rotation_deg_1sigma"], rot,
         "deg", 4),
        (f"camera translation 1-sigma ({basis})", "≤", limits["max_translation_mm_1sigma"],
         trans, "mm", 3),
        ("reprojection RMS over the used samples", "≤", limits["max_reprojection_rms_px"], rms,
         "px", 3),
        ("samples used", "≥", limits["min_samples"], used, "", 0),
    ]
    out = []
    for quantity, op, limit, value, unit, decimals in rows:
        ok = value is not None and (value <= limit if op == "≤" else value >= limit)
        out.append({"quantity": quantity, "limit": f"{op} {limit:g} {unit}".rstrip(),
                    "measured": f"{fixed(value, decimals)} {unit}".rstrip(), "passed": ok})
    return out


def _utc(t_ns: int | None) -> str:
    if t_ns is None:
        return "unknown"
    return datetime.fromtimestamp(t_ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    m, s = divmod(max(0.0, seconds), 60.0)
    return f"{int(m)} min {s:04.1f} s" if m else f"{s:.1f} s"


def run_times(log: RunLog) -> dict[str, Any]:
    """``{"started", "ended", "duration", "started_ns"}`` of the run, from its metadata
    (``started_utc``) and its last logged record (older logs: the first record)."""
    stamps = [e["t_ns"] for e in log.events if e.get("t_ns")] + [s.t_ns for s in log.samples]
    start_ns = None
    if log.metadata.get("started_utc"):
        try:
            started = datetime.fromisoformat(log.metadata["started_utc"])
            start_ns = int(started.timestamp() * 1e9)
        except ValueError:
            start_ns = None
    logged_start = start_ns is not None
    if start_ns is None and stamps:
        start_ns = min(stamps)
    end_ns = max(stamps) if stamps else None
    seconds = None if start_ns is None or end_ns is None else (end_ns - start_ns) / 1e9
    started = _utc(start_ns)
    if not logged_start and start_ns is not None:
        started += " (its first record: the log has no start time)"
    return {"started": started, "ended": _utc(end_ns), "duration": _duration(seconds),
            "started_ns": start_ns}


def identity(log: RunLog, config_doc: dict) -> dict[str, dict[str, str]]:
    """The robot's and the camera's identity the run logged (event ``identity``); for
    logs without it, what the config and the metadata say."""
    for e in log.events:
        if e.get("kind") == "identity" and isinstance(e.get("data"), dict):
            data = e["data"]
            return {"robot": dict(data.get("robot") or {}),
                    "camera": dict(data.get("camera") or {})}
    robot = config_doc.get("robot") or {}
    camera = config_doc.get("camera") or {}
    rob = {"configured_model": str(log.metadata.get("robot_model") or robot.get("model", "?")),
           "driver": str(robot.get("driver", "ur_rtde")),
           "serial_number": "not logged (the log is older than the identity event)"
           if log.samples else "not logged (the run ended before it connected, or the log "
                               "is older than the identity event)"}
    if robot.get("host"):
        rob["host"] = str(robot["host"])
    driver = str(camera.get("driver", "not in the config"))
    device = camera.get("folder") or camera.get("device")
    cam = {"driver": driver,
           "device": str(device) if device else ("simulated camera (rendered images)"
                                                 if driver == "sim" else "not in the config")}
    return {"robot": rob, "camera": cam}


def cell_name(ident: dict[str, dict[str, str]]) -> str:
    """One line naming the cell: the arm (model, serial, address) and the camera."""
    r, c = ident["robot"], ident["camera"]
    arm = r.get("model") or r.get("configured_model", "robot")
    serial = r.get("serial_number")
    parts = [f"{arm.upper()}" + (f" s/n {serial}" if serial and serial[0].isalnum()
                                  and " " not in serial else "")]
    if r.get("host"):
        parts.append(f"at {r['host']}")
    cam = c.get("model") or c.get("driver", "camera")
    cam_serial = c.get("serial_number")
    parts.append(f"· camera {cam}" + (f" s/n {cam_serial}" if cam_serial else ""))
    return " ".join(parts)


def intrinsics_used(log: RunLog, result: dict | None, config_doc: dict) -> dict | None:
    """The camera model the run used: ``{"K", "dist", "width", "height", "model",
    "how", "given"}`` (``how``: given, estimated from the images, or refined in the
    solve; ``given``: the logged input model when the solve refined it)."""
    given = log.intrinsics
    cam = (result or {}).get("camera")
    camera_cfg = config_doc.get("camera") or {}
    source = (f"camera.intrinsics_file {camera_cfg['intrinsics_file']}"
              if camera_cfg.get("intrinsics_file") else "camera.K and camera.dist of the config")
    refined = bool(((result or {}).get("noise") or {}).get("intrinsics_refined"))
    if isinstance(cam, dict) and "K" in cam:
        if cam.get("estimated"):
            how = "estimated from the run's own images (no intrinsics were given)"
        elif refined:
            how = f"refined jointly in the solve, starting from {source}"
        else:
            how = f"as given ({source}); not refined"
        out = {"K": np.asarray(cam["K"], float).tolist(), "dist": list(cam.get("dist") or []),
               "width": cam["width"], "height": cam["height"],
               "model": cam.get("distortion_model", "plumb_bob"), "how": how, "given": None}
        if refined and given is not None:
            out["given"] = {"K": np.asarray(given.K, float).tolist(),
                            "dist": [float(v) for v in given.dist]}
        return out
    if given is None:
        return None
    return {"K": np.asarray(given.K, float).tolist(), "dist": [float(v) for v in given.dist],
            "width": given.width, "height": given.height, "model": given.model,
            "how": f"as given ({source}); the run logged no solve result", "given": None}


def _approval_answer(event: dict) -> str | None:
    """What an approval event says: ``asked``, ``APPROVED``, ``NOT APPROVED`` or
    ``CANCELLED``; None for an event that is no approval.

    Read generically, so every stage of every log version is listed: a ``step``
    event of step ``approval`` (or an ``awaiting_approval`` event, older logs)
    asks; an answer is an ``approved``/``not_approved`` event, or any event with
    a ``stage`` or a ``by``, or any event whose words say the plan or the moves
    were (not) approved (``plan approved by the operator``, older logs), or the
    run's end while it waited for an approval.
    """
    kind = str(event.get("kind", ""))
    data = event.get("data") or {}
    text = f"{kind} {event.get('message', '')}".lower().replace("_", " ")
    if kind == "awaiting_approval" or (kind == "step" and data.get("step") == "approval"):
        return "asked"
    if not (data.get("stage") or data.get("by") or "approved" in text
            or (kind == "error" and data.get("step") == "approval")):
        return None
    if "not approved" in text or "refused" in text:
        return "NOT APPROVED"
    if "approved" in text:
        return "APPROVED"
    if "cancel" in text:
        return "CANCELLED"
    return "asked" if "wait" in text else kind


def approvals(log: RunLog, started_ns: int | None) -> list[dict[str, str]]:
    """Every approval of the run, in order: each stage asked (``bootstrap`` or
    ``home``, then ``plan``), the answer, who gave it (``by``) and when.

    An answer without a stage is the last asked stage's, an ask without one its
    answer's; an answer whose log
    does not say who gave it reads "not recorded". Two asks of one stage in a
    row (older logs logged a step and an ``awaiting_approval`` event) are one
    row, and so are an answer and the run's end repeating it.
    """
    out: list[dict[str, str]] = []
    stage = ""
    for e in log.events:
        answer = _approval_answer(e)
        if answer is None:
            continue
        data = e.get("data") or {}
        stage = str(data.get("stage") or stage)
        if out and out[-1]["answer"] == "asked" and not out[-1]["stage"]:
            out[-1]["stage"] = stage  # an older log's ask, named by its answer
        row = {"time": _utc(e.get("t_ns")), "offset": _offset(e.get("t_ns"), started_ns),
               "stage": stage, "answer": answer,
               "by": "" if answer == "asked" else str(data.get("by") or "not recorded"),
               "message": str(e.get("message", ""))}
        last = out[-1] if out else None
        if (answer == "asked" and last is not None and last["answer"] == "asked"
                and last["stage"] in ("", stage)):
            out[-1] = {**row, "time": last["time"], "offset": last["offset"]}
            continue
        if (answer != "asked" and last is not None and last["answer"] == answer
                and last["stage"] == stage and not data.get("by")):
            continue  # the run's end repeating the answer just logged
        out.append(row)
    return out


def _offset(t_ns: int | None, started_ns: int | None) -> str:
    if t_ns is None or started_ns is None:
        return ""
    return f"+{(t_ns - started_ns) / 1e9:.1f} s"


def run_end(log: RunLog) -> dict[str, Any]:
    """How the run ended: ``{"state", "cause", "step", "arm", "safe_state"}``.

    ``state`` is ``succeeded`` (a result), ``failed`` or ``cancelled`` (the run's
    last ``error`` event), ``dry run`` (nothing moved, no result by design) or
    ``interrupted`` (the log stops: the process died).
    ``arm`` says where the arm was when it ended (the end event's joints and
    flange pose, else the last logged frame's); ``last_action`` is the last
    step or move the run announced.
    """
    errors = [e for e in log.events if e.get("kind") == "error"]
    safe = [e for e in log.events if e.get("kind") == "safe_state"]
    last = errors[-1] if errors else None
    data = (last or {}).get("data") or {}
    if log.result is not None:
        state, cause = "succeeded", None
    elif last is not None:
        state = data.get("state") or ("cancelled" if last.get("level") == "warning"
                                      else "failed")
        cause = last.get("message")
    elif log.metadata.get("mode") == "dry_run":
        state = "dry run"
        ended = [e for e in log.events if e.get("kind") == "result"]
        cause = ((ended[-1].get("message") + ": ") if ended else "") + (
            "a dry run checks the cell and plans without moving the arm; it makes no calibration")
    else:
        state = "interrupted"
        cause = ("the log ends without a result or an error: the run's process was ended "
                 "(killed, or the machine stopped) before the run finished")
    moves = [e for e in log.events if e.get("kind") in ("pose", "step")]
    last_action = moves[-1].get("message") if moves else None
    safe_data = (safe[-1].get("data") or {}) if safe else {}
    joints = data.get("joints") or safe_data.get("joints")
    tcp = data.get("tcp_pose")
    where = ("the last joints the controller reported (the connection was lost)"
             if data.get("joints_last_known") else "where the arm stood when the run ended")
    if joints is None and log.samples:
        s = log.samples[-1]
        joints = None if s.joints is None else s.joints.tolist()
        from solver.transforms import transform_to_pose

        tcp = transform_to_pose(s.T_base_flange)
        where = (f"the last logged frame (sample {s.index}"
                 + (f", {s.label}" if s.label else "") + "): the controller did not say more")
    arm = None
    if joints is not None or tcp is not None:
        arm = {"where": where,
               "joints_deg": None if joints is None else
               ", ".join(f"{np.degrees(v):.2f}" for v in joints),
               "tcp": None if tcp is None else
               "x {:.4f} m, y {:.4f} m, z {:.4f} m, rx {:.4f}, ry {:.4f}, rz {:.4f} rad".format(
                   *[float(v) for v in tcp])}
    return {"state": state, "cause": cause, "step": data.get("step"), "arm": arm,
            "last_action": last_action,
            "safe_state": safe[-1].get("message") if safe else None}


BOOTSTRAP_STEPS = ("bootstrap",)


def sample_rows(log: RunLog, result: dict | None) -> list[dict[str, Any]]:
    """Every logged frame: its station, phase (bootstrap or planned), what was found,
    whether the solve used it (or why not) and its residuals."""
    step_of = {}
    for e in log.events:  # logs from before the frame's own label and step
        d = e.get("data") or {}
        if e.get("kind") == "detection" and d.get("sample") is not None:
            step_of[int(d["sample"])] = (d.get("step"), e.get("message", "").split(":")[0])
    rejected = {r["index"]: r["reason"] for r in (result or {}).get("samples_rejected", [])}
    per = {p["index"]: p for p in (result or {}).get("per_sample", [])}
    used = set((result or {}).get("samples_used") or [])
    rows = []
    for s in log.samples:
        step, label = s.step, s.label
        if step is None or label is None:
            old_step, old_label = step_of.get(s.index, (None, None))
            step, label = step or old_step, label or old_label
        p = per.get(s.index, {})
        if result is None:
            status = "not solved" if s.reason is None else f"unusable: {s.reason}"
        elif s.index in rejected:
            status = f"rejected: {rejected[s.index]}"
        elif s.index in used:
            status = "used"
        else:
            status = "not used"
        rows.append({
            "index": s.index, "label": label or "", "bootstrap": step in BOOTSTRAP_STEPS,
            "phase": "bootstrap" if step in BOOTSTRAP_STEPS else (step or ""),
            "corners": 0 if s.corners_px is None else len(s.corners_px),
            "status": status, "used": s.index in used,
            "rms_px": fixed(p.get("reprojection_rms_px"), 3),
            "rotation_deg": fixed(p.get("rotation_deg"), 4),
            "translation_mm": fixed(p.get("translation_mm"), 3),
        })
    return rows


def event_rows(log: RunLog, started_ns: int | None) -> list[dict[str, str]]:
    """The run's events, as the operator saw them, with their time since the start."""
    return [{"offset": _offset(e.get("t_ns"), started_ns), "level": e.get("level", "info"),
             "kind": e.get("kind", ""), "message": e.get("message", "")} for e in log.events]


def _verdict(result: dict | None) -> tuple[str, str]:
    if result is None:
        return NOT_A_RESULT, "bad"
    drift = _drift_verdict(result)
    if drift is not None:  # a verify: judged by its drift, not by the acceptance limits
        if drift.get("within_limits") is None:
            return "NO DRIFT FIGURE", "bad"
        return ("DRIFT WITHIN LIMITS", "ok") if drift["within_limits"] else (
            "DRIFT EXCEEDED", "bad")
    accepted = result.get("accepted")
    if accepted is None:
        return "NOT JUDGED", "bad"
    return ("ACCEPTED", "ok") if accepted else ("NOT ACCEPTED", "bad")


def report_context(path: str | Path, *, previous: dict | None = None,
                   replay: bool = True) -> dict[str, Any]:
    """Everything the report shows, as plain values (the template's input).

    A run that failed, was cancelled or was interrupted gets a report too: what
    it captured (frames, samples, events) and why it ended, marked
    :data:`NOT_A_RESULT` (``complete`` False; no result, charts or replay).
    """
    path = Path(path)
    log = read_run(path)
    result = log.result
    config_doc = _config_doc(log)
    times = run_times(log)
    end = run_end(log)
    ident = identity(log, config_doc)
    verdict, verdict_class = _verdict(result)
    complete = result is not None
    rejected = {r["index"]: r["reason"] for r in (result or {}).get("samples_rejected", [])}
    rms = {p["index"]: p.get("reprojection_rms_px") for p in (result or {}).get("per_sample", [])}
    reproj = reprojected_corners(log, result) if complete else {}
    gain = residual_gain(log, reproj)
    samples = sample_rows(log, result)
    thumbs = [
        Thumbnail(s.index, thumbnail(s, reproj.get(s.index), rejected.get(s.index) or s.reason,
                                     gain),
                  s.index not in rejected and s.reason is None,
                  rejected.get(s.index) or s.reason, rms.get(s.index), row["label"],
                  row["bootstrap"])
        for s, row in zip(log.samples, samples, strict=True)
    ]
    config_hash = hashlib.sha256((log.config_text or "").encode("utf-8")).hexdigest()
    run_id = log.metadata.get("run_id") or path.stem
    ctx: dict[str, Any] = {
        "title": f"Hand-eye calibration record {run_id}",
        "run_id": run_id,
        "cell": cell_name(ident),
        "identity": ident,
        "mode": log.metadata.get("mode", "calibrate"),
        "made": datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "times": times,
        "end": end,
        "complete": complete,
        "verdict": verdict,
        "verdict_class": verdict_class,
        "file": path.name,
        "mcap_sha256": sha256_file(path),
        "config_sha256": config_hash,
        "software_version": log.metadata.get("software_version", "unknown"),
        "metadata": log.metadata,
        "truncated": log.truncated,
        "result": result,
        "setup": (result or {}).get("setup") or log.metadata.get("setup")
                 or config_doc.get("setup", "?"),
        "target": config_doc.get("target") or {},
        "intrinsics": intrinsics_used(log, result, config_doc),
        "approvals": approvals(log, times["started_ns"]),
        "planned_kinematics": planned_kinematics(log, result),
        "samples": samples,
        "n_bootstrap": sum(r["bootstrap"] for r in samples),
        "events": event_rows(log, times["started_ns"]),
        "thumbnails": thumbs,
        "residual_gain": gain,
        "rejected": (result or {}).get("samples_rejected", []),
        "change": _change(result, previous) if complete else None,
        "replay": _replay_verdict(path) if replay and complete else None,
    }
    if complete:
        x_name, y_name = unknown_names(result["setup"])
        ctx.update({
            "x_name": x_name,
            "y_name": y_name,
            "formats": result_pose_formats(result),
            "accepted": result.get("accepted"),
            "why": result.get("why") or [],
            "drift": _drift_verdict(result),
            "acceptance": acceptance_rows(result, config_doc),
            "uncertainty": result.get("uncertainty", {}),
            **_sigma_context(result),
            "residuals": result.get("residuals", {}),
            "noise": noise_rows(result.get("noise") or {}),
            "per_sample": result.get("per_sample", []),
            "residual_chart": residual_chart(result),
            "coverage_chart": coverage_chart(log, result),
            **touch_error_context(result),
        })
    return ctx


def touch_error_context(result: dict) -> dict:
    """``touch_error``: the result's predicted touch error over the working volume as the
    CLI prints it (``lines``) and its top-view map (``map``, an SVG data URI); None when
    the result has no ``touch_error`` block (a log from before it)."""
    block = result.get("touch_error")
    if not isinstance(block, dict):
        return {"touch_error": None}
    from service.plots import touch_error_svg
    from service.touch_error import touch_error_lines

    lines = touch_error_lines(block)
    svg = touch_error_svg(block)
    return {"touch_error": {
        "title": lines[0].rstrip(":"),
        "lines": [ln.strip() for ln in lines[1:]],
        "available": block.get("basis") == "kinematics",
        "map": "data:image/svg+xml;base64," + base64.b64encode(svg).decode("ascii"),
    }}


def planned_kinematics(log: RunLog, result: dict | None) -> dict | None:
    """What the run's plan predicted for the kinematic error model, or None (a plan made
    without it, no plan, a log from before the figures were logged).

    ``figures``: :func:`planner.kinematic_plan.plan_figures` (the touch-error 1-sigma over
    the task volume with the model on and off [mm], the poses the model needs), from the
    result's ``plan.kinematics`` or, for a run that ended before its result (cancelled at
    the plan's approval), from its ``planned`` step event; ``lines``: the same in words, as
    ``handeye plan`` prints them; ``n_poses``: the poses the plan has.
    """
    from service.touch_error import planned_touch_error_lines

    plan = (result or {}).get("plan") or {}
    figures, n_poses = plan.get("kinematics"), plan.get("n_poses")
    if not isinstance(figures, dict):
        for ev in reversed(log.events):
            data = ev.get("data") or {}
            if ev.get("kind") == "step" and isinstance(data.get("kinematics"), dict):
                figures, n_poses = data["kinematics"], data.get("n_poses")
                break
    lines = planned_touch_error_lines(figures if isinstance(figures, dict) else None)
    if not lines:
        return None
    return {"figures": figures, "lines": lines, "n_poses": n_poses}


def _drift_verdict(result: dict) -> dict | None:
    """A verify's verdict (its drift against the limits, ``result.verdict``), ``None`` for a
    calibration. A verify's poses measure the drift; the report never offers them to paste."""
    verdict = result.get("verdict") or {}
    return verdict if verdict.get("kind") == "drift" else None


def _sigma_context(result: dict) -> dict:
    """The camera's 1-sigma on the basis every place shows it (see
    :mod:`service.uncertainty_basis`): ``sigma`` measured, ``sigma_predicted`` by the plan
    (``None`` without one), and the two labels."""
    from service.uncertainty_basis import (
        STATISTICAL_LABEL,
        WITH_ARM_LABEL,
        measured_figures,
        predicted_figures,
    )

    u = result.get("uncertainty") or {}
    sigma = measured_figures(u) if "translation_mm_1sigma" in u else None
    planned = (result.get("plan") or {}).get("predicted_sigma")
    predicted = predicted_figures(planned, sigma.arm_mm, sigma.arm_deg) if (
        sigma is not None and isinstance(planned, dict)) else None
    return {"sigma": sigma, "sigma_predicted": predicted,
            "statistical_label": STATISTICAL_LABEL, "with_arm_label": WITH_ARM_LABEL}


def _number(value: Any, fmt: str = "%.4f") -> str:
    if value is None:
        return "–"
    if isinstance(value, int | float | np.floating | np.integer):
        return fmt % value
    return str(value)


def render_report(context: dict[str, Any]) -> str:
    """The report's HTML from :func:`report_context`."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATE.parent),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined,
    )
    env.filters["num"] = _number
    return env.get_template(TEMPLATE.name).render(**context)


def find_browser() -> str | None:
    """A headless-capable Chromium on PATH, or None."""
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    return None


def html_to_pdf(html_path: Path, pdf_path: Path, timeout_s: float = 120.0) -> None:
    """Print an HTML file to PDF with headless Chromium (A4, backgrounds kept)."""
    browser = find_browser()
    if browser is None:
        raise ReportError("--pdf needs Chromium (Debian: apt-get install chromium); "
                          "the HTML report was written")
    with tempfile.TemporaryDirectory() as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu",
               f"--user-data-dir={profile}", "--no-pdf-header-footer",
               f"--print-to-pdf={pdf_path}", html_path.resolve().as_uri()]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or not pdf_path.is_file():
        raise ReportError(f"Chromium could not print {html_path} to PDF: "
                          f"{(r.stderr or r.stdout).strip().splitlines()[-1:]}")


def write_report(path: str | Path, out: str | Path, *, previous: dict | None = None,
                 replay: bool = True, pdf: bool = False) -> list[Path]:
    """Write the report of run log ``path`` to ``out`` (HTML), and its PDF beside it.

    Returns the files written. Raises :class:`ReportError` or
    :class:`~service.log.logreader.LogError` with a one-line reason.
    """
    out = Path(out)
    if out.suffix.lower() == ".pdf":
        out, pdf = out.with_suffix(".html"), True
    html = render_report(report_context(path, previous=previous, replay=replay))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html, encoding="utf-8")
    written = [out]
    if pdf:
        pdf_path = out.with_suffix(".pdf")
        html_to_pdf(out, pdf_path)
        written.append(pdf_path)
    return written


__all__ = ["LogError", "ReportError", "render_report", "report_context", "write_report"]
