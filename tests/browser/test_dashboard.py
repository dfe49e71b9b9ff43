"""The dashboard at ``/`` in a real headless Chromium, against the simulated cell.

One real service process (``serve``), the real runner and the simulated UR
controller; the browser clicks Calibrate, gives the token when asked, watches
the live frames and the progress, and reads the result, the history and the
drift plot. The test writes ``artifacts/dashboard-mid-run.png`` and
``artifacts/dashboard-result.png``.
"""

from __future__ import annotations

import re
import time

import httpx
import pytest
import yaml

from tests.api.server_fixtures import LiveServer, sim_doc
from tests.browser.browser_fixtures import (
    all_images_loaded,
    console_errors,
    new_driver,
    open_with_token,
    screenshot,
    wait_for,
)
from tests.service.sim_fixtures import free_loopback_host

# serial: the live view's frame count depends on the browser polling while the arm moves,
# which a loaded machine starves (seen failing beside other test sessions)
pytestmark = [pytest.mark.slow, pytest.mark.serial]

TOKEN = "dashboard-test-token-0123456789"
RUN_TIMEOUT_S = 240.0


def _wait(predicate, timeout_s: float, what: str):
    """:func:`wait_for` with the deadline first, as this file's calls read."""
    return wait_for(predicate, what, timeout_s)


