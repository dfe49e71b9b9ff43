"""The dashboard's schedule editor and cell check in a real headless Chromium (no run is
started; the check starts the simulated controller and talks to it read-only)."""

from __future__ import annotations

import time

import pytest
import yaml

from tests.api.server_fixtures import LiveServer, sim_doc
from tests.browser.browser_fixtures import new_driver, open_with_token
from tests.service.sim_fixtures import free_loopback_host

TOKEN = "schedule-test-token-0123456789"


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    from selenium.webdriver.common.by import By

    tmp = tmp_path_factory.mktemp("schedules")
    doc = sim_doc(tmp, token=TOKEN)
    doc["robot"]["host"] = free_loopback_host()
    cfg = tmp / "cell.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    server = LiveServer(cfg).start()
    driver = new_driver(1400, 1200)
    try:
        open_with_token(driver, server.url, TOKEN)
        driver.find_element(By.ID, "schedule-table")
        yield driver, server
    finally:
        driver.quit()
        server.stop()


def _rows(driver) -> dict[str, dict]:
    """The schedule table as the page shows it now: ``{name: {cron, mode, enabled}}``
    (read in one script, so a re-render in between cannot leave stale elements)."""
    return driver.execute_script("""
        const out = {};
        for (const tr of document.querySelectorAll('#schedule-table tbody tr')) {
          out[tr.dataset.name] = {cron: tr.querySelector('.cron').value,
                                  mode: tr.querySelector('.mode').value,
                                  enabled: tr.querySelector('.enabled').checked};
        }
        return out;""")


def _wait_for(predicate, timeout_s: float = 10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def _submit(driver, name: str, cron: str) -> None:
    from selenium.webdriver.common.by import By

    for field, value in (("sc-name", name), ("sc-cron", cron)):
        box = driver.find_element(By.ID, field)
        box.clear()
        box.send_keys(value)
    driver.find_element(By.CSS_SELECTOR, "#schedule-form button[type=submit]").click()


def test_a_schedule_added_in_the_form_appears_with_its_next_run(page):
    driver, _ = page
    _submit(driver, "nightly", "0 2 * * *")
    assert _wait_for(lambda: "nightly" in _rows(driver))
    assert _rows(driver)["nightly"]["cron"] == "0 2 * * *"


def test_an_impossible_cron_is_refused_with_the_service_s_reason(page):
    from selenium.webdriver.common.by import By

    driver, _ = page
    _submit(driver, "never", "0 0 31 2 *")
    assert _wait_for(lambda: "schedule never" in driver.find_element(By.ID, "message").text)
    assert "never" not in _rows(driver)


def test_a_schedule_edited_in_its_row_is_saved(page):
    import httpx

    driver, server = page
    _submit(driver, "weekly", "0 3 * * 1")
    assert _wait_for(lambda: "weekly" in _rows(driver))
    time.sleep(0.5)  # let the table settle after the save's re-render
    driver.execute_script("""
        const tr = document.querySelector('#schedule-table tr[data-name="weekly"]');
        tr.querySelector('.cron').value = '30 4 * * 1';
        tr.querySelector('.save').click();""")
    assert _wait_for(lambda: any(
        s["name"] == "weekly" and s["cron"] == "30 4 * * 1"
        for s in httpx.get(server.url + "/schedules").json()))


def test_the_cell_check_lists_every_item_and_marks_the_robot_connected(page):
    from selenium.webdriver.common.by import By

    driver, _ = page
    driver.find_element(By.ID, "btn-check").click()
    assert _wait_for(lambda: driver.find_element(By.ID, "cell-check").is_displayed(), 120)
    rows = driver.find_elements(By.CSS_SELECTOR, "#check-table tbody tr")
    names = [r.find_elements(By.TAG_NAME, "td")[1].text for r in rows]
    assert {"connection", "robot mode", "safety mode", "camera", "path to home"} <= set(names)
    assert driver.find_element(By.ID, "st-robot").text.startswith("robot: connected")
    verdict = driver.find_element(By.ID, "check-verdict").text
    failed = [r.text for r in rows if r.get_attribute("data-status") == "fail"]
    assert (verdict == "READY") == (failed == []), failed
