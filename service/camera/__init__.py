"""Camera drivers: simulated, OpenCV (UVC/V4L2, streams) and image folders."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from service.camera.base import Camera, CameraError, Frame, check_frame, check_resolution
from service.camera.folder import FolderCamera
from service.camera.opencv import OpenCVCamera
from service.camera.sim import SimCamera

if TYPE_CHECKING:
    from service.config import CameraConfig

__all__ = [
    "Camera",
    "CameraError",
    "FolderCamera",
    "Frame",
    "OpenCVCamera",
    "SimCamera",
    "check_frame",
    "check_resolution",
    "open_camera",
]



def open_camera(config: CameraConfig, base_dir: str | Path | None = None) -> Camera:
    """The real-camera driver a ``camera:`` config section names.

    ``opencv`` opens ``device``; ``folder`` reads ``folder`` (relative to
    ``base_dir``). The ``sim`` driver needs the simulated cell's truth and is
    built with :class:`service.camera.sim.SimCamera` instead.
    """
    intrinsics = config.intrinsics()
    if config.driver == "opencv":
        return OpenCVCamera(
            config.device, config.width, config.height, intrinsics,
            exposure=config.exposure, flush_frames=config.flush_frames,
        )
    if config.driver == "genicam":
        from service.camera.genicam import open_genicam

        return open_genicam(config, intrinsics)
    if config.driver == "folder":
        if not config.folder:
            raise CameraError("camera.folder: required for the folder driver")
        folder = Path(config.folder)
        if base_dir is not None and not folder.is_absolute():
            folder = Path(base_dir) / folder
        return FolderCamera(folder, intrinsics)
    raise CameraError(
        f"camera.driver {config.driver!r} needs the simulated cell: build a SimCamera"
    )
