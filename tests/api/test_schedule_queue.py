"""Schedules that don't starve: due runs wait for the robot in a bounded queue without
duplicates, oldest due first, and every due time is recorded in the schedule's history.

The REST app in process with a fake runner whose runs end when the test says so, and an
injected clock that only moves when told to."""

from __future__ import annotations

import pytest

from service.api.scheduler import MAX_QUEUED, validate_cron

from .exposition import samples
from .server_fixtures import Cell, FakeRunner

EVERY_5_MIN = "*/5 * * * *"


class Line:
    """A cell whose runs block until :meth:`finish`; schedules fired by moving the clock."""

    def __init__(self, tmp_path):
        self.cell = Cell(tmp_path, runner=FakeRunner(block=True))
        self.client = self.cell.client
        self.jobs = self.cell.jobs

    def put(self, name, cron=EVERY_5_MIN, mode="recalibrate", **body):
        r = self.client.put(f"/schedules/{name}", json={"cron": cron, "mode": mode, **body})
        assert r.status_code in (200, 201), r.text
        return r.json()

    def tick(self, dt_s: float = 0.0) -> list[dict]:
        self.cell.clock.advance(dt_s)
        return self.cell.app.state.scheduler.tick()

    def busy(self) -> str:
        """Start a manual run that holds the robot."""
        job_id = self.cell.start()
        assert self.cell.runner.started.wait(5)
        return job_id

    def finish(self) -> None:
        """Let the running job end, and block the next one again."""
        job_id = self.jobs.active_job_id
        assert job_id is not None
        self.cell.runner.release.set()
        self.jobs.wait(job_id, timeout_s=10)
        self.cell.runner.release.clear()

    def started(self) -> list[str]:
        """Schedules that started a job, oldest first."""
        items = self.client.get("/calibrations?limit=500").json()["items"]
        return [j["trigger"].removeprefix("schedule:") for j in reversed(items)
                if j["trigger"].startswith("schedule:")]

    def schedule(self, name) -> dict:
        return next(s for s in self.client.get("/schedules").json() if s["name"] == name)

    def history(self, name) -> list[dict]:
        r = self.client.get(f"/schedules/{name}/history")
        assert r.status_code == 200, r.text
        return r.json()

    def close(self) -> None:
        self.cell.finish()


@pytest.fixture
def line(tmp_path):
    ln = Line(tmp_path)
    yield ln
    ln.close()


def test_a_schedule_due_while_the_robot_is_busy_waits_and_runs_when_it_is_free(line):
    busy = line.busy()
    line.put("nightly")
    [queued] = line.tick(301)
    assert (queued["outcome"], queued["job_id"]) == ("queued", None)
    assert busy in queued["note"]
    assert line.schedule("nightly")["queued_due_at"] is not None
    line.finish()
    [started] = line.tick(1)
    assert started["outcome"] == "started" and started["job_id"] == line.jobs.active_job_id
    assert line.started() == ["nightly"]
    assert line.schedule("nightly")["queued_due_at"] is None


def test_a_schedule_due_again_while_queued_is_not_queued_twice(line):
    line.busy()
    line.put("nightly")
    line.tick(301)
    [again] = line.tick(300)
    assert again["outcome"] == "skipped" and "still queued" in again["note"]
    line.finish()
    line.tick(1)
    line.finish()
    assert line.tick(1) == []
    assert line.started() == ["nightly"]
    assert line.schedule("nightly")["skips"] == 1


def test_the_queue_is_bounded(line):
    line.busy()
    names = [f"s{k:02d}" for k in range(MAX_QUEUED + 1)]
    for name in names:
        line.put(name)
    outcomes = {f["name"]: f["outcome"] for f in line.tick(301)}
    assert [outcomes[n] for n in names] == ["queued"] * MAX_QUEUED + ["skipped"]
    assert "queue is full" in line.history(names[-1])[0]["note"]


