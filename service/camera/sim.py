"""A simulated camera that renders the target where it truly is.

The pose comes from the simulated cell's truth channel (the flange pose the
arm really has, not the one it reports) through the true hand-eye chain::

    T_camera_target = inv(X_true) @ mount_motion(setup, T_base_flange_true) @ Y_true

so the image carries exactly the errors a real camera would see. Fault hooks
(``black_frames``, ``stale_frames``) reproduce a covered lens and a frame left
in the capture buffer, by grab index.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from service.camera.base import Camera, CameraError, Frame
from solver.problem import Intrinsics, Setup, TargetSpec, mount_motion
from solver.render import ImageFormation, RenderOptions, render_target
from solver.transforms import invert_transform


class SimCamera(Camera):
    """Renders ``target`` as seen by a camera at its true pose.

    Parameters
    ----------
    intrinsics : true camera model (also reported as ``intrinsics``).
    target : the calibration target.
    setup : ``eye_to_hand`` or ``eye_in_hand``.
    X_true, Y_true : (4, 4) true ``T_cammount_camera`` and
        ``T_tgtmount_target`` [m].
    truth_source : returns the TRUE ``T_base_flange`` (4x4, m) at call time.
    render_options : blur, noise, lighting, occlusions.
    seed : seed of the sensor noise.
    formation : a physical camera (defocus, photon and read noise, gamma,
        vignetting, motion blur) replacing the effects of ``render_options``;
        ``ImageFormation(ideal=True)`` for exact images.

    Attributes
    ----------
    black_frames : grab indices that return an all-black image.
    stale_frames : grab indices that return the previous image again, with
        the previous frame's timestamp.
    last_T_camera_target : the true pose rendered by the latest grab.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        target: TargetSpec,
        setup: Setup,
        X_true: np.ndarray,
        Y_true: np.ndarray,
        truth_source: Callable[[], np.ndarray],
        render_options: RenderOptions | None = None,
        seed: int = 0,
        formation: ImageFormation | None = None,
    ):
        self.intrinsics: Intrinsics | None = intrinsics
        self._intrinsics = intrinsics
        self.target = target
        self.setup = setup
        self.X_true = np.asarray(X_true, dtype=float)
        self.Y_true = np.asarray(Y_true, dtype=float)
        self.truth_source = truth_source
        self.render_options = render_options
        self.formation = formation
        self.black_frames: set[int] = set()
        self.stale_frames: set[int] = set()
        self.last_T_camera_target: np.ndarray | None = None
        self._rng = np.random.default_rng(seed)
        self._preview_rng = np.random.default_rng(seed + 1)
        self._index = 0
        self._previous: Frame | None = None
        self._closed = False

    def true_T_camera_target(self, T_base_flange_true: np.ndarray) -> np.ndarray:
        """``inv(X_true) @ M @ Y_true`` for a true flange pose (4x4, m)."""
        M = mount_motion(self.setup, np.asarray(T_base_flange_true, dtype=float))
        return invert_transform(self.X_true) @ M @ self.Y_true

    def grab(self) -> Frame:
        """Render the target at the pose the truth source reports now."""
        if self._closed:
            raise CameraError("simulated camera is closed")
        intrinsics = self._intrinsics
        index = self._index
        self._index += 1
        if index in self.stale_frames and self._previous is not None:
            frame = Frame(self._previous.image.copy(), self._previous.t_ns, index)
        elif index in self.black_frames:
            shape = (int(intrinsics.height), int(intrinsics.width))
            frame = Frame(np.zeros(shape, np.uint8), time.time_ns(), index)
        else:
            t_ns = time.time_ns()
            T_ct = self.true_T_camera_target(self.truth_source())
            self.last_T_camera_target = T_ct
            image = render_target(
                self.target, intrinsics, T_ct, self.render_options, rng=self._rng,
                formation=self.formation,
            )
            frame = Frame(image, t_ns, index)
        self._previous = frame
        return frame

    def preview(self, width_px: int = 640) -> Frame:
        """A quick frame for the live view, never a captured one: the target at the
        pose the truth source reports now, rendered about ``width_px`` wide with no
        image-formation effects (the full model costs ~0.2 s a frame). Frame
        counters, stale/black fault injection and the capture noise are untouched."""
        if self._closed:
            raise CameraError("simulated camera is closed")
        intr = self._intrinsics
        s = min(1.0, width_px / float(intr.width))
        K = np.array(intr.K, dtype=float)
        K[:2] *= s
        small = Intrinsics(K=K, dist=intr.dist, width=max(1, round(intr.width * s)),
                           height=max(1, round(intr.height * s)), model=intr.model)
        t_ns = time.time_ns()
        T_ct = self.true_T_camera_target(self.truth_source())
        image = render_target(self.target, small, T_ct, None, rng=self._preview_rng,
                              formation=ImageFormation(ideal=True))
        return Frame(image, t_ns, -1)

    def close(self) -> None:
        self._closed = True
