"""The run comes first: the threads serving HTTP run below the run's CPU priority, and a
run started from one of them keeps the service's own priority."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from service.api.jobs import JobManager
from service.api.priority import ThreadLauncher, lower_this_thread, thread_nice
from service.api.store import Store

from .lifecycle_fixtures import wait_children, write_cell_yaml
from .server_fixtures import FakeClock, FakeRunner, LiveServer, sim_config


def _in_a_thread(fn):
    out: list = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(30)
    return out[0]


def test_a_thread_lowers_its_own_priority():
    base = thread_nice()
    assert _in_a_thread(lambda: lower_this_thread(5)) == min(19, base + 5)


def test_lowering_by_zero_steps_changes_nothing():
    base = thread_nice()
    assert _in_a_thread(lambda: lower_this_thread(0)) == base


def test_a_launched_thread_keeps_the_launchers_priority():
    base = thread_nice()
    launcher = ThreadLauncher()
    seen: list[int] = []

    def from_a_lowered_thread() -> None:
        lower_this_thread(7)
        t = threading.Thread(target=lambda: seen.append(thread_nice()))
        launcher.start(t)
        t.join(10)

    _in_a_thread(from_a_lowered_thread)
    assert seen == [base]


def test_a_launch_that_fails_raises_in_the_caller():
    t = threading.Thread(target=lambda: None)
    t.start()
    t.join()
    with pytest.raises(RuntimeError, match="once"):
        ThreadLauncher().start(t)  # a thread can start only once


def test_a_run_started_from_a_lowered_http_thread_runs_at_the_service_priority(tmp_path):
    base = thread_nice()
    cfg, text = sim_config(tmp_path)
    seen: list[int] = []
    runner = FakeRunner()

    def recording_runner(*args):
        seen.append(thread_nice())
        return runner(*args)

    jobs = JobManager(cfg, text, Store(tmp_path / "db.sqlite"), runner=recording_runner,
                      clock=FakeClock())

    def start_lowered() -> str:
        lower_this_thread(10)
        return jobs.start("calibrate")

    job_id = _in_a_thread(start_lowered)
    assert jobs.wait(job_id, 30)["state"] == "succeeded"
    assert seen == [base]


def _nice_of(pid: int, tid: int) -> int:
    stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rpartition(")")[2].split()
    return int(stat[16])


@pytest.fixture(scope="module")
def live_server(tmp_path_factory):
    server = LiveServer(write_cell_yaml(tmp_path_factory.mktemp("priority"))).start()
    yield server
    server.stop()


def test_the_live_service_serves_http_ten_nice_steps_below_its_own(live_server):
    pid = live_server.proc.pid
    base = _in_a_thread(thread_nice)  # the server inherits this process's nice value
    assert _nice_of(pid, pid) == min(19, base + 10)  # the event loop is the main thread


def test_the_live_services_run_process_keeps_the_services_own_priority(live_server):
    base = _in_a_thread(thread_nice)
    warm = wait_children(live_server.proc.pid, "spawn_main")  # the next run's process
    assert [_nice_of(p, p) for p in warm] == [base]
