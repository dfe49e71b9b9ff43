"""What the dashboard tells the operator is true: a verify is judged by its drift, a queued
run is shown and every new job starts on a clean screen, an end states its cause, the 1-sigma
is shown on one basis beside the plan's prediction, a restart of the service is shown and
recovered from, the event log is for an operator, and activating an older calibration asks.

A real headless Chromium against a real HTTP server; the runs are scripted
(:mod:`tests.browser.scripted_cell`) so the test decides when each one ends.
"""

from __future__ import annotations

import time

import httpx
import pytest

from tests.browser.browser_fixtures import new_driver, open_with_token, screenshot, wait_for
from tests.browser.scripted_cell import TOKEN, ScriptedCell

WAIT_S = 60.0  # a deadline, not a measure: a loaded machine renders slowly

VISIBLE_IMAGES_NOT_LOADED = (
    "return [...document.images].filter(i => i.offsetParent !== null"
    " && !(i.complete && i.naturalWidth > 0)).map(i => i.id);"
)
# the width the event log's list numbers need, against the room the list gives them
MARKER_ROOM = """
const ol = document.getElementById('events');
const probe = document.createElement('span');
probe.style.font = getComputedStyle(ol).font;
probe.style.position = 'absolute';
probe.textContent = '300. ';
document.body.appendChild(probe);
const need = probe.getBoundingClientRect().width;
probe.remove();
return [need, parseFloat(getComputedStyle(ol).paddingLeft)];
"""


def _wait(predicate, what: str, timeout_s: float = WAIT_S):
    return wait_for(predicate, what, timeout_s)