@pytest.fixture(scope="module")
def dashboard_run(tmp_path_factory):
    """Drive one calibration from the dashboard; what the browser saw along the way."""
    from selenium.common.exceptions import NoAlertPresentException
    from selenium.webdriver.common.by import By

    tmp = tmp_path_factory.mktemp("dashboard")
    doc = sim_doc(tmp, token=TOKEN)
    doc["sim"]["time_scale"] = 5.0
    doc["robot"]["host"] = free_loopback_host()
    doc["plan"]["n_poses"] = 8
    doc["output"]["live"] = {"enabled": False}
    cfg = tmp / "cell.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    server = LiveServer(cfg).start()
    driver = new_driver()
    seen: dict = {"frames": set(), "moving_frames": set(), "poses": set()}
    try:
        driver.get(server.url + "/")
        _wait(lambda: "service" in driver.find_element(By.ID, "st-service").text
              and "…" not in driver.find_element(By.ID, "st-service").text, 20, "the status")
        seen["status_on_load"] = driver.find_element(By.ID, "st-service").text
        seen["confirm_default"] = driver.find_element(By.ID, "opt-confirm").is_selected()
        driver.find_element(By.ID, "btn-calibrate").click()

        def alert():
            try:
                return driver.switch_to.alert
            except NoAlertPresentException:
                return None

        prompt = _wait(alert, 10, "the token prompt")
        seen["prompt_text"] = prompt.text
        prompt.send_keys(TOKEN)
        prompt.accept()
        approve = driver.find_element(By.ID, "btn-approve")
        text = lambda d, i: d.find_element(By.ID, i).text  # noqa: E731
        # the first stage: the move home and the bootstrap, before anything moves
        _wait(approve.is_displayed, RUN_TIMEOUT_S, "the approve button of the first moves")
        seen["first_stage"] = {i: text(driver, i) for i in (
            "ap-stage", "ap-summary", "ap-home", "ap-bootstrap", "ap-countdown", "btn-approve")}
        time.sleep(2.5)  # the second browser joins later than the events it replays
        other = new_driver()
        seen["other"] = other
        open_with_token(other, server.url, TOKEN)
        other_approve = other.find_element(By.ID, "btn-approve")
        _wait(other_approve.is_displayed, 30, "the second browser's approve button")
        seen["countdown_later"] = text(driver, "ap-countdown")
        seen["other_first_event"] = other.execute_script(
            "const li = document.querySelector('#events li'); return li.textContent")
        job_id = other.execute_script("return currentJob")
        seen["first_event_time"] = other.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "fetch(arguments[0]).then(async (r) => { const reader = r.body.getReader();"
            " let buf = ''; while (!buf.includes('\\n\\n')) {"
            "  buf += new TextDecoder().decode((await reader.read()).value); }"
            " reader.cancel();"
            " const d = JSON.parse(buf.split('\\n').find(l => l.startsWith('data:')).slice(5));"
            " done(new Date(d.t_s * 1000).toLocaleTimeString()); });",
            f"/calibrations/{job_id}/events")
        approve.click()
        _wait(lambda: not other_approve.is_displayed()
              and "approved by another client" in text(other, "message"), 30,
              "the second browser told of the approval")
        seen["other_after_first"] = (text(other, "message"),
                                     other.find_element(By.ID, "message").get_attribute("class"))
        # the second stage: the plan, at home
        _wait(approve.is_displayed, RUN_TIMEOUT_S, "the approve button of the plan")
        seen["plan_stage"] = text(driver, "ap-stage")
        seen["live_at_plan"] = _wait(lambda: text(driver, "live-label") if text(
            driver, "live-label") != "no frames yet" else None, 10, "a live frame")
        seen["poses_before_approval"] = driver.find_element(By.ID, "pr-pose").text
        plan_loaded = ("const i = document.getElementById('plan-preview');"
                       "return i.complete && i.naturalWidth > 0")
        seen["plan_preview_loaded"] = _wait(lambda: driver.execute_script(plan_loaded), 20,
                                            "the contact sheet")
        seen["approval_shot"] = screenshot(driver, "dashboard-approval")
        driver.find_element(By.ID, "plan-preview").click()
        full = driver.find_element(By.ID, "sheet-full")
        _wait(lambda: full.is_displayed() and driver.execute_script(
            "const i = document.getElementById('sheet-full-img');"
            "return i.complete && i.naturalWidth > 0"), 10, "the full-size contact sheet")
        seen["sheet_full"] = driver.execute_script(
            "const i = document.getElementById('sheet-full-img');"
            "const p = document.getElementById('plan-preview');"
            "return [i.naturalWidth, i.getBoundingClientRect().width,"
            " p.getBoundingClientRect().width]")
        from selenium.webdriver.common.keys import Keys

        driver.find_element(By.TAG_NAME, "body").send_keys(Keys.ESCAPE)
        seen["sheet_closed"] = _wait(lambda: not full.is_displayed(), 5, "the sheet closed")
        approve.click()
        # the second browser still shows the plan's button when its approval loses the race
        other.execute_script(
            "approval = {stage: 'plan', deadline: Date.now() + 60000, mine: false};"
            "document.getElementById('btn-approve').hidden = false;"
            "document.getElementById('btn-approve').click();")
        deadline = time.monotonic() + RUN_TIMEOUT_S
        shot_taken = False
        while time.monotonic() < deadline:
            if "other_lost" not in seen and "approved by another client" in text(other,
                                                                                  "message"):
                seen["other_lost"] = (text(other, "message"), other.find_element(
                    By.ID, "message").get_attribute("class"), other_approve.is_displayed())
                other.quit()  # its frame polling costs the run's machine
                del seen["other"]
            live = driver.find_element(By.ID, "live")
            seq = live.get_attribute("data-seq")
            label = driver.find_element(By.ID, "live-label").text
            if seq:
                seen["frames"].add(seq)
                if label.startswith("moving"):
                    seen["moving_frames"].add(seq)
            pose = driver.find_element(By.ID, "pr-pose").text
            if pose:
                seen["poses"].add(pose)
            if not shot_taken and "pose 3 of" in pose and seq:
                seen["mid_run_shot"] = screenshot(driver, "dashboard-mid-run")
                shot_taken = True
            if driver.find_element(By.ID, "result").is_displayed():
                break
            time.sleep(0.05)
        _wait(lambda: driver.find_element(By.ID, "result").is_displayed(), 10, "the result")
        _wait(lambda: driver.find_elements(By.CSS_SELECTOR, "#history-table tbody tr"), 10,
              "the history")
        drift_loaded = ("const i = document.getElementById('drift-plot');"
                        "return i.complete && i.naturalWidth > 0")
        _wait(lambda: driver.execute_script(drift_loaded), 10, "the drift plot")
        seen["verdict"] = driver.find_element(By.ID, "res-verdict").text
        seen["matrix"] = driver.find_element(By.ID, "res-matrix").text
        seen["ur"] = driver.find_element(By.ID, "res-ur").text
        seen["ros"] = driver.find_element(By.ID, "res-ros").text
        seen["history"] = [r.text for r in driver.find_elements(
            By.CSS_SELECTOR, "#history-table tbody tr")]
        seen["events"] = driver.find_element(By.ID, "events").text
        seen["unloaded_images"] = all_images_loaded(driver)
        seen["console_errors"] = console_errors(driver)
        seen["result_shot"] = screenshot(driver, "dashboard-result")
        job_id = driver.execute_script(
            "return document.querySelector('#history-table tbody tr').dataset.id")
        seen["report"] = httpx.get(f"{server.url}/calibrations/{job_id}/report?replay=false",
                                   headers={"Authorization": f"Bearer {TOKEN}"}, timeout=120)
        yield seen
    finally:
        if "other" in seen:
            seen["other"].quit()
        driver.quit()
        server.stop()


