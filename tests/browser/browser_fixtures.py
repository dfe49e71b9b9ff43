"""A real headless Chromium driven by Selenium through Debian's chromedriver.

``python3 dev.py test`` installs Debian's ``chromium`` and ``chromium-driver``
where they are missing. Without them these tests skip locally and fail under
CI (``CI=true``). Screenshots for a person to look at go to ``artifacts/``.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "artifacts"


def _browser_paths() -> tuple[str, str] | None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    return (chromium, driver) if chromium and driver else None


def require_browser() -> tuple[str, str]:
    """The Chromium and chromedriver paths; fail under CI, skip elsewhere, when absent."""
    paths = _browser_paths()
    if paths is None:
        why = "Debian's chromium and chromium-driver are not installed (python3 dev.py test does)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(why)
        pytest.skip(why)
    return paths


def new_driver(width: int = 1400, height: int = 2000, extra_args: tuple[str, ...] = ()):
    """A headless Chromium WebDriver that keeps the page's console log; ``extra_args`` are
    more Chromium switches."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = require_browser()
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={width},{height}", *extra_args):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(driver), options=options)


@pytest.fixture(scope="module")
def browser() -> Iterator:
    driver = new_driver()
    try:
        yield driver
    finally:
        driver.quit()


def console_errors(driver) -> list[str]:
    """The page's console messages at level SEVERE since the last call."""
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def screenshot(driver, name: str) -> Path:
    """Save the whole page as ``artifacts/<name>.png``; its path."""
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    height = driver.execute_script("return document.documentElement.scrollHeight")
    driver.set_window_size(1400, max(900, min(int(height) + 40, 6000)))
    driver.save_screenshot(str(path))
    return path


def all_images_loaded(driver) -> list[str]:
    """The ``src`` (cut short) of every <img> that did not load; empty when all did.

    A hidden <img> that was never given a source is a placeholder the page fills
    later (it asked nothing to load), not a failed image.
    """
    return driver.execute_script(
        "return [...document.images].filter(i => !(i.hidden && !i.getAttribute('src')))"
        ".filter(i => !(i.complete && i.naturalWidth > 0))"
        ".map(i => (i.id || i.alt) + ': ' + (i.src || '').slice(0, 60));"
    )


def wait_for(predicate, what: str, timeout_s: float):
    """The first truthy value of ``predicate()``, polled every 0.05 s; AssertionError
    naming ``what`` after ``timeout_s`` (a deadline, not a measure). A predicate that
    raises (an element re-rendered between two reads) counts as not yet."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            value = predicate()
        except Exception:  # noqa: BLE001 - an element re-rendered between two reads
            value = None
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def open_with_token(driver, url: str, token: str, page: str = "/",
                    first: str | None = None) -> None:
    """Open ``page`` of the service at ``url`` with the bearer ``token`` already in the
    origin's session storage, where the pages' token script looks before it asks.

    The storage is the origin's, so the token is set on ``first`` (default ``page``)
    and the page loaded again."""
    driver.get(url + (first or page))
    driver.execute_script("sessionStorage.setItem('handeye-token', arguments[0])", token)
    driver.get(url + page)
