"""Simulated-cell configs whose guesses are as given, far off the truth, or missing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from service.config import parse_config
from solver.problem import unknown_names
from solver.transforms import make_transform, rotvec_to_matrix
from tests.service.sim_fixtures import free_loopback_host

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def off_by(T: list, degrees: float, metres: float, axis: np.ndarray) -> list:
    """``T`` (4x4) with its rotation turned by ``degrees`` about ``axis`` and its origin
    moved by ``metres`` (both in the parent frame)."""
    T = np.asarray(T, dtype=float)
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    R = rotvec_to_matrix(np.radians(degrees) * a) @ T[:3, :3]
    d = np.cross(a, [0.3, -0.5, 0.8])
    t = T[:3, 3] + metres * d / np.linalg.norm(d)
    return make_transform(R, t).tolist()


def config_with_guess(tmp: Path, name: str, guess: str, degrees: float = 30.0,
                      metres: float = 0.2, **sim_overrides):
    """A sim config (fast time scale, own loopback address, output in ``tmp``) and its text.

    ``guess``: ``"given"`` keeps the config's guess, ``"none"`` removes it,
    ``"off"`` sets both unknowns ``degrees`` / ``metres`` off the simulated truth.
    """
    doc = yaml.safe_load((CONFIGS / name).read_text())
    doc["sim"]["time_scale"] = 20.0
    doc["robot"]["host"] = free_loopback_host()
    doc["output"]["dir"] = str(tmp / "runs")
    doc["sim"].update(sim_overrides)
    if guess == "none":
        doc.pop("guess", None)
    elif guess == "off":
        axes = ([1.0, 0.4, -0.2], [-0.3, 1.0, 0.5])
        doc["guess"] = {
            n: off_by(doc["sim"]["truth"][n], degrees, metres, np.asarray(ax))
            for n, ax in zip(unknown_names(doc["setup"]), axes, strict=True)
        }
    text = yaml.safe_dump(doc)
    return parse_config(doc, source=name), text
