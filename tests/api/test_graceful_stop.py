"""SIGTERM / SIGINT stop the arm first, then end every event stream, then drain.

The real server (``serve``) drives the simulated controller through the real runner; the
test watches the arm on the controller's control channel (its simulated time, move count
and motion) while the server is signalled mid-move."""

from __future__ import annotations

import contextlib
import signal
import threading
import time

import httpx
import pytest

from service.run.simcell import SimCellError, sim_request

from .lifecycle_fixtures import cell_doc, iter_sse, kill_only, start_run, write_cell_yaml
from .server_fixtures import Cell, FakeRunner, LiveServer

pytestmark = pytest.mark.slow

# Simulated seconds from the signal until the arm is at rest. The stop itself takes
# ~0.2 s of simulated time (decelerating at 3 rad/s^2); before the fix the arm drove on for
# the server's whole 5 s graceful timeout and reached two more stations.
AT_REST_WITHIN_SIM_S = 2.0
TIME_SCALE = 1.0


class ArmWatch:
    """Polls the simulated controller (``status`` and ``truth``) until it goes away."""

    def __init__(self, host: str):
        self.host = host
        self.samples: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def sample(self) -> dict:
        """``t_s`` (simulated time), ``moves`` (moves begun), ``moving``: one consistent
        snapshot, and the wall time it was asked for."""
        wall = time.monotonic()
        status = sim_request({"cmd": "status"}, host=self.host, timeout_s=2.0)
        return {"t_s": status["t_s"], "moving": status["moving"], "moves": status["moves"],
                "wall": wall}

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.samples.append(self.sample())
            except (SimCellError, KeyError):
                return  # the controller has shut down
            time.sleep(0.01)

    def start(self) -> ArmWatch:
        self._thread.start()
        return self

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)
        self._stop.set()


@pytest.fixture(scope="module")
def stopped_mid_move(tmp_path_factory):
    """A served cell SIGTERMed while the arm drives to a station, with its stream open."""
    cell_yaml = write_cell_yaml(tmp_path_factory.mktemp("sigterm"), time_scale=TIME_SCALE)
    host = cell_doc(cell_yaml)["robot"]["host"]
    server = LiveServer(cell_yaml).start()
    try:
        job_id = start_run(server, n_poses=8, speed_scale=0.3)
        stream = iter_sse(f"{server.url}/calibrations/{job_id}/events")
        before = []
        for kind, data in stream:
            before.append((kind, data))
            if kind == "pose":
                break
        watch = ArmWatch(host)
        while True:  # until the move to the station is under way
            now = watch.sample()
            if now["moving"]:
                break
            time.sleep(0.005)
        watch.start()
        signalled_at = time.time()
        kill_only(server, signal.SIGTERM)
        after = []
        with contextlib.suppress(httpx.RemoteProtocolError):  # cut off without its end
            after.extend(stream)
        watch.join(30.0)
        code = server.proc.wait(timeout=30)
    finally:
        server.kill()
    yield {"job_id": job_id, "before": before, "after": after, "at_signal": now,
           "emitted_after": [k for k, d in after if k != "end" and d["t_s"] > signalled_at],
           "samples": [s for s in watch.samples if s["wall"] >= now["wall"]], "code": code,
           "log": server.log()}


def test_sigterm_ends_the_open_event_stream_with_end(stopped_mid_move):
    after = stopped_mid_move["after"]
    assert after and after[-1][0] == "end", after[-3:]
    assert after[-1][1]["id"] == stopped_mid_move["job_id"]


def test_sigterm_cancels_the_job_and_says_why(stopped_mid_move):
    end = stopped_mid_move["after"][-1][1]
    assert end["state"] == "cancelled", end
    assert "stopped (SIGTERM)" in end["error"] and "the arm was stopped" in end["error"]


def test_sigterm_stops_the_arm_before_it_reaches_another_station(stopped_mid_move):
    at_signal, samples = stopped_mid_move["at_signal"], stopped_mid_move["samples"]
    assert samples, "the controller was never seen after the signal"
    assert max(s["moves"] for s in samples) == at_signal["moves"], "a new move started"
    emitted = stopped_mid_move["emitted_after"]
    assert "detection" not in emitted and "pose" not in emitted, emitted


def test_sigterm_brings_the_arm_to_rest_at_once_in_simulated_time(stopped_mid_move):
    at_signal, samples = stopped_mid_move["at_signal"], stopped_mid_move["samples"]
    resting = [s for s in samples if not s["moving"]]
    assert resting, "the arm was still moving when the controller shut down"
    assert resting[0]["t_s"] - at_signal["t_s"] <= AT_REST_WITHIN_SIM_S
    assert not samples[-1]["moving"], "the arm moved again"


def test_sigterm_lets_the_server_exit_after_the_drain(stopped_mid_move):
    assert stopped_mid_move["code"] in (0, -signal.SIGTERM), stopped_mid_move["log"][-2000:]
    assert "timeout graceful shutdown exceeded" not in stopped_mid_move["log"]


# the same, in process (fake runner) --------------------------------------------------


def test_a_halted_service_refuses_new_runs_with_503(tmp_path):
    cell = Cell(tmp_path)
    cell.jobs.halt("the service was stopped (SIGTERM)")
    r = cell.client.post("/calibrations", json={})
    assert r.status_code == 503 and "stopped (SIGTERM)" in r.json()["detail"]


def test_halt_cancels_the_running_job_with_the_reason(tmp_path):
    cell = Cell(tmp_path, runner=FakeRunner(block=True))
    job_id = cell.start()
    assert cell.runner.started.wait(5)
    cell.jobs.halt("the service was stopped (SIGINT)")
    job = cell.wait(job_id)
    assert job["state"] == "cancelled"
    assert job["error"].startswith("the service was stopped (SIGINT); the arm was stopped")


def test_sigint_halts_the_jobs_before_uvicorn_starts_its_drain(tmp_path):
    import uvicorn

    from service.api.shutdown import StopFirstServer

    cell = Cell(tmp_path, runner=FakeRunner(block=True))
    job_id = cell.start()
    assert cell.runner.started.wait(5)
    server = StopFirstServer(uvicorn.Config(cell.app), cell.app)
    server.handle_exit(signal.SIGINT, None)
    assert server.should_exit and cell.jobs.stopping == "the service was stopped (SIGINT)"
    assert cell.wait(job_id)["state"] == "cancelled"
