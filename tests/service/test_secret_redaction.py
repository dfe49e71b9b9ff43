"""Secrets never leave the service (issue 17, item 2): the API token in a config is
redacted in every run log (read back from real MCAP files), in exports, API answers
and log records."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from service.config import parse_config
from service.log import recording
from service.log.logreader import read_run
from service.log.recording import CONFIG_ATTACHMENT, RUN_METADATA, RunRecorder
from service.log.replay import export_run
from service.redaction import (
    REDACTED,
    install_log_redaction,
    redact,
    redact_text,
    redact_yaml_text,
)

from .test_recording import INTR, _log_frames

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "line7-Zq8v2LrT0kenValue"
SIM_WITH_TOKEN = (ROOT / "configs" / "sim.yaml").read_text().replace(
    "  token: null", f"  token: {TOKEN}", 1)


def _record(path: Path, config_text: str = SIM_WITH_TOKEN, frames: int = 0) -> Path:
    rec = RunRecorder(path, config_text=config_text, software_version="0.1.0",
                      metadata={"run_id": "r1", "api_token": TOKEN})
    rec.log_event("connect", f"connecting with Authorization: Bearer {TOKEN}",
                  data={"password": "hunter2-secret", "n_poses": 4})
    if frames:
        _log_frames(rec, frames)
    rec.log_result({"setup": "eye_to_hand", "secret": TOKEN})
    rec.close()
    return path


def test_the_config_holds_the_token_before_it_is_logged():
    assert f"token: {TOKEN}" in SIM_WITH_TOKEN


def test_a_run_log_holds_no_byte_of_the_api_token(tmp_path):
    path = _record(tmp_path / "run.mcap")
    assert TOKEN.encode() not in path.read_bytes()
    assert b"hunter2-secret" not in path.read_bytes()


def test_the_logged_config_metadata_and_attachment_are_redacted(tmp_path):
    path = _record(tmp_path / "run.mcap")
    with path.open("rb") as f:
        reader = make_reader(f)
        [meta] = [m for m in reader.iter_metadata() if m.name == RUN_METADATA]
        [attachment] = [a for a in reader.iter_attachments() if a.name == CONFIG_ATTACHMENT]
    for text in (meta.metadata["config_yaml"], attachment.data.decode()):
        assert yaml.safe_load(text)["api"]["token"] == REDACTED
    assert meta.metadata["api_token"] == REDACTED
    assert meta.metadata["run_id"] == "r1"


def test_the_logged_config_keeps_everything_but_the_secret(tmp_path):
    log = read_run(_record(tmp_path / "run.mcap"))
    assert log.config_text == SIM_WITH_TOKEN.replace(f"token: {TOKEN}", f"token: '{REDACTED}'")
    assert parse_config(yaml.safe_load(log.config_text)).api.token == REDACTED


def test_logged_events_and_results_are_redacted(tmp_path):
    log = read_run(_record(tmp_path / "run.mcap"))
    assert log.events[0]["message"] == f"connecting with Authorization: Bearer {REDACTED}"
    assert log.events[0]["data"] == {"password": REDACTED, "n_poses": 4}
    assert log.result["secret"] == REDACTED


@pytest.fixture
def old_log(tmp_path, monkeypatch) -> Path:
    """A run log as written before redaction: the token verbatim in it."""
    monkeypatch.setattr(recording, "redact_yaml_text", lambda text: text)
    monkeypatch.setattr(recording, "redact", lambda value: value)
    monkeypatch.setattr(recording, "redact_text", lambda text: text)
    path = _record(tmp_path / "old.mcap", frames=3)
    monkeypatch.undo()
    assert TOKEN.encode() in path.read_bytes()
    return path


def test_an_old_log_with_the_token_reads_back_without_it(old_log):
    log = read_run(old_log)
    assert TOKEN not in log.config_text
    assert TOKEN not in repr(log.metadata)


def test_handeye_export_of_an_old_log_writes_no_secret(old_log, tmp_path):
    out = export_run(old_log, tmp_path / "dataset")
    written = b"".join(p.read_bytes() for p in out.parent.rglob("*") if p.is_file())
    assert b"images/000.png" in written  # the export itself worked
    assert TOKEN.encode() not in written


# redaction rules ------------------------------------------------------------------


@pytest.mark.parametrize("text,kept", [
    ("api:\n  token: abcdefgh  # comment\n  db_path: x\n", "  # comment\n  db_path: x\n"),
    ("camera:\n  password: \"pa ss # word\"\n", "camera:\n"),
    ("api: {token: abcdefgh, db_path: x}\n", "db_path: x"),
    ("api:\n  token: |\n    abcdefgh\n    ijklmnop\n  db_path: x\n", "  db_path: x\n"),
    ("- client_secret: abcdefgh\n", "- client_secret"),
])
def test_yaml_secrets_are_redacted_keeping_the_rest(text, kept):
    out = redact_yaml_text(text)
    assert "abcdefgh" not in out and "pa ss" not in out and "ijklmnop" not in out
    assert kept in out
    assert REDACTED in out


def test_yaml_values_that_are_not_secrets_stay():
    text = "api:\n  read_requires_token: true\n  token: null\n  max_body_bytes: 1024\n"
    assert redact_yaml_text(text) == text


def test_a_short_secret_is_redacted_even_where_it_appears_elsewhere():
    out = redact_yaml_text("api:\n  token: ab\nname: ab\n")
    assert yaml.safe_load(out) == {"api": {"token": REDACTED}, "name": "ab"}


def test_redact_hides_secret_keys_at_any_depth():
    doc = {"a": [{"api_key": "k-123456"}], "token": None, "read_requires_token": True}
    assert redact(doc) == {"a": [{"api_key": REDACTED}], "token": None,
                           "read_requires_token": True}


def test_redact_text_hides_pairs_and_bearer_credentials():
    out = redact_text('token=abc123 "password": "x y" Authorization: Bearer abc.def')
    assert out == f'token={REDACTED} "password": "{REDACTED} y" Authorization: Bearer {REDACTED}'


def test_log_records_never_carry_a_registered_secret(caplog):
    from service.redaction import register_secret

    register_secret(TOKEN)
    install_log_redaction()
    with caplog.at_level(logging.INFO, logger="handeye.test"):
        logging.getLogger("handeye.test").info("started with %s", TOKEN)
        logging.getLogger("handeye.test").info("config token: %s", "other-secret-1")
    assert TOKEN not in caplog.text and "other-secret-1" not in caplog.text
    assert caplog.text.count(REDACTED) == 2


def _access_line(*args) -> str:
    """One line as uvicorn's access log formats it (it unpacks the record's arguments)."""
    from uvicorn.logging import AccessFormatter

    install_log_redaction()
    record = logging.getLogRecordFactory()(
        "uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d', args, None)
    return AccessFormatter("%(client_addr)s - %(request_line)s %(status_code)s",
                           use_colors=False).format(record)


def test_the_access_log_formats_under_redaction():
    line = _access_line("127.0.0.1:5000", "GET", "/health", "1.1", 200)
    assert line == '127.0.0.1:5000 - GET /health HTTP/1.1 200 OK'


def test_a_secret_in_an_access_log_line_is_redacted():
    from service.redaction import register_secret

    register_secret(TOKEN)
    line = _access_line("127.0.0.1:5000", "GET", f"/health?token={TOKEN}", "1.1", 200)
    assert TOKEN not in line and line.startswith("127.0.0.1:5000 - GET /health?token=")


def test_the_run_log_intrinsics_are_unaffected(tmp_path):
    log = read_run(_record(tmp_path / "run.mcap", frames=2))
    assert log.intrinsics.width == INTR.width and len(log.samples) == 2
