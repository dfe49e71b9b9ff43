"""Every public method of ur_rtde 1.6.5's RTDEControlInterface, with arguments, in call order.

Run by ``tests/service/test_rtde_every_call.py`` inside a client subprocess (the
``ur_rtde`` handshake can hold the GIL): ``CALLS`` maps a method name to a list
of ``(label, args)`` (one per overload worth calling); ``ORDER`` puts the calls
that change the session (protective stop, stop script, disconnect) last.
``SKIP`` lists methods not called, each with why. Values are plausible for a
UR5e at its home pose (radians, metres).
"""

from __future__ import annotations

Q = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
Q2 = [0.1, -1.5, 1.5, -1.5708, -1.5708, 0.1]
POSE = [-0.1333, -0.4918, 0.4878, 0.0, 3.1416, 0.0]  # UR5e TCP at about Q
ZERO6 = [0.0] * 6
TCP = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]
CUSTOM_SCRIPT = (
    "def handeye_probe():\n"
    "  write_output_integer_register(0, 1)\n"
    "  textmsg(\"probe\")\n"
    "  write_output_integer_register(0, 2)\n"
    "end\n"
)
"""A custom script as ur_rtde documents them: it signals started (1) and done (2) in
output_int_register_0, which sendCustomScript waits for (a script that does not would
leave the client waiting for its timeout against a real controller too)."""

