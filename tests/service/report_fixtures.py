"""One confirmed calibration on the simulated UR controller, shared by every report test.

The run (real ur_rtde against the simulated controller, about half a minute) is made
once per test session: :func:`confirmed_sim_run` is registered in ``tests/conftest.py``,
so the service, archive and browser report tests read the same log. Under pytest-xdist
the first worker to need it makes it in the session's shared temporary folder while
the other waits on a lock, and both read it, so its readers need not share a worker.
"""

from __future__ import annotations

import contextlib
import fcntl
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
APPROVER = "operator at the terminal (user qe)"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created), held while the block runs."""
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def make_confirmed_run(folder: Path) -> Path:
    """Run the confirmed calibration with its output in ``folder``; the path of its log."""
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
    return Path(out.mcap_path)


@pytest.fixture(scope="session")
def confirmed_sim_run(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """The run log of a calibration approved by :data:`APPROVER`, with the target hidden
    at pose 2 (one rejected sample). Read it only: every reader gets the same file."""
    if worker_id == "master":  # not under xdist
        return make_confirmed_run(tmp_path_factory.mktemp("report-sim"))
    shared = tmp_path_factory.getbasetemp().parent  # this session's, common to its workers
    made = shared / "report-sim.path"
    with _locked(shared / "report-sim.lock"):
        if not made.exists():
            folder = shared / "report-sim"
            folder.mkdir(exist_ok=True)
            made.write_text(str(make_confirmed_run(folder)))
    return Path(made.read_text())
