"""The motion-time model of a UR ``moveJ``, shared by the planner, the driver and the simulator.

One model everywhere, so the plan's travel-time estimate, the driver's move
deadlines and the simulated arm agree:

- the commanded speed is the configured joint speed, capped, times
  ``speed_scale`` (applied once, here); the acceleration is capped only;
- ``moveJ`` is synchronised: the leading joint (largest travel) follows a
  rest-to-rest trapezoid at the commanded speed and acceleration, the others
  are scaled to finish with it; the speed is lowered so that no joint exceeds
  its own speed limit (``URModel.qd_max``);
- the pendant's speed slider (``target_speed_fraction`` ``f`` in (0, 1]) scales
  the trajectory's time, i.e. speed by ``f`` and acceleration by ``f**2``: the
  move takes ``1 / f`` times as long.

Units: radians, rad/s, rad/s^2, seconds. Pure functions, no state.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from planner.models import URModel


def trapezoid_duration_s(distance: float, v: float, a: float) -> float:
    """Duration [s] of a rest-to-rest trapezoidal profile over ``distance`` (``v``, ``a`` > 0)."""
    if distance <= 0.0:
        return 0.0
    if distance >= v * v / a:
        return distance / v + v / a
    return 2.0 * math.sqrt(distance / a)


def commanded_joint_motion(
    speed_rad_s: float,
    accel_rad_s2: float,
    speed_scale: float,
    max_speed_rad_s: float = math.inf,
    max_accel_rad_s2: float = math.inf,
) -> tuple[float, float]:
    """Joint speed and acceleration sent with a ``moveJ``: capped, the speed scaled once.

    Raises
    ------
    ValueError
        When a speed or acceleration is not positive or ``speed_scale`` is not in (0, 1].
    """
    if not (speed_rad_s > 0.0 and accel_rad_s2 > 0.0):
        raise ValueError("speed and acceleration must be positive")
    check_speed_scale(speed_scale)
    return min(speed_rad_s, max_speed_rad_s) * speed_scale, min(accel_rad_s2, max_accel_rad_s2)


def check_speed_scale(speed_scale: float) -> float:
    """``speed_scale`` itself when it is a finite number in (0, 1]; else ``ValueError``."""
    try:
        ok = math.isfinite(speed_scale) and 0.0 < speed_scale <= 1.0
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(
            f"speed scale must be in (0, 1] (a fraction of full speed), got {speed_scale}"
        )
    return float(speed_scale)


def leading_joint_speed(model: URModel | None, dq: ArrayLike, v: float) -> float:
    """Speed [rad/s] of the leading joint once no joint exceeds its own limit."""
    dq = np.abs(np.asarray(dq, dtype=float).reshape(6))
    peak = float(np.max(dq))
    if model is None or peak <= 0.0:
        return v
    ratio = dq / peak
    limits = [qd / r for qd, r in zip(model.qd_max, ratio, strict=True) if r > 1e-12]
    return min(v, *limits)


def movej_duration_s(
    model: URModel | None,
    q_from: ArrayLike,
    q_to: ArrayLike,
    speed_rad_s: float,
    accel_rad_s2: float,
    slider: float = 1.0,
) -> float:
    """Duration [s] of a ``moveJ`` from ``q_from`` to ``q_to`` at the commanded speed.

    Parameters
    ----------
    model : URModel or None
        The arm (its joint speed limits cap the leading joint); None: no cap.
    q_from, q_to : (6,) joints [rad].
    speed_rad_s, accel_rad_s2 : commanded (already scaled) speed and acceleration.
    slider : the pendant's speed slider fraction in (0, 1].
    """
    dq = np.asarray(q_to, dtype=float).reshape(6) - np.asarray(q_from, dtype=float).reshape(6)
    v = leading_joint_speed(model, dq, speed_rad_s)
    f = float(slider)
    if not 0.0 < f <= 1.0:
        raise ValueError(f"speed slider fraction must be in (0, 1], got {slider}")
    return trapezoid_duration_s(float(np.max(np.abs(dq))), v * f, accel_rad_s2 * f * f)


def path_duration_s(
    model: URModel | None,
    path_q: ArrayLike,
    speed_rad_s: float,
    accel_rad_s2: float,
    slider: float = 1.0,
) -> float:
    """Sum of the ``moveJ`` durations [s] along consecutive rows of ``path_q`` (N, 6)."""
    path = np.asarray(path_q, dtype=float).reshape(-1, 6)
    return float(
        sum(
            movej_duration_s(model, path[k], path[k + 1], speed_rad_s, accel_rad_s2, slider)
            for k in range(len(path) - 1)
        )
    )
