"""What a UR controller reports about its readiness, and what the operator must do about it.

:class:`ControllerState` is read by the driver (``URRobot.controller_state()``)
from the RTDE receive interface and the dashboard server only, so reading it
never takes control of the robot. :func:`readiness` turns it into one
:class:`Item` per check with a one-line message and what to do; the driver
refuses to take control while any of them fails, and ``handeye check`` lists
them all.

Modes follow UR's RTDE numbering (robot mode 7 = RUNNING, safety mode 1 =
NORMAL, runtime state 2 = PLAYING); the speed slider is
``target_speed_fraction`` in [0, 1].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Literal

from service.ur_codes import ROBOT_MODES, SAFETY_MODES

TEACH_BUTTON_BIT = 2
CONTROL_PROGRAM = "rtde_control"
SLIDER_FULL = 0.999
PAYLOAD_TOLERANCE_KG = 0.05
COG_TOLERANCE_M = 0.005
TCP_PLAUSIBLE_M = 0.5
TCP_LONG_M = 0.15
EMPTY_FLANGE_KG = PAYLOAD_TOLERANCE_KG

Status = Literal["pass", "warn", "fail"]


@dataclass
class ControllerState:
    """A snapshot of the controller's readiness (receive interface + dashboard).

    Attributes
    ----------
    remote_control : bool or None
        The dashboard's ``is in remote control`` (None: not answered).
    robot_mode, safety_mode, runtime_state : int
        RTDE's ``robot_mode``, ``safety_mode``, ``runtime_state``.
    safety_status_bits, robot_status_bits : int
    program_state : str
        The dashboard's ``programState`` reply, e.g. ``"PLAYING pick.urp"``.
    speed_slider : float
        The pendant's speed slider ``target_speed_fraction`` times the
        trajectory limiter's ``speed_scaling`` (how fast moves really run).
    payload_kg : float
    payload_cog_m : list of 3 float
    tcp_offset : list of 6 float or None
        The TCP (UR pose, m / rad) when known; handeye only reads it.
    tcp_offset_read : bool
        True: the controller's TCP offset as it reports it (a connection with control);
        False: implied by the controller's TCP pose and ``robot.model``'s kinematics (a
        read-only connection cannot read the offset).
    """

    remote_control: bool | None
    robot_mode: int
    safety_mode: int
    runtime_state: int
    safety_status_bits: int
    robot_status_bits: int
    program_state: str
    speed_slider: float
    payload_kg: float
    payload_cog_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    tcp_offset: list[float] | None = None
    tcp_offset_read: bool = True

    @property
    def robot_mode_name(self) -> str:
        return ROBOT_MODES.get(self.robot_mode, str(self.robot_mode))

    @property
    def safety_mode_name(self) -> str:
        return SAFETY_MODES.get(self.safety_mode, str(self.safety_mode))

    @property
    def teach_button(self) -> bool:
        return bool(self.robot_status_bits >> TEACH_BUTTON_BIT & 1)

    @property
    def foreign_program(self) -> str | None:
        """Name of a program playing that is not ``ur_rtde``'s control script."""
        words = self.program_state.split()
        if len(words) >= 2 and words[0] == "PLAYING" and CONTROL_PROGRAM not in words[1]:
            return words[1]
        return None

    def to_json(self) -> dict:
        return asdict(self) | {
            "robot_mode_name": self.robot_mode_name, "safety_mode_name": self.safety_mode_name,
        }  # fmt: skip


@dataclass
class Item:
    """One readiness check: its name, pass / warn / fail, a one-line message and the fix."""

    name: str
    status: Status
    message: str
    fix: str = ""

    @property
    def failed(self) -> bool:
        return self.status == "fail"

    def line(self) -> str:
        tail = f" -> {self.fix}" if self.fix and self.status != "pass" else ""
        return f"[{self.status.upper():4}] {self.name}: {self.message}{tail}"


