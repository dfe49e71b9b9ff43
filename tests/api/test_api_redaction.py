"""The API returns no secret (issue 17, item 2): job records, events, the transform and
the audit of a replay come back with the API token and secret-named values redacted."""

from __future__ import annotations

import json

from service.redaction import REDACTED
from service.run.events import Event

from .server_fixtures import Cell, FakeOutcome, canned_result

TOKEN = "configured-token-for-redaction"


def leaky_runner(config, config_text, options, on_event, cancel):
    """A run whose events, error and result quote the token and a password."""
    assert TOKEN in config_text  # the runner gets the config as written
    on_event(Event("step", f"connecting with Authorization: Bearer {TOKEN}",
                   {"step": "connect", "password": "hunter2-hunter2"}))
    result = {**canned_result(config), "config": {"api": {"token": TOKEN}}}
    return FakeOutcome("succeeded", result, None, f"token={TOKEN}")


def test_job_records_events_and_transform_carry_no_secret(tmp_path, monkeypatch):
    monkeypatch.delenv("HANDEYE_TOKEN", raising=False)
    cell = Cell(tmp_path, runner=leaky_runner, token=TOKEN)
    job = cell.run()
    assert job["result"]["config"]["api"]["token"] == REDACTED
    assert job["error"] == f"token={REDACTED}"
    texts = [
        json.dumps(job),
        cell.client.get("/calibrations").text,
        cell.client.get(f"/calibrations/{job['id']}/events").text,
        cell.client.get("/transform").text,
        cell.client.post(f"/calibrations/{job['id']}/activate").text,
    ]
    for text in texts:
        assert TOKEN not in text and "hunter2-hunter2" not in text
    assert f"Bearer {REDACTED}" in texts[2]
