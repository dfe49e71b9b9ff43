"""Where the dashboard shows a run's log in the archive (``archive.url``): archived with its
key, or waiting for its upload with the reason, in the run view and the history, and how
many logs wait in the header's archive pill.

A real headless Chromium against a real HTTP server whose runs are scripted
(:mod:`tests.browser.scripted_cell`); the archive is the session's real s3proxy, or an
address where nothing answers (an archive that is down).
"""

from __future__ import annotations

import httpx

from tests.browser.browser_fixtures import new_driver, open_with_token, screenshot, wait_for
from tests.browser.scripted_cell import TOKEN, ScriptedCell

WAIT_S = 60.0  # a deadline, not a measure: a loaded machine renders slowly

SHOWN = """
const row = document.querySelector(`#history-table tbody tr[data-id="${arguments[0]}"]`);
const cell = row && row.querySelector('td.archive');
const view = document.getElementById('run-archive');
const pill = document.getElementById('st-archive');
return {run: view.hidden ? null : view.textContent, run_state: view.dataset.archive || null,
        row: cell ? cell.textContent : null, row_state: cell ? cell.dataset.archive : null,
        pill: pill.hidden ? null : pill.textContent};"""


def _archived_cell(tmp_path, bucket: str) -> ScriptedCell:
    return ScriptedCell(tmp_path, cell={"id": "cell-dash"},
                        archive={"url": f"s3://{bucket}/runs", "connect_timeout_s": 1.0}).start()


def _run_seen(cell: ScriptedCell, want_state: str, run_says: str = "",
              pill_says: str = "", row_says: str = "") -> dict:
    """Open the dashboard, run one scripted calibration to its end (started through the API,
    the page follows it); what the page shows of its log once it says ``want_state`` (and
    its run view ``run_says``, the history row ``row_says`` and the header's pill
    ``pill_says``: the first upload attempt fails a moment after the run ends, and the
    history and the pill follow their own polls)."""
    driver = new_driver(1400, 1400)
    try:
        open_with_token(driver, cell.url, TOKEN)
        r = httpx.post(f"{cell.url}/calibrations", json={}, headers=cell.auth, timeout=30)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        wait_for(lambda: driver.execute_script("return currentJob") == job_id, "the page to "
                 "follow the run", WAIT_S)
        cell.runner.let_one_finish()
        seen = wait_for(lambda: (s := driver.execute_script(SHOWN, job_id))["run_state"]
                        == want_state and s["row_state"] == want_state
                        and run_says in (s["run"] or "") and pill_says in (s["pill"] or "")
                        and row_says in (s["row"] or "") and s, f"the log {want_state} in "
                        f"the run view and the history", WAIT_S)
        screenshot(driver, f"dashboard-archive-{want_state}")
        return {**seen, "job_id": job_id}
    finally:
        driver.quit()
        cell.stop()


def test_a_run_log_uploaded_to_the_archive_shows_its_key_in_the_run_view_and_the_history(
        s3_env, tmp_path):
    seen = _run_seen(_archived_cell(tmp_path, s3_env), "uploaded",
                     pill_says="every run log uploaded")
    key = f"runs/cell-dash/{seen['job_id']}/run-calibrate.mcap"
    assert seen["run"] == f"run log archived as s3://{s3_env}/{key}"
    assert seen["row"] == f"archived · {key}"
    assert seen["pill"] == "archive: every run log uploaded"


def test_a_run_log_waiting_for_an_archive_that_is_down_shows_why_and_the_backlog(
        s3_env, tmp_path, monkeypatch):
    from tests.s3_fixtures import free_port

    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{free_port()}")
    seen = _run_seen(_archived_cell(tmp_path, s3_env), "pending", "failed attempt",
                     "1 run log waits", row_says="(1 failed)")
    assert seen["run"].startswith(f"run log waits for its upload to s3://{s3_env}/runs/")
    assert "(1 failed attempt: " in seen["run"] and "store not reachable" in seen["run"]
    assert seen["row"] == "upload pending (1 failed)"
    assert seen["pill"] == "archive: 1 run log waits for upload"
