"""The dashboard before and after the cell's first calibration: before, it says no transform
is active without asking ``/transform`` (which answers 404 then, a failed request in the
browser's log); after, it shows the active one.

A real headless Chromium against a real HTTP server with a scripted run
(:mod:`tests.browser.scripted_cell`)."""

from __future__ import annotations

import httpx

from tests.browser.browser_fixtures import console_errors, new_driver, open_with_token, wait_for
from tests.browser.scripted_cell import TOKEN, ScriptedCell


def test_a_cell_without_a_calibration_says_so_and_logs_no_failed_request(tmp_path):
    from selenium.webdriver.common.by import By

    cell = ScriptedCell(tmp_path).start()
    driver = new_driver(1400, 1400)
    try:
        open_with_token(driver, cell.url, TOKEN)
        pill = lambda: driver.find_element(By.ID, "st-transform").text  # noqa: E731
        assert wait_for(lambda: pill() == "transform: none yet", "the transform pill", 20)
        driver.find_element(By.ID, "btn-calibrate").click()  # it asks for the previous one
        wait_for(cell.runner.started.is_set, "the run", 20)
        cell.runner.let_one_finish()
        wait_for(lambda: driver.find_element(By.ID, "result").is_displayed(), "the result", 20)
        driver.execute_script("refreshStatus()")
        wait_for(lambda: pill().startswith("transform: T_base_camera"), "the active transform",
                 20)
        assert httpx.get(cell.url + "/transform", headers=cell.auth).status_code == 200
        failed = [e for e in console_errors(driver) if "Failed to load resource" in e]
        assert failed == []
    finally:
        driver.quit()
        cell.stop()