def readiness(
    st: ControllerState,
    payload_kg: float | None = None,
    payload_cog_m: list[float] | None = None,
    on_flange: str | None = None,
) -> list[Item]:
    """The controller checks before the first move, in the order an operator fixes them.

    ``payload_kg`` / ``payload_cog_m``: the configured payload (None: not configured).
    ``on_flange``: what the flange carries (``"the target board"``, ``"the camera"``;
    None: not known), for the payload's check.
    """
    items = [
        _remote(st), _robot_mode(st), _safety(st), _teach(st), _program(st), _slider(st),
        _payload(st, payload_kg, payload_cog_m, on_flange), _tcp(st),
    ]  # fmt: skip
    return items


def not_ready_message(host: str, fails: list[Item]) -> str:
    """The one line a run fails with when ``fails`` (failed items) refuse the controller."""
    return (f"the controller at {host} answered but is not ready to be driven: "
            + "; ".join(f"{i.name}: {i.message} -> {i.fix}" for i in fails))


def blocking(items: list[Item]) -> list[Item]:
    """The failed items (the driver does not take control while there are any)."""
    return [i for i in items if i.failed]


def _remote(st: ControllerState) -> Item:
    if st.remote_control is False:
        return Item("remote control", "fail", "the robot is in local control",
                    "on the pendant switch to Remote Control (top right: Local -> Remote)")
    if st.remote_control is None:
        return Item("remote control", "warn", "the dashboard did not say",
                    "check that Remote Control is enabled on the pendant")
    return Item("remote control", "pass", "remote control is enabled")


def _robot_mode(st: ControllerState) -> Item:
    name = st.robot_mode_name
    if name == "RUNNING":
        return Item("robot mode", "pass", "RUNNING (powered on, brakes released)")
    fix = {
        "POWER_OFF": "power the arm on and release the brakes on the pendant",
        "IDLE": "release the brakes on the pendant (ON, then START)",
        "POWER_ON": "wait for the arm to finish powering on, then release the brakes",
        "BOOTING": "wait for the controller to finish booting",
        "BACKDRIVE": "leave backdrive mode on the pendant",
        "CONFIRM_SAFETY": "confirm the safety configuration on the pendant",
    }.get(name, "bring the arm to RUNNING on the pendant")
    return Item("robot mode", "fail", f"{name}, not RUNNING", fix)


def _safety(st: ControllerState) -> Item:
    name = st.safety_mode_name
    if name == "NORMAL":
        return Item("safety mode", "pass", "NORMAL")
    if name == "REDUCED":
        return Item("safety mode", "warn", "REDUCED (reduced-mode limits apply)",
                    "expect slower moves; leave the reduced-mode zone or trigger to run at "
                    "normal limits")
    fix = {
        "PROTECTIVE_STOP": "find why the arm stopped, then Unlock on the pendant "
                           "(handeye never clears a stop itself)",
        "FAULT": "read the fault in the pendant's log, fix it, then restart safety and "
                 "power the arm on",
        "VIOLATION": "the safety configuration was violated: check it on the pendant, then "
                     "restart safety",
        "ROBOT_EMERGENCY_STOP": "release the emergency stop, then power the arm on",
        "SYSTEM_EMERGENCY_STOP": "release the system emergency stop, then power the arm on",
        "SAFEGUARD_STOP": "close the safeguard (door, light curtain) and reset it",
    }.get(name, "bring the safety mode back to NORMAL on the pendant")
    return Item("safety mode", "fail", f"{name}", fix)


def _teach(st: ControllerState) -> Item:
    if st.teach_button:
        return Item("freedrive", "fail", "the arm is in freedrive (teach mode)",
                    "release the freedrive button on the pendant (or end teach mode)")
    return Item("freedrive", "pass", "not in freedrive")


def _program(st: ControllerState) -> Item:
    other = st.foreign_program
    if other is not None:
        return Item("program state", "fail", f"program {other} is running on the controller",
                    "stop it on the pendant: handeye would replace it with its control program")
    return Item("program state", "pass", st.program_state or "no program running")