def test_a_skip_for_a_full_queue_is_counted_under_a_help_text_that_names_it(line):
    line.busy()
    for k in range(MAX_QUEUED + 1):
        line.put(f"s{k:02d}")
    line.tick(301)
    text = line.client.get("/metrics").text
    assert samples(text)["handeye_schedule_skips_total"] == 1
    [help_line] = [ln for ln in text.splitlines()
                   if ln.startswith("# HELP handeye_schedule_skips_total ")]
    # every reason the scheduler skips a due time for
    for reason in ("queue was full", "still queued", "nothing active to verify"):
        assert reason in help_line, help_line


def test_two_schedules_due_in_the_same_minute_both_run_one_after_the_other(line):
    line.put("b-second")
    line.put("a-first")
    fired = {f["name"]: f["outcome"] for f in line.tick(301)}
    assert fired == {"a-first": "started", "b-second": "queued"}
    line.finish()
    [started] = line.tick(1)
    assert started["name"] == "b-second" and started["outcome"] == "started"
    assert line.started() == ["a-first", "b-second"]


def test_schedules_that_always_collide_take_turns(line):
    # both every 5 minutes, every run outlasts 5 minutes: the oldest due run goes next
    line.put("alpha")
    line.put("beta")
    line.tick(301)  # alpha starts, beta queued
    for _ in range(5):
        line.tick(300)  # both due again while a run holds the robot
        line.finish()
        line.tick(1)
    assert line.started() == ["alpha", "beta", "alpha", "beta", "alpha", "beta"]


def test_every_due_time_is_in_the_schedule_history(line):
    busy = line.busy()
    line.put("nightly")
    line.tick(301)
    line.tick(300)
    line.finish()
    line.tick(1)
    history = line.history("nightly")
    assert [h["outcome"] for h in history] == ["started", "skipped", "queued"]
    assert busy in history[2]["note"]
    assert history[0]["job_id"] == line.jobs.active_job_id
    assert history[0]["due_at"] == history[2]["due_at"]


def test_history_of_an_unknown_schedule_is_404(line):
    assert line.client.get("/schedules/none/history").status_code == 404


def test_a_schedule_disabled_while_queued_is_dropped(line):
    line.busy()
    line.put("nightly")
    line.tick(301)
    line.put("nightly", enabled=False)
    line.finish()
    assert line.tick(1) == []
    assert line.started() == []
    assert line.history("nightly")[0]["outcome"] == "dropped"


def test_a_deleted_schedule_leaves_the_queue(line):
    line.busy()
    line.put("nightly")
    line.tick(301)
    assert line.client.delete("/schedules/nightly").status_code == 204
    line.finish()
    assert line.tick(1) == []


def test_the_queue_survives_a_restart(tmp_path):
    first = Line(tmp_path)
    first.busy()
    first.put("nightly")
    first.tick(301)
    again = Line(tmp_path)  # the busy job is interrupted; the queued run is still due
    try:
        [started] = again.tick(1)
        assert started["name"] == "nightly" and started["outcome"] == "started"
    finally:
        again.close()
        first.close()


@pytest.mark.parametrize("cron", ["0 0 30 2 *", "0 0 31 4 *", "0 0 30-31 2 *"])
def test_a_cron_that_never_comes_due_is_422_naming_cron(line, cron):
    r = line.client.put("/schedules/x", json={"cron": cron})
    assert r.status_code == 422
    detail = r.json()["detail"][0]
    assert detail["loc"][-1] == "cron" and "never comes due" in detail["msg"]


def test_a_cron_on_the_29th_of_february_is_valid():
    assert validate_cron("0 0 29 2 *") == "0 0 29 2 *"


@pytest.mark.parametrize("cron", ["H * * * *", "*/0 * * * *", "0 0 * * 8", "1," * 150 + "2"])
def test_cron_validation_rejects_what_croniter_cannot_run(cron):
    with pytest.raises(ValueError):
        validate_cron(cron + ("" if cron.count(" ") == 4 else " * * * *"))
