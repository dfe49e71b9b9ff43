"""Derive the link capsules of ``planner.models`` from UR's collision meshes (run by hand).

Usage::

    git clone https://github.com/UniversalRobots/Universal_Robots_ROS2_Description /tmp/urd
    .venv/bin/python benchmarks/ur_link_capsules.py /tmp/urd ur5e ur10e ...

(the numbers in ``planner/models.py`` come from its release 2.4.5, commit 2221ec0).

Method. The arm of ``config/<model>/default_kinematics.yaml`` is built at all
joints zero, and every link's collision mesh (``meshes/<model>/collision/*.stl``,
as ``config/<model>/visual_parameters.yaml`` names it, placed with the
``<collision><origin>`` of ``urdf/ur_macro.xacro``) is moved into the DH frame
of its link (frame i moves with joint i; base = frame 0). Each link is covered
by capsules on fixed lines: the axis of its own joint, the axis of the next
joint, and for the upper arm and forearm the tube between them: lines
parallel to the DH x axis, spread over the mesh's extent along the joint axis
(the collision meshes are convex hulls of the two joint housings, slabs deeper
along the joint axis than wide, so ``ceil(depth / width) + 1`` lines). The
mesh surface is sampled every 3 mm (vertices included); every sample is
assigned to the nearest line; a capsule's segment spans the projections of its
samples on the line (a tube: from one joint axis to the other); then every
sample is assigned to the nearest segment and a capsule's radius is the
largest distance of its samples from the segment plus half the sampling
step, rounded up to the millimetre. The capsules bound the collision
mesh (a housing's capsule is up to one radius longer than the
housing along the joint axis).

Prints the ``_LINK_CAPSULES`` entries of ``planner/models.py``.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.kinematics import fk_frames  # noqa: E402
from planner.models import get_model  # noqa: E402

_SPACING_M = 0.003
_LINKS = ("base", "shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")


def _show(repo: str, path: str) -> bytes:
    return subprocess.run(
        ["git", "-C", repo, "show", f"HEAD:{path}"], capture_output=True, check=True
    ).stdout


def _stl_triangles(data: bytes) -> np.ndarray:
    """Triangles (T, 3, 3) [m] of an ASCII or binary STL file (mm files scaled)."""
    if data[:5] == b"solid" and b"facet" in data[:300]:
        rows = [line.split()[1:4] for line in data.decode().splitlines()
                if line.strip().startswith("vertex")]
        tri = np.array(rows, dtype=float).reshape(-1, 3, 3)
    else:
        n = int(np.frombuffer(data[80:84], np.uint32)[0])
        rec = np.frombuffer(data[84:84 + 50 * n], dtype=np.dtype(
            [("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
        tri = rec["v"].astype(float)
    return tri / 1000.0 if np.abs(tri).max() > 10 else tri


def _surface_points(tri: np.ndarray, spacing_m: float = _SPACING_M) -> np.ndarray:
    """Points (N, 3) on the triangles, no two neighbours farther apart than
    ``spacing_m`` (a barycentric grid on each triangle, vertices included)."""
    out = [tri.reshape(-1, 3)]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    for n in np.unique(np.ceil(edges / spacing_m).astype(int)):
        if n < 2:
            continue
        sel = tri[np.ceil(edges / spacing_m).astype(int) == n]
        i, j = np.mgrid[0:n + 1, 0:n + 1]
        keep = i + j <= n
        w = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=1) / n
        out.append(np.einsum("wk,tkc->twc", w, sel).reshape(-1, 3))
    return np.unique(np.round(np.concatenate(out), 6), axis=0)


def _transform(xyz, roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (f(x) for x in (roll, pitch, yaw) for f in (math.cos, math.sin))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rz @ Ry @ Rx, xyz
    return T


def meshes_in_dh_frames(repo: str, model: str) -> list[np.ndarray]:
    """Points (N, 3) [m] on the collision-mesh surfaces of links 0..6, each in
    its DH frame."""
    kin = yaml.safe_load(_show(repo, f"config/{model}/default_kinematics.yaml"))["kinematics"]
    off = yaml.safe_load(_show(repo, f"config/{model}/physical_parameters.yaml"))["offsets"]
    vis = yaml.safe_load(_show(repo, f"config/{model}/visual_parameters.yaml"))["mesh_files"]
    frames = {"base": np.eye(4)}
    for prev, name in zip(_LINKS, _LINKS[1:], strict=False):
        k = kin[name]
        frames[name] = frames[prev] @ _transform(
            [k["x"], k["y"], k["z"]], k["roll"], k["pitch"], k["yaw"])
    pi = math.pi
    collision = {
        "base": _transform([0, 0, 0], 0, 0, pi),
        "shoulder": _transform([0, 0, 0], 0, 0, pi),
        "upper_arm": _transform([0, 0, off["shoulder_offset"]], pi / 2, 0, -pi / 2),
        "forearm": _transform([0, 0, off["elbow_offset"]], pi / 2, 0, -pi / 2),
        "wrist_1": _transform([0, 0, vis["wrist_1"]["visual_offset"]], pi / 2, 0, 0),
        "wrist_2": _transform([0, 0, vis["wrist_2"]["visual_offset"]], 0, 0, 0),
        "wrist_3": _transform([0, 0, vis["wrist_3"]["visual_offset"]], pi / 2, 0, 0),
    }
    dh = fk_frames(get_model(model), np.zeros(6))
    out = []
    for i, name in enumerate(_LINKS):
        v = _surface_points(_stl_triangles(_show(repo, vis[name]["collision"]["mesh"]["path"])))
        M = np.linalg.inv(dh[i]) @ frames[name] @ collision[name]
        out.append(v @ M[:3, :3].T + M[:3, 3])
    return out


def _lines(model: str, i: int, mesh: np.ndarray) -> list[tuple[str, np.ndarray, np.ndarray]]:
    m = get_model(model)
    z = np.array([0.0, 0.0, 1.0])
    if i == 0:
        return [("base", np.zeros(3), z)]
    ca, sa = math.cos(m.alpha[i - 1]), math.sin(m.alpha[i - 1])
    Rt = np.array([[1, 0, 0], [0, ca, sa], [0, -sa, ca]])
    own = Rt @ -np.array([m.a[i - 1], 0.0, m.d[i - 1]])
    lines = [(f"joint {i} housing", own, np.array([0.0, sa, ca]))]
    if i < 6:
        lines.append((f"joint {i + 1} housing", np.zeros(3), z))
    if m.a[i - 1] != 0:
        lo, hi = mesh[:, 2].min(), mesh[:, 2].max()
        width = mesh[:, 1].max() - mesh[:, 1].min()
        n = math.ceil((hi - lo) / width) + 1
        for k in range(n):
            z = lo + (k + 0.5) * (hi - lo) / n
            name = "tube" if n == 1 else f"tube {k + 1}/{n}"
            lines.append((name, np.array([0.0, 0.0, z]), np.array([1.0, 0.0, 0.0])))
    return lines


def _segment_distance(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((v - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - v, axis=1)


def link_capsules(repo: str, model: str) -> list[tuple[int, str, np.ndarray, np.ndarray, float]]:
    """``(frame, part, a, b, radius)`` of every capsule of ``model`` [m]."""
    m = get_model(model)
    out = []
    for i, mesh in enumerate(meshes_in_dh_frames(repo, model)):
        lines = _lines(model, i, mesh)
        dist = np.stack([np.linalg.norm(np.cross(mesh - p, u), axis=1) for _, p, u in lines], 1)
        nearest = np.argmin(dist, axis=1)
        segments = []
        for k, (part, p, u) in enumerate(lines):
            if part.startswith("tube"):
                a_len = -m.a[i - 1]
                segments.append((part, p + min(0.0, a_len) * u, p + max(0.0, a_len) * u))
                continue
            t = (mesh[nearest == k] - p) @ u
            if len(t):
                segments.append((part, p + t.min() * u, p + t.max() * u))
        seg_dist = np.stack([_segment_distance(mesh, a, b) for _, a, b in segments], 1)
        nearest = np.argmin(seg_dist, axis=1)
        for k, (part, a, b) in enumerate(segments):
            if np.any(nearest == k):
                r_m = float(seg_dist[nearest == k, k].max()) + 0.5 * _SPACING_M
                r = math.ceil(1000 * r_m) / 1000
                out.append((i, part, np.round(a, 4) + 0.0, np.round(b, 4) + 0.0, r))
    return out


def main() -> None:
    repo, models = sys.argv[1], sys.argv[2:]
    for model in models:
        print(f'    "{model}": (')
        for i, part, a, b, r in link_capsules(repo, model):
            fa = ", ".join(f"{x:g}" for x in a)
            fb = ", ".join(f"{x:g}" for x in b)
            print(f'        ({i}, "{part}", ({fa}), ({fb}), {r:g}),')
        print("    ),")


if __name__ == "__main__":
    main()