def _slider(st: ControllerState) -> Item:
    pct = 100.0 * st.speed_slider
    if st.speed_slider < 0.01:
        return Item("speed slider", "fail", f"at {pct:.0f} %: the arm would not move",
                    "raise the speed slider on the pendant")
    if st.speed_slider < SLIDER_FULL:
        return Item("speed slider", "warn",
                    f"at {pct:.0f} %: moves take {1.0 / st.speed_slider:.1f}x as long",
                    "set the pendant's speed slider to 100 % for the planned run time "
                    "(the run allows for the slider either way)")
    return Item("speed slider", "pass", "at 100 %")


def _payload(
    st: ControllerState, mass: float | None, cog: list[float] | None, on_flange: str | None
) -> Item:
    """The payload the run will have: the config's (set by the run for its duration and
    restored after) or, when it is not configured, the controller's.

    A config payload not yet on the controller is a warning (the run sets it); an empty
    flange (under ``EMPTY_FLANGE_KG``) that carries the target board or the camera is a
    warning too: the controller's collision detection and the arm's sag assume no load.
    """
    have = f"{st.payload_kg:.2f} kg at CoG {_fmt(st.payload_cog_m)} m"
    if mass is None:
        if on_flange and st.payload_kg < EMPTY_FLANGE_KG:
            return Item("payload", "warn", f"controller {have} with {on_flange} on the flange; "
                        "robot.payload_kg not set, left as is",
                        f"set robot.payload_kg (and payload_cog_m) to the mass of {on_flange} "
                        "and its mount (the run sets it and restores the old one)")
        return Item("payload", "pass", f"controller {have}; robot.payload_kg not set, left as is")
    want_cog = list(cog) if cog is not None else None
    want = f"{mass:.2f} kg" + (f" at CoG {_fmt(want_cog)} m" if want_cog else "")
    if on_flange and mass < EMPTY_FLANGE_KG:
        return Item("payload", "warn", f"robot.payload_kg is {mass:.2f} kg with {on_flange} on "
                    "the flange", f"set robot.payload_kg to the mass of {on_flange} and its mount")
    off_mass = abs(st.payload_kg - mass) > PAYLOAD_TOLERANCE_KG
    off_cog = want_cog is not None and max(
        abs(a - b) for a, b in zip(st.payload_cog_m, want_cog, strict=True)) > COG_TOLERANCE_M
    if off_mass or off_cog:
        return Item("payload", "warn", f"controller {have}, config robot.payload_kg says {want}: "
                    f"the run sets {want} for its duration and restores {st.payload_kg:.2f} kg",
                    "nothing to do for the run; set it in the installation to make it "
                    "permanent, or correct robot.payload_kg / robot.payload_cog_m if the config "
                    "is wrong")
    return Item("payload", "pass", f"controller {have} matches the config")


def _tcp(st: ControllerState) -> Item:
    """The TCP the controller reports (or, read only, the one its TCP pose implies under
    ``robot.model``): handeye computes the flange pose from it and never sets it (the
    pendant's installation does)."""
    if st.tcp_offset is None:
        return Item("TCP", "warn", "the controller did not report its TCP (read only: handeye "
                    "never sets it)", "check the TCP selected on the pendant")
    dist = sum(x * x for x in st.tcp_offset[:3]) ** 0.5
    reported = (f"the controller reports TCP {_fmt(st.tcp_offset)} (read only)"
                if st.tcp_offset_read else
                f"TCP {_fmt(st.tcp_offset)} from the TCP pose the controller reports and "
                "robot.model's kinematics (read only: this connection cannot read the TCP "
                "offset)")
    if dist > TCP_PLAUSIBLE_M:
        return Item("TCP", "fail", f"{reported}, {dist:.2f} m from the flange",
                    "select the right TCP in the installation")
    if dist > TCP_LONG_M:
        return Item("TCP", "warn", f"{reported}, {dist:.2f} m from the flange, longer than "
                    "most tools",
                    "check the TCP selected on the pendant, and robot.model (with the wrong "
                    "arm model the flange pose looks like a long TCP)")
    return Item("TCP", "pass", f"{reported}: flange poses are computed from it, handeye never "
                "changes it")


def _fmt(v: list[float]) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"
