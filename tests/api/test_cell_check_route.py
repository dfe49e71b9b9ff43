"""POST /checks: the read-only pre-flight over REST, and no run starts while it runs."""

from __future__ import annotations

import pytest

from service.api.jobs import RobotBusyError

from .server_fixtures import FakeClock, sim_config


def test_a_run_cannot_start_while_a_cell_check_holds_the_robot(tmp_path):
    from service.api.jobs import JobManager
    from service.api.store import Store

    cfg, text = sim_config(tmp_path)
    jobs = JobManager(cfg, text, Store(tmp_path / "db.sqlite"), runner=None, clock=FakeClock())
    with jobs.holding_robot("a cell check"):
        with pytest.raises(RobotBusyError, match="a cell check is driving the robot"):
            jobs.start("calibrate")
        with pytest.raises(RobotBusyError), jobs.holding_robot("another check"):
            pass
    assert jobs.active_job_id is None