@pytest.fixture(scope="module")
def seen(tmp_path_factory):
    """One session at the dashboard: two calibrations, a scheduled verify queued behind
    the first, an activation of the older calibration, a cancel and a restart."""
    from selenium.common.exceptions import NoAlertPresentException
    from selenium.webdriver.common.by import By

    cell = ScriptedCell(tmp_path_factory.mktemp("truth")).start()
    driver = new_driver(1400, 1600)
    out: dict = {}

    def el(i):
        return driver.find_element(By.ID, i)

    def text(i):
        return el(i).text

    def alert():
        try:
            return driver.switch_to.alert
        except NoAlertPresentException:
            return None

    def press(i):
        # the page's own click handler, without a pointer: the header's pills may re-wrap and
        # move the button between where the pointer aims and where it lands
        driver.execute_script("arguments[0].click()", el(i))

    def history_rows():
        # read in one script: a refresh in between cannot leave stale rows
        return driver.execute_script(
            "return Object.fromEntries([...document.querySelectorAll('#history-table tbody tr')]"
            ".map(tr => [tr.dataset.id, tr.innerText.replace(/\\s+/g, ' ')]))")

    def job_info_has(words):
        return el("job-info").is_displayed() and words in text("job-info")

    try:
        open_with_token(driver, cell.url, TOKEN)
        _wait(lambda: text("st-service").startswith("service "), "the status")
        time.sleep(0.5)
        out["placeholder_before_frames"] = el("live-empty").is_displayed()
        out["images_not_loaded_on_load"] = driver.execute_script(VISIBLE_IMAGES_NOT_LOADED)

        # a manual calibration; a schedule comes due while it runs
        el("opt-confirm").click()
        el("btn-calibrate").click()
        _wait(lambda: job_info_has("manual") and el("plan-info").is_displayed(), "the first job")
        first_id = driver.execute_script("return currentJob")
        _wait(lambda: len(driver.find_elements(By.CSS_SELECTOR, "#events li")) >= 15, "the log")
        out["job_info_manual"] = text("job-info")
        out["plan_info"] = text("plan-info")
        out["events"] = text("events")
        out["marker_room"] = driver.execute_script(MARKER_ROOM)
        r = httpx.put(f"{cell.url}/schedules/nightly", headers=cell.auth,
                      json={"cron": "* * * * *", "mode": "verify", "enabled": True})
        assert r.status_code in (200, 201), r.text
        cell.clock.advance(61)
        cell.app.state.scheduler.tick()
        _wait(lambda: el("queued").is_displayed(), "the queued run")
        _wait(lambda: "queued" in driver.find_element(
            By.CSS_SELECTOR, "#schedule-table tr[data-name=nightly] .next").text,
            "the queued schedule's row")
        out["queued"] = text("queued")
        out["schedule_row_queued"] = driver.find_element(
            By.CSS_SELECTOR, "#schedule-table tr[data-name=nightly] .next").text

        cell.runner.let_one_finish()
        _wait(lambda: el("result").is_displayed(), "the first result")
        out["calibrate_verdict"] = text("res-verdict")
        out["calibrate_paste_shown"] = el("res-paste").is_displayed()
        out["sigma"] = text("res-sigma") + " " + text("res-sigma-predicted")
        out["sigma_arm"] = text("res-sigma-arm") + " " + text("res-sigma-arm-detail")

        # the queued verify starts: a clean screen, its trigger, no longer queued
        cell.app.state.scheduler.tick()
        _wait(lambda: job_info_has("schedule nightly"), "the scheduled job")
        out["job_info_scheduled"] = text("job-info")
        out["result_shown_during_the_next_job"] = el("result").is_displayed()
        out["banner_during_the_next_job"] = el("message").is_displayed() and text("message")
        out["queued_during_the_next_job"] = el("queued").is_displayed()
        next_run = httpx.get(f"{cell.url}/schedules", headers=cell.auth).json()[0]["next_run_at"]
        out["next_run_api"] = next_run
        out["schedule_row_next"] = _wait(lambda: (lambda t: "queued" not in t and t)(
            driver.find_element(By.CSS_SELECTOR,
                                "#schedule-table tr[data-name=nightly] .next").text),
            "the schedule's next run")
        out["next_run_page"] = driver.execute_script(
            f"return new Date('{next_run}').toLocaleString()")
        cell.runner.let_one_finish()
        _wait(lambda: el("result").is_displayed(), "the verify result")
        out["verify_verdict"] = text("res-verdict")
        out["verify_why"] = text("res-why")
        out["verify_paste_shown"] = el("res-paste").is_displayed()
        out["history"] = _wait(lambda: (lambda rows: rows if len(rows) >= 2 and not any(
            "running" in r for r in rows.values()) else None)(history_rows()), "the history")
        _wait(lambda: el("drift-plot").is_displayed(), "the drift plot")
        out["images_not_loaded_after_verify"] = driver.execute_script(VISIBLE_IMAGES_NOT_LOADED)
        screenshot(driver, "dashboard-verify-verdict")

        # a second calibration becomes active; activating the first one asks
        cell.runner.let_one_finish()
        press("btn-calibrate")
        _wait(lambda: el("result").is_displayed() and job_info_has("manual")
              and driver.execute_script("return currentJob") is None, "the second result")
        button = f"#history-table tr[data-id='{first_id}'] button.activate"
        _wait(lambda: driver.find_elements(By.CSS_SELECTOR, button), "the activate button")
        driver.find_element(By.CSS_SELECTOR, button).click()
        dialog = _wait(alert, "the confirmation")
        out["confirm_text"] = dialog.text
        dialog.dismiss()
        time.sleep(0.5)
        out["active_after_dismiss"] = httpx.get(f"{cell.url}/transform",
                                                headers=cell.auth).json()["job_id"]
        driver.find_element(By.CSS_SELECTOR, button).click()
        _wait(alert, "the confirmation again").accept()
        out["active_after_accept"] = _wait(lambda: (lambda j: j if j == first_id else None)(
            httpx.get(f"{cell.url}/transform", headers=cell.auth).json()["job_id"]),
            "the activation")
        out["first_id"] = first_id

        # the operator stops a run
        press("btn-calibrate")
        _wait(lambda: el("btn-cancel").is_displayed() and "pose 1" in text("pr-pose"), "a run")
        press("btn-cancel")
        _wait(lambda: "cancel" in text("message"), "the cancel banner")
        out["cancel_banner"] = text("message")

        # the service goes away during a run and comes back
        press("btn-calibrate")
        _wait(lambda: el("btn-cancel").is_displayed() and "pose 1" in text("pr-pose"), "a run")
        lost_id = driver.execute_script("return currentJob")
        cell.stop()
        _wait(lambda: "unreachable" in text("st-service"), "the unreachable service")
        out["down_robot_pill"] = text("st-robot")
        out["down_banner"] = text("message")
        screenshot(driver, "dashboard-service-down")
        cell.start()
        _wait(lambda: text("st-service").startswith("service "), "the service again")
        out["rows_after"] = _wait(lambda: (lambda rows: rows if "cancelled" in rows.get(
            lost_id, "") else None)(history_rows()), "the job that ended, in the history")
        out["lost_id"] = lost_id
        out["up_banner"] = text("message")
        out["up_robot_pill"] = text("st-robot")
        yield out
    finally:
        driver.quit()
        cell.stop()


