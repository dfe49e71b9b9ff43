"""The fleet page ``/fleet`` in a real headless Chromium: a real service on a real shared
PostgreSQL store (:mod:`tests.pg_fixtures`) whose cells' rows were written through the store
API, so the page shows the cells in the fleet's order with their states."""

from __future__ import annotations

import time

import pytest
import yaml

from service.api.pg_store import PgStore
from tests.api.fleet_rows import drifting_cell, failing_cell, healthy_cell, overdue_cell
from tests.api.server_fixtures import LiveServer, sim_doc
from tests.browser.browser_fixtures import console_errors, new_driver, open_with_token, screenshot
from tests.pg_fixtures import PG_PASSWORD
from tests.service.sim_fixtures import free_loopback_host

TOKEN = "fleet-page-token-0123456789"
ORDER = [("cell-b", "failing"), ("cell-c", "drifting"), ("cell-d", "overdue"), ("cell-a", "ok")]

CARDS = """
return [...document.querySelectorAll('#cells .cellcard')].map(c => ({
  cell: c.dataset.cell, status: c.dataset.status,
  badge: c.querySelector('.badge').textContent,
  colour: getComputedStyle(c).borderTopColor,
  reasons: [...c.querySelectorAll('.reasons li')].map(li => li.textContent),
  facts: Object.fromEntries([...c.querySelectorAll('dd')]
                              .map(d => [d.dataset.fact, d.textContent])),
  points: (c.querySelector('svg.spark polyline') || {getAttribute: () => ''})
            .getAttribute('points').split(' ').filter(Boolean).length,
}));"""


def _wait(predicate, what: str, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def page(tmp_path_factory, pg_server):
    """Four cells on one database; the page served by cell-a's service (reads need its
    token there), opened with the token already given."""
    tmp = tmp_path_factory.mktemp("fleet")
    url = pg_server.url(pg_server.new_database())
    import os

    os.environ["HANDEYE_PG_PASSWORD"] = PG_PASSWORD  # the store's password for PgStore here
    try:
        now = time.time()
        for cell_id, make in (("cell-a", healthy_cell), ("cell-b", failing_cell),
                              ("cell-c", drifting_cell), ("cell-d", overdue_cell)):
            store = PgStore(url, cell_id)
            make(store, now)
            store.close()
    finally:
        del os.environ["HANDEYE_PG_PASSWORD"]
    doc = sim_doc(tmp, token=TOKEN, read_requires_token=True, store=url)
    doc["cell"] = {"id": "cell-a"}
    doc["robot"]["host"] = free_loopback_host()
    cfg = tmp / "cell.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    server = LiveServer(cfg, env={"HANDEYE_PG_PASSWORD": PG_PASSWORD}).start()
    driver = new_driver(1400, 1200)
    try:
        open_with_token(driver, server.url, TOKEN, "/fleet", first="/health")
        _wait(lambda: driver.execute_script("return document.body.dataset.loaded"),
              "the fleet to load")
        yield driver, server
    finally:
        driver.quit()
        server.stop()


def test_the_cells_are_shown_most_urgent_first_with_their_state(page):
    driver, _ = page
    cards = driver.execute_script(CARDS)
    assert [(c["cell"], c["status"]) for c in cards] == ORDER
    assert [c["badge"] for c in cards] == [s for _, s in ORDER]
    assert len({c["colour"] for c in cards}) == 4  # a colour per state
    screenshot(driver, "fleet")


def test_each_card_says_why_and_an_ok_cell_says_nothing(page):
    driver, _ = page
    reasons = {c["cell"]: c["reasons"] for c in driver.execute_script(CARDS)}
    assert reasons["cell-b"] == ["last run (verify ver003) failed: capture: protective stop"]
    assert reasons["cell-c"] == ["drift 1.400 mm, 0.0200 deg over the limits 1 mm, 0.1 deg"]
    assert reasons["cell-d"][0].startswith("verify schedule 'nightly' was due at ")
    assert reasons["cell-a"] == []


def test_each_card_shows_the_transform_the_runs_and_the_next_verify(page):
    driver, _ = page
    ok = driver.execute_script(CARDS)[-1]["facts"]
    assert ok["transform"] == "T_base_camera [500.0, 200.0, 800.0] mm, [0.00, 0.00, 17.19] deg"
    assert ok["1-sigma"] == "0.210 mm, 0.0120 deg (statistical)"
    assert ok["calibrated"].endswith("(20 days ago) · accepted")
    assert "within limits · 0.200 mm, 0.0100 deg" in ok["verified"]
    assert ok["next verify"].endswith("· nightly") and "(in " in ok["next verify"]


def test_the_sparkline_draws_each_cell_s_last_verifies(page):
    driver, _ = page
    points = {c["cell"]: c["points"] for c in driver.execute_script(CARDS)}
    assert points == {"cell-a": 6, "cell-b": 1, "cell-c": 2, "cell-d": 1}
    over = driver.execute_script(
        "return [...document.querySelectorAll('.cellcard')].map(c => "
        "c.querySelector('circle.last').classList.contains('over'))")
    assert over == [False, True, False, False]  # only cell-c's last drift is over its limit


def test_the_page_loads_only_from_its_service_and_logs_no_error(page):
    driver, server = page
    console_errors(driver)  # drained: the fixture's first stop (/health) has no icon
    driver.execute_script("document.body.dataset.loaded = ''")
    driver.refresh()
    _wait(lambda: driver.execute_script("return document.body.dataset.loaded"), "the fleet")
    loaded = driver.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)")
    assert loaded and all(u.startswith(server.url + "/") for u in loaded), loaded
    assert console_errors(driver) == []


def test_without_the_token_the_page_asks_for_it_once_and_then_shows_the_fleet(page):
    driver, server = page
    driver.execute_script("sessionStorage.clear()")
    driver.get(server.url + "/fleet")
    alert = _wait(lambda: _alert(driver), "the token prompt")
    alert.send_keys(TOKEN)
    alert.accept()
    _wait(lambda: driver.execute_script("return document.body.dataset.loaded"), "the fleet")
    assert [(c["cell"], c["status"]) for c in driver.execute_script(CARDS)] == ORDER
    assert driver.execute_script("return sessionStorage.getItem('handeye-token')") == TOKEN


def _alert(driver):
    from selenium.common.exceptions import NoAlertPresentException

    try:
        return driver.switch_to.alert
    except NoAlertPresentException:
        return None
