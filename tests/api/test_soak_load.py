"""Short versions of the soak and load benchmarks (benchmarks/service_lifecycle.py): runs in a
row leave no growth in the server's open files, threads or children; many readers during a
run see no errors. Resource counts only, no timing. The real server on the simulated cell."""

from __future__ import annotations

import pytest

from .lifecycle_fixtures import soak, watched_run, write_cell_yaml
from .server_fixtures import LiveServer

pytestmark = pytest.mark.slow

N_RUNS = 3
FD_SLACK = 4  # a connection of the test's own or a log file being rotated
THREAD_SLACK = 2  # e.g. an idle worker thread of the server's pool
N_READERS = 10


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = LiveServer(write_cell_yaml(tmp_path_factory.mktemp("soak"))).start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def soaked(server):
    return soak(server, N_RUNS, n_poses=3)


def test_runs_in_a_row_all_succeed(soaked):
    assert [r.state for r in soaked] == ["succeeded"] * N_RUNS


def test_runs_in_a_row_leave_no_growth_in_open_files(soaked):
    fds = [r.stats.fds for r in soaked]
    assert max(fds[1:]) <= fds[0] + FD_SLACK, fds


def test_runs_in_a_row_leave_no_growth_in_threads(soaked):
    threads = [r.stats.threads for r in soaked]
    assert max(threads[1:]) <= threads[0] + THREAD_SLACK, threads


def test_every_run_ends_the_child_processes_it_started(soaked):
    assert [r.left for r in soaked] == [[]] * N_RUNS, [r.left for r in soaked]


def test_between_runs_one_run_process_waits_warm_for_the_next(soaked):
    warm = [sum("spawn_main" in c for c in r.children) for r in soaked]
    assert warm == [1] * N_RUNS, [r.children for r in soaked]


def test_runs_in_a_row_leave_no_growth_in_child_processes(soaked):
    children = [r.stats.children for r in soaked]
    assert max(children[1:]) <= children[0], [r.children for r in soaked]


def test_readers_during_a_run_see_no_errors_and_the_same_end(server, soaked):
    watched = watched_run(server, N_READERS, n_poses=3)
    assert watched.errors == []
    assert watched.job["state"] == "succeeded"
    assert len(watched.ends) == (N_READERS + 1) // 2
    assert all(e == {"id": watched.job["id"], "state": "succeeded", "error": None}
               for e in watched.ends), watched.ends


def test_the_server_log_records_each_run_start_and_no_logging_error(server, soaked):
    log = server.log()
    assert "--- Logging error ---" not in log
    assert log.count('"POST /calibrations HTTP/1.1" 202') >= N_RUNS


def test_the_access_log_leaves_out_successful_reads(server, soaked):
    assert '"GET /calibrations/' not in server.log()
