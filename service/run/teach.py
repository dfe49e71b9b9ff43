"""``handeye teach``: record home (and the workspace box) by moving the arm there.

Before the arm may move, the configured ``robot.model`` is checked against the pose the
controller reports, as every run does (:func:`check_arm_model_for_teaching`). Then the
arm is put in freedrive (``ur_rtde``'s ``teachMode``; the controller's
state is read back: "freedrive is on" is said only when it reports teach mode on,
else the prompt says it was requested and to hold the pendant's freedrive button), or the
operator jogs it from the pendant (``--pendant``: a read-only connection, RTDE
receive and the dashboard only, so the pendant keeps control: Remote Control
and a running external program block jogging from the pendant on e-Series,
and RTDE receive works in Local mode). On Enter the current joints become
``robot.home_joints_rad`` once the camera sees the target there (a frame is
grabbed and the target detected; if it is not seen, the operator moves the
arm again or types ``anyway``), and optionally each of N corners the
operator moves the TCP to becomes a point of ``envelope.box_min_m`` /
``box_max_m`` (their bounding box; corners that coincide are refused). A
NEW config file is written: the input's text with just those lines replaced
(comments and the rest kept), checked by the config loader, and the
difference printed. An existing output is never overwritten without
``force``.

Every prompt reads one line from ``read_line`` (stdin for the CLI), so the
whole dialogue can be scripted.
"""

from __future__ import annotations

import contextlib
import difflib
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from service.config import CellConfig, ConfigError, load_config

READ_AFTER_S = 0.25
"""The arm is read this long after Enter [s]: the operator has let go, and the
received data (500 Hz) is newer than the last push."""
FREEDRIVE_WAIT_S = 1.0
"""How long the controller may take to report teach mode on after ``teachMode`` [s]."""
ANYWAY = "anyway"
"""The answer that records home although the camera does not see the target there."""


class TeachError(RuntimeError):
    """Teaching cannot go on; the message says why and what to do."""


@dataclass
class Taught:
    """What was recorded: home joints [rad] and TCP positions of the corners [m, base frame]."""

    home_joints_rad: list[float]
    corners_m: list[list[float]] = field(default_factory=list)

    @property
    def box(self) -> tuple[list[float], list[float]] | None:
        if len(self.corners_m) < 2:
            return None
        pts = np.asarray(self.corners_m, dtype=float)
        return pts.min(axis=0).round(4).tolist(), pts.max(axis=0).round(4).tolist()


def freedrive_on(robot) -> bool | None:
    """Whether the controller reports teach mode (freedrive) on; None when it cannot say
    (a robot without a controller state, e.g. the in-process simulated one)."""
    if not hasattr(robot, "controller_state"):
        return None
    return bool(robot.controller_state().teach_button)


def _start_freedrive(robot) -> bool:
    """Teach mode on; whether the controller reported it on within :data:`FREEDRIVE_WAIT_S`.

    Not reported is not refused: RTDE's robot status bit is the pendant's teach
    (freedrive) button, which a real controller may not set for a script's
    ``teach_mode()`` (its robot mode stays RUNNING), so the prompt then only
    says what was asked for and how to get freedrive by hand.
    """
    robot.teach_mode(True)
    deadline = time.monotonic() + FREEDRIVE_WAIT_S
    while True:
        state = freedrive_on(robot)
        if state is not False:
            return state is True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def record(
    robot, corners: int, read_line: Callable[[str], str], freedrive: bool = True,
    target_problem: Callable[[], str] | None = None,
    warn: Callable[[str], None] | None = None,
) -> Taught:
    """Freedrive (or the pendant), then home and ``corners`` TCP positions on each Enter.

    ``target_problem`` (None: not checked) tells, at the pose the arm stands
    at, why the camera does not see the target (``""`` when it does); home is
    only recorded where it does, or when the operator answers ``anyway``
    (``warn`` then tells that it was recorded unseen).
    """
    from solver.transforms import pose_to_transform

    how = "jog the arm from the pendant"
    if freedrive:
        how = ("freedrive is on: push the arm" if _start_freedrive(robot) else
               "teach mode is requested, but the controller does not report freedrive on (if "
               "the arm does not yield, hold the freedrive button on the pendant): push the arm")
    try:
        answer = read_line(f"{how} to the home pose (the camera sees the whole target), then "
                           "press Enter")
        while True:
            time.sleep(READ_AFTER_S)
            home = [float(x) for x in robot.joints()]
            why = target_problem() if target_problem is not None else ""
            if not why:
                break
            if answer.strip().lower() == ANYWAY:
                if warn is not None:
                    warn(f"home recorded although the camera does not see the target: {why}")
                break
            answer = read_line(f"the camera does not see the target from here: {why}; {how} "
                               "so it sees the whole target and press Enter (or type "
                               f"{ANYWAY!r} and Enter to record this home regardless)")
        points = []
        T_flange_tcp = pose_to_transform(robot.tcp_offset or [0.0] * 6)
        for k in range(corners):
            read_line(f"{how} so the TCP is at corner {k + 1} of {corners} of the workspace "
                      "box, then press Enter")  # fmt: skip
            time.sleep(READ_AFTER_S)
            T = robot.flange_pose() @ T_flange_tcp
            points.append([float(x) for x in T[:3, 3]])
    finally:
        if freedrive:
            with contextlib.suppress(Exception):
                robot.teach_mode(False)
    return Taught(home, points)


