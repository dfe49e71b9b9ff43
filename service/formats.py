"""A camera pose in the forms users paste elsewhere: 4x4, UR pose, ROS tf."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from solver.problem import unknown_names
from solver.transforms import Array, quat_from_matrix, transform_to_pose


@dataclass(frozen=True)
class RosFrames:
    """The ROS frame names of handeye's frames (``output.ros_*_frame`` in a config).

    The defaults are ur_description's names (Universal_Robots_ROS2_Description,
    ``urdf/ur_macro.xacro``): ``base`` is the frame that matches the UR
    controller's Base coordinates (``base_link`` is REP-103 aligned and rotated
    pi about z against it); ``tool0`` is the all-zeros tool frame, UR's tool
    flange without a TCP offset, which is what ``getActualTCPPose`` reports with
    no TCP set (ur_description's ``flange`` frame is rotated against it:
    ``flange -> tool0`` is rpy ``(pi/2, 0, pi/2)``). With a ``tf_prefix`` in the
    robot's description, prefix these names the same way.
    """

    base: str = "base"
    flange: str = "tool0"
    camera: str = "camera_optical_frame"
    target: str = "calibration_target"

    def name(self, frame: str) -> str:
        """The ROS name of ``base``, ``flange``, ``camera`` or ``target``; others unchanged."""
        return {"base": self.base, "flange": self.flange, "camera": self.camera,
                "target": self.target}.get(frame, frame)

    def to_dict(self) -> dict[str, str]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict | None) -> RosFrames:
        """From ``{"base", "flange", "camera", "target"}`` (missing keys keep the defaults)."""
        fields = ("base", "flange", "camera", "target")
        return cls(**{k: str(v) for k, v in (d or {}).items() if k in fields and v})


def ros_frames_from_config(config) -> RosFrames:
    """The ``output.ros_*_frame`` names of a :class:`service.config.CellConfig`."""
    o = config.output
    return RosFrames(o.ros_base_frame, o.ros_flange_frame, o.ros_camera_frame,
                     o.ros_target_frame)


def ros_frames_of(result: dict) -> RosFrames:
    """The ROS frame names a result JSON was made with (``ros_frames``), else the defaults."""
    stored = result.get("ros_frames")
    return RosFrames.from_dict(stored if isinstance(stored, dict) else None)


def ros_static_tf(T_parent_child: Array, parent: str, child: str,
                  frames: RosFrames | None = None) -> str:
    """A ROS 2 ``static_transform_publisher`` command for ``T_parent_child``.

    ``parent`` and ``child`` are handeye's frame names (``base``, ``flange``,
    ``camera``, ``target``), written with their ROS names from ``frames``. The
    flag form (``--x --y --z --qx --qy --qz --qw --frame-id --child-frame-id``,
    ROS 2 Humble and later) publishes ``child``'s pose in ``parent``: ``p_parent =
    T_parent_child @ p_child``.
    """
    f = frames or RosFrames()
    T = np.asarray(T_parent_child, dtype=float)
    w, x, y, z = quat_from_matrix(T[:3, :3])
    px, py, pz = T[:3, 3]
    return (
        "ros2 run tf2_ros static_transform_publisher "
        f"--x {px:.6f} --y {py:.6f} --z {pz:.6f} "
        f"--qx {x:.9f} --qy {y:.9f} --qz {z:.9f} --qw {w:.9f} "
        f"--frame-id {f.name(parent)} "
        f"--child-frame-id {f.name(child)}"
    )


def pose_formats(T_parent_child: Array, parent: str, child: str,
                 frames: RosFrames | None = None) -> dict:
    """``{"matrix", "ur_pose", "ur_pose_polyscope", "ros_*"}`` of ``T_parent_child``."""
    f = frames or RosFrames()
    T = np.asarray(T_parent_child, dtype=float)
    p = transform_to_pose(T)
    return {
        "parent_frame": parent,
        "child_frame": child,
        "matrix": T.tolist(),
        "ur_pose": [float(v) for v in p],
        "ur_pose_polyscope": "p[" + ", ".join(f"{v:.6f}" for v in p) + "]",
        "ros_parent_frame": f.name(parent),
        "ros_child_frame": f.name(child),
        "ros_static_transform_publisher": ros_static_tf(T, parent, child, f),
    }


def mount_frames(setup: str) -> tuple[str, str]:
    """Parent frames of the camera and of the target for a setup."""
    return ("base", "flange") if setup == "eye_to_hand" else ("flange", "base")


def transform_formats(result: dict, frames: RosFrames | None = None) -> dict:
    """The camera pose of a result JSON in every format (parent = its mount).

    ``frames`` defaults to the result's own ``ros_frames`` (see :func:`ros_frames_of`).
    """
    x_name, _ = unknown_names(result["setup"])
    return pose_formats(np.asarray(result[x_name]), mount_frames(result["setup"])[0], "camera",
                        frames or ros_frames_of(result))


def result_pose_formats(result: dict, frames: RosFrames | None = None) -> dict:
    """``{"camera", "target"}``: both solved poses of a result JSON in every format."""
    f = frames or ros_frames_of(result)
    x_name, y_name = unknown_names(result["setup"])
    cam_parent, tgt_parent = mount_frames(result["setup"])
    return {
        "camera": pose_formats(np.asarray(result[x_name]), cam_parent, "camera", f),
        "target": pose_formats(np.asarray(result[y_name]), tgt_parent, "target", f),
    }


def format_matrix(T: Array, indent: str = "  ") -> str:
    return "\n".join(indent + " ".join(f"{v:11.6f}" for v in row) for row in np.asarray(T))
