"""One confirmed calibration on the simulated UR controller, shared by every report test.

The run (real ur_rtde against the simulated controller, about half a minute) is made
once per test session (:func:`tests.session_runs.once_per_session`):
:func:`confirmed_sim_run` is registered in ``tests/conftest.py``, so the service,
archive and browser report tests read the same log.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import yaml

from tests.session_runs import once_per_session

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
APPROVER = "operator at the terminal (user qe)"


def _confirmed_run(folder: Path) -> dict:
    from service.config import parse_config
    from service.run.events import Approval
    from service.run.runner import RunOptions, run_calibration
    from tests.service.sim_fixtures import free_loopback_host

    doc = yaml.safe_load((CONFIGS / "sim.yaml").read_text())
    doc["sim"]["time_scale"] = 20.0
    doc["sim"]["faults"] = {"target_hidden_at_poses": [2]}
    doc["robot"]["host"] = free_loopback_host()
    doc["output"]["dir"] = str(folder / "runs")
    doc["output"]["live"] = {"enabled": False}
    out = run_calibration(parse_config(doc, source="sim.yaml"), yaml.safe_dump(doc),
                          RunOptions(n_poses=6, approve=lambda plan, preview: Approval(
                              True, by=APPROVER)), lambda ev: None, threading.Event())
    assert out.state == "succeeded", out.error
    return {"mcap_path": str(out.mcap_path)}


@pytest.fixture(scope="session")
def confirmed_sim_run(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """The run log of a calibration approved by :data:`APPROVER`, with the target hidden
    at pose 2 (one rejected sample). Read it only: every reader gets the same file."""
    run = once_per_session(tmp_path_factory, worker_id, "report-sim", _confirmed_run)
    return Path(run["mcap_path"])
