"""The README's demo run, shared by the tests that read it: ``handeye calibrate --json
--n-poses 12`` on the simulated cell (configs/sim.yaml at time scale 20), made once per
test session (:func:`tests.session_runs.once_per_session`); registered in
``tests/conftest.py``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.session_runs import once_per_session

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _demo_run(folder: Path) -> dict:
    from tests.service.sim_fixtures import free_loopback_host

    doc = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    doc["sim"]["time_scale"] = 20.0
    doc["robot"]["host"] = free_loopback_host()
    cfg_path = folder / "sim.yaml"
    cfg_path.write_text(yaml.safe_dump(doc))
    r = subprocess.run(
        [sys.executable, "-m", "service.cli", "calibrate", "--config", str(cfg_path),
         "--out", str(folder / "runs"), "--json", "--n-poses", "12"],
        capture_output=True, text=True, timeout=280,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return {"out": json.loads(r.stdout), "config_path": str(cfg_path)}


@pytest.fixture(scope="session")
def demo_sim_run(tmp_path_factory: pytest.TempPathFactory, worker_id: str):
    """``(the run's --json answer, its config, the folder of the config and the runs)``.
    Read it only: every reader gets the same files."""
    from service.config import load_config

    run = once_per_session(tmp_path_factory, worker_id, "demo-sim", _demo_run)
    cfg_path = Path(run["config_path"])
    return run["out"], load_config(cfg_path), cfg_path.parent
