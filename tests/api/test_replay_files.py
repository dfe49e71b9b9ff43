"""POST /replays opens only the service's own run logs (issue 17, item 3): a path
outside ``output.dir`` (after symlinks and ``..``), missing, or not an ``.mcap`` file
gets one and the same answer; uploads never choose where they are stored. Real MCAP
files, the real replay."""

from __future__ import annotations

import pytest

from service.api.files import NOT_A_RUN_LOG
from service.log.recording import RunRecorder
from service.log.replay import replay_run

from .server_fixtures import SIM_YAML, Cell

MCAP_HEAD = b"\x89MCAP0\r\n"


class Spy:
    """The real replay, recording which paths it was asked to open."""

    def __init__(self):
        self.paths = []

    def __call__(self, path, tolerance=None):
        self.paths.append(path)
        return replay_run(path)


@pytest.fixture
def cell(tmp_path):
    spy = Spy()
    c = Cell(tmp_path, replay=spy)
    c.spy = spy
    c.runs = tmp_path / "runs"
    c.runs.mkdir()
    return c


def write_log(path):
    rec = RunRecorder(path, config_text=SIM_YAML.read_text(), software_version="test")
    rec.log_event("step", "a run that captured nothing")
    rec.close()
    return path


def replay(cell, mcap_path):
    return cell.client.post("/replays", json={"mcap_path": mcap_path})


def hostile_paths(tmp_path, runs):
    outside = write_log(tmp_path / "outside.mcap")
    (runs / "link.mcap").symlink_to(outside)
    (runs / "dir.mcap").mkdir()
    (runs / "notes.txt").write_text("not a log")
    (runs / "sim-controller.log").write_text("log")
    return {
        "/etc/shadow": "/etc/shadow",
        "/etc/nonexistent": "/etc/nonexistent",
        "an MCAP outside output.dir": str(outside),
        "a .. escape": str(runs / ".." / "outside.mcap"),
        "a relative .. escape": "../outside.mcap",
        "a symlink out of output.dir": str(runs / "link.mcap"),
        "output.dir itself": str(runs),
        "a directory named .mcap": str(runs / "dir.mcap"),
        "a text file in output.dir": str(runs / "notes.txt"),
        "a missing log in output.dir": str(runs / "gone.mcap"),
        "a NUL byte": str(runs) + "/x\x00.mcap",
        "/": "/",
    }


def test_every_path_that_is_not_a_run_log_of_the_service_gets_the_same_answer(cell, tmp_path):
    answers = {}
    for name, path in hostile_paths(tmp_path, cell.runs).items():
        r = replay(cell, path)
        answers[name] = (r.status_code, r.json())
    status, body = answers["/etc/nonexistent"]
    assert (status, body["detail"][0]["loc"], body["detail"][0]["msg"]) == (
        422, ["body", "mcap_path"], NOT_A_RUN_LOG)
    assert answers == {name: (status, body) for name in answers}
    assert cell.spy.paths == []


def test_a_run_log_under_output_dir_is_replayed(cell):
    log = write_log(cell.runs / "job1" / "run.mcap")
    r = replay(cell, str(log))
    assert cell.spy.paths == [log.resolve()]
    assert NOT_A_RUN_LOG not in r.text
    assert "holds no frames" in r.text  # the real replay opened and read it


@pytest.mark.parametrize("given", ["job1/run.mcap", "runs/job1/run.mcap"])
def test_a_run_log_may_be_named_relative_to_output_dir_or_the_service(cell, given,
                                                                      monkeypatch):
    log = write_log(cell.runs / "job1" / "run.mcap")
    monkeypatch.chdir(cell.tmp_path)
    replay(cell, given)
    assert cell.spy.paths == [log.resolve()]


def test_a_symlink_within_output_dir_is_followed_to_its_real_path(cell):
    log = write_log(cell.runs / "job1" / "run.mcap")
    (cell.runs / "latest.mcap").symlink_to(log)
    replay(cell, str(cell.runs / "latest.mcap"))
    assert cell.spy.paths == [log.resolve()]


def test_a_job_mcap_path_is_accepted_back(tmp_path):
    c = Cell(tmp_path, replay=Spy())
    job = c.run()
    r = c.client.post("/replays", json={"mcap_path": job["mcap_path"]})
    assert NOT_A_RUN_LOG not in r.text
    assert r.status_code == 422  # the fake runner's placeholder is no real log


@pytest.mark.parametrize("filename", ["..", "a/..", "../../etc/x.mcap", "a\\..\\b.mcap", ".",
                                      "x" * 300 + ".mcap"])
def test_an_upload_named_like_a_path_is_422_naming_the_file(cell, filename):
    r = cell.client.post("/replays", files={"file": (filename, MCAP_HEAD)})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "file"]
    assert cell.spy.paths == []


def test_an_upload_is_stored_under_a_fixed_name_outside_output_dir(cell):
    content = write_log(cell.tmp_path / "mine.mcap").read_bytes()
    r = cell.client.post("/replays", files={"file": ("mine.mcap", content)})
    assert "holds no frames" in r.text
    [path] = cell.spy.paths
    assert path.name == "upload.mcap" and not path.is_relative_to(cell.runs)
