"""The robot and camera drivers a cell's config names, built for a run, a check or teach.

Kept apart from the run (:mod:`service.run.runner`) so that the read-only checks
(:mod:`service.run.preflight`) and teach (:mod:`service.run.teach`) build the same
drivers without depending on the sequencer.
"""

from __future__ import annotations

import numpy as np

from planner.models import get_model
from service.camera.base import Camera, CameraError
from service.config import CellConfig
from service.robot.base import Robot
from service.run.cell import intrinsics_of
from service.run.simcell import SimCellError, SimController


def make_robot(
    config: CellConfig, sim: SimController | None, speed_scale: float | None = None,
    read_only: bool = False,
) -> Robot:
    """The configured robot; ``speed_scale`` (default ``robot.speed_scale``) is applied
    by the driver, once; ``read_only``: a driver that never takes control (dry run)."""
    r = config.robot
    model = get_model(r.model)
    env = config.envelope
    from service.robot.ur import SafetyLimits

    limits = SafetyLimits(
        q_min=np.maximum(np.asarray(model.q_min), env.joint_min_rad),
        q_max=np.minimum(np.asarray(model.q_max), env.joint_max_rad),
        max_speed_rad_s=r.speed_rad_s,
        max_accel_rad_s2=r.accel_rad_s2,
        speed_scale=r.speed_scale if speed_scale is None else speed_scale,
        pose_check=None,
    )
    if r.driver == "simulated":
        from service.robot.simulated import SimulatedRobot

        sim = config.sim
        start = sim.start_joints_rad if sim is not None else None
        arm = sim.arm.model_dump() if sim is not None and sim.arm is not None else None
        return SimulatedRobot(model_name=r.model, limits=limits,
                              q_start=np.asarray(start or r.home_joints_rad), arm=arm,
                              seed=sim.seed if sim is not None else 0)
    from service.robot.ur import URRobot

    return URRobot(r.host, r.model, limits, timeout_s=r.timeout_s, settle_s=r.settle_s,
                   read_only=read_only, payload=payload_of(config), watchdog_hz=r.watchdog_hz)


def payload_of(config: CellConfig) -> tuple[float, list[float]] | None:
    """``(mass_kg, cog_m)`` to set for the run, or None (payload left as it is)."""
    r = config.robot
    if r.payload_kg is None:
        return None
    return float(r.payload_kg), [float(x) for x in (r.payload_cog_m or (0.0, 0.0, 0.0))]


def make_camera(config: CellConfig, sim: SimController | None, robot: Robot) -> Camera:
    """The configured camera; the simulated one renders through ``sim``'s (or the
    simulated robot's) true flange pose."""
    c = config.camera
    intr = intrinsics_of(config)
    if c.driver == "sim":
        from service.camera.sim import SimCamera
        from solver.render import RenderOptions

        truth = config.truth()
        if truth is None:
            raise SimCellError("camera.driver sim needs the sim.truth section")
        if sim is not None:
            source = sim.truth_T_base_flange
        elif hasattr(robot, "true_flange_pose"):
            source = robot.true_flange_pose
        else:
            raise SimCellError("camera.driver sim needs the simulated controller or robot")
        ro = config.sim.render
        return SimCamera(
            intr, config.target.spec(), config.setup, truth[0], truth[1], source,
            RenderOptions(), seed=config.sim.seed, formation=ro.image_formation(),
        )
    if c.driver == "opencv":
        from service.camera.opencv import OpenCVCamera

        return OpenCVCamera(
            c.device, c.width, c.height, intr, exposure=c.exposure, flush_frames=c.flush_frames
        )
    if c.driver == "genicam":
        from service.camera.genicam import open_genicam

        return open_genicam(c, intr)
    from service.camera.folder import FolderCamera

    if not c.folder:
        raise CameraError("camera.folder: required for the folder camera")
    return FolderCamera(c.folder, intr)