def test_the_first_moves_are_approved_before_anything_moves_showing_what_moves(dashboard_run):
    first = dashboard_run["first_stage"]
    assert first["ap-stage"] == "approve the first moves (home and bootstrap)"
    assert first["btn-approve"] == "Approve first moves"
    assert first["ap-home"] == "the arm stands at home: no move home"
    assert first["ap-bootstrap"].startswith("bootstrap: 7 small moves about home")
    assert dashboard_run["plan_stage"] == "approve the plan"


def test_a_countdown_runs_to_the_approval_timeout(dashboard_run):
    def left_s(text: str) -> int:
        m = re.match(r"(\d+):(\d\d) left to approve \(run.approval_timeout_s\)", text)
        assert m, text
        return 60 * int(m.group(1)) + int(m.group(2))

    first, later = left_s(dashboard_run["first_stage"]["ap-countdown"]), left_s(
        dashboard_run["countdown_later"])
    assert 590 <= first <= 600  # run.approval_timeout_s: 600 s
    assert later < first


def test_the_browser_whose_approval_lost_says_approved_by_another_client(dashboard_run):
    message, kind = dashboard_run["other_after_first"]
    assert "approved by another client" in message and "bad" not in kind
    message, kind, button_shown = dashboard_run["other_lost"]
    assert "approved by another client" in message and "409" not in message
    assert "bad" not in kind and not button_shown


def test_a_replayed_event_shows_its_own_time_not_the_time_the_browser_joined(dashboard_run):
    assert dashboard_run["other_first_event"].startswith(dashboard_run["first_event_time"] + " ")


def test_the_contact_sheet_opens_full_size_on_a_click(dashboard_run):
    natural, shown, inline = dashboard_run["sheet_full"]
    assert natural == 1280 and shown == natural and inline < natural
    assert dashboard_run["sheet_closed"]


def test_the_live_label_says_at_home_while_the_plan_waits_at_home(dashboard_run):
    assert dashboard_run["live_at_plan"].startswith("at home")


def test_the_dashboard_loads_with_the_cell_status(dashboard_run):
    assert dashboard_run["status_on_load"].startswith("service ")


def test_calibrate_asks_for_the_token_once_and_starts_a_run(dashboard_run):
    assert "token" in dashboard_run["prompt_text"]
    assert dashboard_run["poses"], "no progress was shown"


def test_the_run_waits_for_approval_with_the_plan_s_contact_sheet(dashboard_run):
    assert dashboard_run["confirm_default"] is True
    assert "pose" not in dashboard_run["poses_before_approval"]
    assert dashboard_run["plan_preview_loaded"]


def test_the_live_view_updates_while_the_arm_moves(dashboard_run):
    assert len(dashboard_run["frames"]) >= 10
    assert len(dashboard_run["moving_frames"]) >= 3


def test_the_progress_counts_the_planned_poses(dashboard_run):
    assert any("of 8" in p for p in dashboard_run["poses"])


def test_the_result_shows_the_matrix_and_paste_ready_poses(dashboard_run):
    assert dashboard_run["verdict"] in ("ACCEPTED", "NOT ACCEPTED")
    rows = dashboard_run["matrix"].splitlines()
    assert len(rows) == 4 and rows[3].split() == ["0.000000", "0.000000", "0.000000", "1.000000"]
    assert dashboard_run["ur"].startswith("p[")
    assert "static_transform_publisher" in dashboard_run["ros"]


def test_the_history_lists_the_run(dashboard_run):
    assert any("calibrate" in row and "succeeded" in row for row in dashboard_run["history"])


def test_every_image_loads_and_the_page_logs_no_errors(dashboard_run):
    assert dashboard_run["unloaded_images"] == []
    # Chrome logs every 4xx answer to fetch() as an error; these are the API's own
    # answers the page handles (401 before the token is given; /transform is not asked
    # while none is active, so no 404). Anything else, a script error above all, fails.
    handled = ("status of 401",)
    errors = [e for e in dashboard_run["console_errors"] if not any(h in e for h in handled)]
    assert errors == []


def test_screenshots_are_written_for_a_person_to_look_at(dashboard_run):
    for key in ("approval_shot", "mid_run_shot", "result_shot"):
        assert dashboard_run[key].stat().st_size > 10_000


def test_the_run_s_report_is_served_as_one_html_page(dashboard_run):
    r = dashboard_run["report"]
    assert r.status_code == 200, r.text[:300]
    assert r.headers["content-type"].startswith("text/html")
    assert "Hand-eye calibration record" in r.text and 'src="data:image/png;base64,' in r.text