def _flow(values: list[float]) -> str:
    return "[" + ", ".join(repr(round(float(v), 7)) for v in values) + "]"


def _replace_key(text: str, section: str, key: str, value: list[float]) -> str | None:
    """``text`` with ``key: [...]`` under ``section:`` replaced, or None if not found there."""
    lines = text.splitlines(keepends=True)
    in_section = False
    pattern = re.compile(rf"^(\s+{re.escape(key)}:\s*)\[[^\]]*\](.*)$")
    for i, line in enumerate(lines):
        if re.match(r"^\S", line):
            in_section = line.startswith(f"{section}:")
            continue
        m = pattern.match(line.rstrip("\n"))
        if in_section and m:
            end = "\n" if line.endswith("\n") else ""
            lines[i] = f"{m.group(1)}{_flow(value)}{m.group(2)}{end}"
            return "".join(lines)
    return None


def updated_config_text(text: str, taught: Taught) -> str:
    """The config text with the taught values; only those lines change when they are
    single-line lists, else the YAML is rewritten (comments lost)."""
    edits = [("robot", "home_joints_rad", taught.home_joints_rad)]
    if taught.box is not None:
        lo, hi = taught.box
        edits += [("envelope", "box_min_m", lo), ("envelope", "box_max_m", hi)]
    out = text
    for section, key, value in edits:
        new = _replace_key(out, section, key, value)
        if new is None:
            data = yaml.safe_load(out)
            data.setdefault(section, {})[key] = value
            new = yaml.safe_dump(data, sort_keys=False)
        out = new
    return out


def _box_problem(taught: Taught) -> str:
    """Why the taught corners make no box (``""`` when they do)."""
    if taught.box is None:
        return ""
    lo, hi = (np.asarray(v) for v in taught.box)
    flat = [axis for axis, a, b in zip("xyz", lo, hi, strict=True) if not a < b]
    if len(flat) == 3:
        return ("the corners coincide (all at "
                f"{_flow(lo.tolist())} m): use opposite corners of the workspace box")
    if flat:
        return (f"the corners span no {' or '.join(flat)} (the box would be flat): use opposite "
                "corners of the workspace box")
    return ""


def write_taught_config(
    config_path: Path, output: Path, taught: Taught, force: bool = False
) -> str:
    """Write the new config and return its unified diff against the input.

    Raises
    ------
    TeachError
        When ``output`` exists and ``force`` is false, or the result is not a valid config.
    """
    output = Path(output)
    if output.exists() and not force:
        raise TeachError(f"{output} exists; choose another file or pass --force to overwrite it")
    box_problem = _box_problem(taught)
    if box_problem:
        raise TeachError(box_problem)
    text = Path(config_path).read_text()
    new = updated_config_text(text, taught)
    tmp = output.with_name(output.name + ".tmp")
    tmp.write_text(new)
    try:
        load_config(tmp)
    except ConfigError as exc:
        tmp.unlink()
        msg = str(exc).replace(str(tmp), str(output))  # the file the user will have
        raise TeachError(f"the taught values make an invalid config: {msg}") from None
    tmp.replace(output)
    return "".join(difflib.unified_diff(
        text.splitlines(keepends=True), new.splitlines(keepends=True),
        fromfile=str(config_path), tofile=str(output),
    ))  # fmt: skip


