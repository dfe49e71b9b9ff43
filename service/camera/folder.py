"""Frames from image files, for dry runs without a camera."""

from __future__ import annotations

import re
import time
from pathlib import Path

import cv2
import numpy as np

from service.camera.base import Camera, CameraError, Frame, check_resolution
from solver.problem import Intrinsics


def _natural_key(path: Path) -> list[object]:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", path.name)]


def _as_uint8(image: np.ndarray) -> np.ndarray:
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    return np.ascontiguousarray(image)


class FolderCamera(Camera):
    """Delivers the images of a folder one per :meth:`grab`, in natural sort
    order of their names (``img2.png`` before ``img10.png``).

    Parameters
    ----------
    folder : directory holding the images.
    intrinsics : the camera model the images were taken with, if known;
        images of another size are refused.
    pattern : glob pattern of the files to use.

    Attributes
    ----------
    files : the images, in delivery order.
    last_path : the file of the latest frame.
    """

    #: every grab takes the next image: frames are a sequence, not a live stream, so
    #: nothing but the capture of a station may grab (the live view does not)
    live: bool = False

    def __init__(
        self, folder: str | Path, intrinsics: Intrinsics | None = None, pattern: str = "*.png"
    ):
        self.folder = Path(folder)
        self.pattern = pattern
        self.intrinsics = intrinsics
        if not self.folder.is_dir():
            raise CameraError(f"image folder {self.folder} does not exist")
        self.files = sorted(
            (p for p in self.folder.glob(pattern) if p.is_file()), key=_natural_key
        )
        if not self.files:
            raise CameraError(f"image folder {self.folder} has no files matching {pattern!r}")
        self.last_path: Path | None = None
        self._next = 0
        self._closed = False

    def grab(self) -> Frame:
        """The next image (raises :class:`CameraError` when none is left or it is unreadable)."""
        if self._closed:
            raise CameraError(f"image folder {self.folder} is closed")
        if self._next >= len(self.files):
            raise CameraError(
                f"image folder {self.folder} is exhausted: all {len(self.files)} images "
                f"matching {self.pattern!r} were used"
            )
        index = self._next
        path = self.files[index]
        self._next += 1
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise CameraError(f"{path}: not a readable image")
        if image.dtype not in (np.uint8, np.uint16):
            raise CameraError(f"{path}: pixel type {image.dtype} is not 8- or 16-bit")
        image = _as_uint8(image)
        check_resolution(image, self.intrinsics, str(path))
        self.last_path = path
        return Frame(image, time.time_ns(), index)

    def close(self) -> None:
        self._closed = True