def test_no_broken_image_shows_before_the_first_frame(seen):
    assert seen["placeholder_before_frames"]
    assert seen["images_not_loaded_on_load"] == []
    assert seen["images_not_loaded_after_verify"] == []


def test_the_job_shows_what_started_it(seen):
    assert "started by: manual" in seen["job_info_manual"]
    assert "started by: schedule nightly" in seen["job_info_scheduled"]


def test_the_plan_the_job_runs_is_shown_with_its_prediction_on_both_bases(seen):
    assert "4 poses" in seen["plan_info"]
    assert "predicted statistical 1-sigma 0.079 mm" in seen["plan_info"]
    assert "including the arm's declared accuracy" in seen["plan_info"]


def test_the_result_shows_the_statistical_1_sigma_beside_the_plan_s_prediction(seen):
    assert seen["sigma"].startswith("0.029 mm") and "the plan predicted 0.079 mm" in seen["sigma"]
    assert seen["sigma_arm"].startswith("0.301 mm") and "the plan predicted" in seen["sigma_arm"]


def test_a_run_queued_behind_the_running_job_is_shown(seen):
    assert "schedule nightly (verify" in seen["queued"]
    assert "as soon as this job ends" in seen["queued"]
    assert seen["schedule_row_queued"].startswith("queued since")


def test_a_new_job_starts_on_a_clean_screen(seen):
    assert seen["result_shown_during_the_next_job"] is False
    assert not seen["banner_during_the_next_job"]
    assert seen["queued_during_the_next_job"] is False


def test_the_schedules_table_shows_the_next_run_after_it_fired(seen):
    assert seen["schedule_row_next"] == seen["next_run_page"]


def test_a_verify_is_judged_by_its_drift_without_paste_ready_poses(seen):
    assert seen["calibrate_verdict"] == "ACCEPTED" and seen["calibrate_paste_shown"]
    assert seen["verify_verdict"] == "DRIFT WITHIN LIMITS"
    assert "drift 0.059 mm" in seen["verify_why"] and "limits 1 mm" in seen["verify_why"]
    assert seen["verify_paste_shown"] is False


def test_the_history_shows_the_drift_verdict_of_a_verify(seen):
    rows = list(seen["history"].values())
    assert any("verify" in r and "drift within limits: 0.059 mm" in r for r in rows), rows
    assert any("calibrate" in r and "accepted" in r for r in rows), rows
    assert not any("verify" in r and " no " in f" {r} " for r in rows), rows


def test_the_event_log_numbers_have_room_for_three_digits(seen):
    need_px, room_px = seen["marker_room"]
    assert room_px >= need_px, seen["marker_room"]


def test_the_event_log_shows_no_api_instructions_or_server_paths(seen):
    events = seen["events"]
    assert "the plan waits for approval within 600 s" in events
    assert "POST /" not in events and "/runs/" not in events and "/tmp" not in events


def test_activating_an_older_calibration_asks_first(seen):
    assert "replaces the active one" in seen["confirm_text"]
    assert seen["active_after_dismiss"] != seen["first_id"]
    assert seen["active_after_accept"] == seen["first_id"]


def test_an_operator_s_cancel_states_its_cause_and_where_the_arm_is(seen):
    banner = seen["cancel_banner"]
    assert banner.startswith("cancelled by the operator from the dashboard"), banner
    assert "the arm was stopped where it stood" in banner
    assert "cancelled: cancelled" not in banner and "POST" not in banner


def test_a_service_that_went_away_is_shown_unreachable(seen):
    assert "running a job" not in seen["down_robot_pill"]
    assert "unknown" in seen["down_robot_pill"]
    assert "does not answer" in seen["down_banner"]
    assert "Failed to fetch" not in seen["down_banner"]


def test_after_the_restart_the_page_recovers_and_lists_the_job_that_ended(seen):
    assert "cancelled" in seen["rows_after"][seen["lost_id"]]
    assert "Failed to fetch" not in seen["up_banner"]
    assert "running a job" not in seen["up_robot_pill"]