def connect_for_teaching(config: CellConfig, read_only: bool = False):
    """The cell's robot and, for a simulated cell, its started controller.

    With control for freedrive (``teachMode`` needs the control program);
    ``read_only`` for jogging from the pendant: RTDE receive and the
    dashboard only (works in Local mode; nothing is uploaded, so the pendant
    keeps its Move tab).
    """
    from service.run.drivers import make_robot
    from service.run.simcell import SimController

    sim = None
    if config.sim is not None and config.robot.driver == "ur_rtde":
        sim = SimController(config).start()
    robot = make_robot(config, sim, read_only=read_only)
    try:
        robot.connect()
    except Exception:
        robot.close()
        if sim is not None:
            sim.stop()
        raise
    return robot, sim


def check_arm_model_for_teaching(robot, config: CellConfig, where: str) -> str | None:
    """The arm-model check every path that moves the arm makes first
    (:func:`service.robot.arm_model.check_arm_model`, the ``arm model`` item of
    ``handeye check`` and of a run), before teaching lets the arm move: a wrong ``robot.model``
    would be written into the taught config, and every safety check and plan of it made
    for an arm that is not there.

    Returns the warning to show when the check cannot decide (a read-only connection:
    the TCP offset is not known), else None; a robot without a controller (the
    in-process simulated one) is not checked.

    Raises
    ------
    TeachError : the configured model does not fit the controller's pose (one line naming
        ``where``, the config file, and ``robot.model``), before freedrive is asked for.
    """
    from service.robot.arm_model import check_arm_model

    if getattr(robot, "connect_state", None) is None:
        return None
    q, T_base_tcp, T_flange_tcp = robot.reported_pose()
    item = check_arm_model(config.robot.model, q, T_base_tcp, T_flange_tcp).item()
    if item.failed:
        raise TeachError(f"{where}: {item.message} -> {item.fix}; nothing was taught")
    return item.line() if item.status == "warn" else None


def _open_camera(config: CellConfig, sim, robot):
    """The cell's camera, or None and why it cannot be opened."""
    from service.run.drivers import make_camera

    try:
        return make_camera(config, sim, robot), ""
    except Exception as exc:  # any camera failure: teaching goes on, warned
        return None, str(exc)


def target_problem(camera, config: CellConfig) -> str:
    """Why the camera does not see the whole target now (``""`` when it does)."""
    from solver.detection import detect_target_with_reason, miscounted_squares_hint

    try:
        image = camera.grab().image
    except Exception as exc:  # a camera error is a reason, not a crash of teaching
        return f"no frame ({exc})"
    spec = config.target.spec()
    det, why = detect_target_with_reason(image, spec)
    if det is not None:
        return ""
    hint = miscounted_squares_hint(image, spec)
    return f"{why}; {hint}" if hint else why


def teach_cli(
    config_path: Path, output: Path, force: bool = False, corners: int = 0,
    freedrive: bool = True, read_line: Callable[[str], str] | None = None,
) -> int:
    """``handeye teach``: prompts on stderr, lines from stdin; prints the diff; returns 0."""
    if corners and not 2 <= corners <= 8:
        raise TeachError("--corners: give 0, or 2 to 8 corners of the workspace box")
    if Path(output).exists() and not force:
        raise TeachError(f"{output} exists; choose another file or pass --force to overwrite it")
    config = load_config(config_path)

    def from_stdin(prompt: str) -> str:
        print(prompt, file=sys.stderr, flush=True)
        line = sys.stdin.readline()
        if not line:
            raise TeachError("input ended before every pose was recorded; nothing written")
        return line

    def warn(text: str) -> None:
        print(f"handeye: warning: {text}", file=sys.stderr, flush=True)

    robot, sim = connect_for_teaching(config, read_only=not freedrive)
    camera = None
    try:
        doubt = check_arm_model_for_teaching(robot, config, str(config_path))
        if doubt:
            warn(doubt)
        camera, why = _open_camera(config, sim, robot)
        if camera is None:
            warn(f"the camera cannot be opened, so home is recorded without checking that it "
                 f"sees the target: {why}")
        taught = record(robot, corners, read_line or from_stdin, freedrive=freedrive,
                        target_problem=None if camera is None else
                        (lambda: target_problem(camera, config)), warn=warn)
    finally:
        if camera is not None:
            with contextlib.suppress(Exception):
                camera.close()
        robot.close()
        if sim is not None:
            sim.stop()
    diff = write_taught_config(config_path, output, taught, force=force)
    print(diff or "(no change)")
    print(f"wrote {output}", file=sys.stderr)
    return 0