# (method, label, positional args as a Python expression evaluated in the client)
CALLS: list[tuple[str, str, str]] = [
    ("isConnected", "", "()"),
    ("isProgramRunning", "", "()"),
    ("isSteady", "", "()"),
    ("getRobotStatus", "", "()"),
    ("getStepTime", "", "()"),
    ("getTCPOffset", "", "()"),
    ("getActualToolFlangePose", "", "()"),
    ("getTargetWaypoint", "", "()"),
    ("getJointTorques", "", "()"),
    ("getTargetJointAccelerations", "", "()"),
    ("getAsyncOperationProgress", "", "()"),
    ("getAsyncOperationProgressEx", "", "()"),
    ("getActualJointPositionsHistory", "", "(0,)"),
    ("getForwardKinematics", "()", "()"),
    ("getForwardKinematics", "(q)", "(Q,)"),
    ("getForwardKinematics", "(q, tcp_offset)", "(Q, TCP)"),
    ("getInverseKinematics", "(x)", "(POSE,)"),
    ("getInverseKinematics", "(x, qnear)", "(POSE, Q)"),
    ("getInverseKinematicsHasSolution", "(x)", "(POSE,)"),
    ("getInverseKinematicsHasSolution", "(x, qnear)", "(POSE, Q)"),
    ("isJointsWithinSafetyLimits", "", "(Q,)"),
    ("isPoseWithinSafetyLimits", "", "(POSE,)"),
    ("poseTrans", "", "(POSE, TCP)"),
    ("getJacobian", "()", "()"),
    ("getJacobian", "(q, tcp)", "(Q, TCP)"),
    ("getJacobianTimeDerivative", "()", "()"),
    ("getJacobianTimeDerivative", "(q, qd, tcp)", "(Q, ZERO6, TCP)"),
    ("getMassMatrix", "()", "()"),
    ("getMassMatrix", "(q)", "(Q, False)"),
    ("getCoriolisAndCentrifugalTorques", "()", "()"),
    ("getCoriolisAndCentrifugalTorques", "(q, qd)", "(Q, ZERO6)"),
    ("setTcp", "", "(ZERO6,)"),
    ("setPayload", "", "(0.5, [0.0, 0.0, 0.02])"),
    ("setTargetPayload", "", "(0.5, [0.0, 0.0, 0.02])"),
    ("setGravity", "", "([0.0, 0.0, 9.82],)"),
    ("setWatchdog", "", "(10.0,)"),
    ("kickWatchdog", "", "()"),
    ("setWatchdog", "(off)", "(0.0001,)"),
    ("initPeriod", "", "()"),
    ("waitPeriod", "", "(c.initPeriod(),)"),
    ("moveJ", "(q)", "(Q2, 1.05, 1.4)"),
    ("moveJ", "(q, async)", "(Q, 1.05, 1.4, True)"),
    ("stopJ", "", "(2.0,)"),
    ("moveJ", "(path)", "([Q2 + [1.05, 1.4, 0.0], Q + [1.05, 1.4, 0.0]],)"),
    ("moveJ_IK", "", "(POSE, 1.05, 1.4)"),
    ("moveL", "(pose)", "(POSE, 0.25, 1.2)"),
    ("moveL", "(path)", "([POSE + [0.25, 1.2, 0.0]],)"),
    ("moveL_FK", "", "(Q, 0.25, 1.2)"),
    ("moveL", "(pose, async)", "(POSE, 0.25, 1.2, True)"),
    ("stopL", "", "(10.0,)"),
    ("movePath", "", "(rtde_control.Path(),)"),
    ("speedJ", "", "(ZERO6, 0.5, 0.0)"),
    ("speedL", "", "(ZERO6, 0.25, 0.0)"),
    ("speedStop", "", "()"),
    ("servoJ", "", "(Q, 0.5, 0.5, 0.002, 0.1, 300.0)"),
    ("servoL", "", "(POSE, 0.5, 0.5, 0.002, 0.1, 300.0)"),
    ("servoC", "", "(POSE, 0.25, 1.2, 0.0)"),
    ("servoStop", "", "()"),
    ("forceModeSetDamping", "", "(0.005,)"),
    ("forceModeSetGainScaling", "", "(1.0,)"),
    ("forceMode", "", "(ZERO6, [0, 0, 1, 0, 0, 0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 2, "
                      "[0.1, 0.1, 0.1, 0.3, 0.3, 0.3])"),
    ("forceModeStop", "", "()"),
    ("zeroFtSensor", "", "()"),
    ("ftRtdeInputEnable", "", "(False,)"),
    ("enableExternalFtSensor", "", "(False,)"),
    ("setExternalForceTorque", "", "(ZERO6,)"),
    ("toolContact", "", "(ZERO6,)"),
    ("startContactDetection", "", "()"),
    ("readContactDetection", "", "()"),
    ("stopContactDetection", "", "()"),
    ("moveUntilContact", "", "([0.0, 0.0, -0.01, 0.0, 0.0, 0.0],)"),
    ("jogStart", "", "([0.0, 0.0, 0.01, 0.0, 0.0, 0.0],)"),
    ("jogStop", "", "()"),
    ("directTorque", "", "(ZERO6,)"),
    ("servoStop", "(after torque)", "()"),
    ("teachMode", "", "()"),
    ("endTeachMode", "", "()"),
    ("freedriveMode", "", "()"),
    ("getFreedriveStatus", "", "()"),
    ("endFreedriveMode", "", "()"),
    ("sendCustomScriptFunction", "", "('handeye_probe', 'textmsg(\"probe\")')"),
    ("sendCustomScript", "", "(CUSTOM_SCRIPT,)"),
    ("sendCustomScriptFile", "", "(SCRIPT_FILE,)"),
    ("reuploadScript", "", "()"),
    ("triggerProtectiveStop", "", "()"),
    ("reuploadScript", "(after the stop is cleared)", "()"),
    ("stopScript", "", "()"),
    ("reuploadScript", "(after stopScript)", "()"),
    ("setCustomScriptFile", "", "(SCRIPT_FILE,)"),
    ("disconnect", "", "()"),
    ("reconnect", "", "()"),
]

CLIENT_REFUSES: dict[str, str] = {
    name: "ur_rtde 1.6.5 itself raises 'unable to get state data for specified key: "
          "output_double_register_6': the 36 result registers of a 6x6 matrix are not in its "
          "own 13-variable output recipe, whatever the controller answers"
    for name in ("getJacobian", "getJacobianTimeDerivative", "getMassMatrix")
}
"""Calls the client refuses by itself (before or after the controller answered)."""

SKIP: dict[str, str] = {}
"""Methods not called, with the reason (none: every method is emulated or refused)."""

NOT_METHODS = frozenset({"Feature", "Flags"})
"""Nested enum types of the class (its FEATURE_* / FLAG* members are their values)."""
