"""Bodies of the cell as capsules, and their clearance from planes and spheres.

One model for every body: a capsule is the set of points within ``radius_m``
of a segment ``a``-``b``. A sphere is a capsule of zero length, a point one of
zero length and zero radius. The arm's links are the capsules of
:data:`planner.models.URModel.link_capsules` (bounding UR's collision meshes),
the camera body (eye-in-hand) and the target plate (eye-to-hand) ride on the
flange as capsules built here.

Clearances are signed distances [m], negative when the body is inside the
keep-out region:

- capsule vs plane ``n · p >= c``: ``min(n · a, n · b) - c - radius``
  (a segment's lowest point is one of its ends);
- capsule vs sphere (centre ``p``, radius ``R``): ``dist(p, segment) - radius - R``.

Frames: every array is in one frame, stated by the caller (base or flange) [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solver.transforms import Array


@dataclass(frozen=True)
class Capsules:
    """A set of ``N`` capsules (possibly batched over configurations).

    Attributes
    ----------
    a, b : ``(..., N, 3)`` segment ends [m].
    radius_m : ``(N,)`` radii [m].
    names : ``N`` names used in refusal messages.
    """

    a: Array
    b: Array
    radius_m: Array
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    def transformed(self, T: Array) -> Capsules:
        """The capsules moved by rigid transforms ``T`` ``(..., 4, 4)``: ends
        become ``(..., N, 3)`` (``T`` broadcast over the capsules)."""
        T = np.asarray(T, dtype=float)
        R, t = T[..., None, :3, :3], T[..., None, :3, 3]
        a = np.einsum("...ij,...j->...i", R, self.a) + t
        b = np.einsum("...ij,...j->...i", R, self.b) + t
        return Capsules(a, b, self.radius_m, self.names)

    @staticmethod
    def points(p: Array, names: tuple[str, ...]) -> Capsules:
        """Points ``(..., N, 3)`` as capsules of zero length and radius."""
        p = np.asarray(p, dtype=float)
        return Capsules(p, p, np.zeros(p.shape[-2]), names)

    @staticmethod
    def concat(parts: list[Capsules]) -> Capsules:
        """One set of the capsules of ``parts`` (ends with equal leading shape)."""
        parts = [c for c in parts if len(c)]
        return Capsules(
            np.concatenate([c.a for c in parts], axis=-2),
            np.concatenate([c.b for c in parts], axis=-2),
            np.concatenate([c.radius_m for c in parts]),
            tuple(n for c in parts for n in c.names),
        )


def segment_point_distance(a: Array, b: Array, p: Array) -> Array:
    """Distance [m] of point(s) ``p`` from segments ``a``-``b`` (broadcast, last axis 3)."""
    a, b, p = (np.asarray(v, dtype=float) for v in (a, b, p))
    ab = b - a
    den = np.maximum(np.sum(ab * ab, axis=-1), 1e-24)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / den, 0.0, 1.0)
    return np.linalg.norm(a + t[..., None] * ab - p, axis=-1)


def plane_clearance(capsules: Capsules, normal: Array, offset_m: float) -> Array:
    """Signed clearance ``(..., N)`` [m] of capsules from the plane ``n · p = c``,
    on the allowed side ``n · p >= c`` (``n`` a unit normal)."""
    n = np.asarray(normal, dtype=float)
    low = np.minimum(capsules.a @ n, capsules.b @ n)
    return low - float(offset_m) - capsules.radius_m


def sphere_clearance(capsules: Capsules, centre_m: Array, radius_m: float) -> Array:
    """Signed clearance ``(..., N)`` [m] of capsules from a sphere."""
    d = segment_point_distance(capsules.a, capsules.b, np.asarray(centre_m, dtype=float))
    return d - capsules.radius_m - float(radius_m)


@dataclass(frozen=True)
class ToolBodySizes:
    """Sizes of the bodies on the flange besides the arm.

    Attributes
    ----------
    camera_radius_m : radius of the camera body's capsule (eye-in-hand) [m].
    camera_length_m : the capsule's segment runs from the optical centre this
        far back along the optical axis (-z of the camera frame) [m]; the lens
        in front is covered by the radius.
    plate_thickness_m : thickness of the target plate (eye-to-hand) [m].
    plate_margin_m : how far the plate reaches beyond the printed pattern [m].
    plate_strip_radius_m : the plate is covered by parallel capsules (strips
        along its long side) whose in-plane half width is at most this [m].
    """

    camera_radius_m: float = 0.045
    camera_length_m: float = 0.1
    plate_thickness_m: float = 0.005
    plate_margin_m: float = 0.01
    plate_strip_radius_m: float = 0.02


def camera_capsule(T_mount_camera: Array, sizes: ToolBodySizes) -> Capsules:
    """The camera body as one capsule in the mount frame of ``T_mount_camera`` (4x4)."""
    T = np.asarray(T_mount_camera, dtype=float)
    a = T[:3, 3]
    b = a - float(sizes.camera_length_m) * T[:3, 2]
    return Capsules(a[None], b[None], np.array([float(sizes.camera_radius_m)]), ("camera body",))


def plate_capsules(outline_m: Array, sizes: ToolBodySizes) -> Capsules:
    """Capsules covering a rectangular plate around the printed pattern.

    Parameters
    ----------
    outline_m : (4, 3) corners of the printed pattern in order around it [m]
        (any frame; the capsules are in the same frame).
    sizes : plate thickness and margin; strips no wider than twice
        ``plate_strip_radius_m``.

    Every point of the plate (the outline grown by the margin, the thickness
    centred on the pattern plane) is inside one of the strips.
    """
    c = np.asarray(outline_m, dtype=float).reshape(4, 3)
    e1, e2 = c[1] - c[0], c[3] - c[0]
    if np.linalg.norm(e1) < np.linalg.norm(e2):
        e1, e2 = e2, e1
    w, h = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
    u, v = e1 / max(w, 1e-12), e2 / max(h, 1e-12)
    m = float(sizes.plate_margin_m)
    w, h = w + 2 * m, h + 2 * m
    origin = c[0] - m * u - m * v
    n = max(1, math.ceil(h / (2.0 * float(sizes.plate_strip_radius_m))))
    half = h / (2 * n)
    r = math.hypot(half, 0.5 * float(sizes.plate_thickness_m))
    offsets = (np.arange(n) + 0.5) * (h / n)
    a = origin + offsets[:, None] * v
    return Capsules(a, a + w * u, np.full(n, r), tuple(f"target plate strip {k}" for k in range(n)))
