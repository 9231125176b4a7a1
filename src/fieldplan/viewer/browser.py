"""Headless Chromium for the viewer's browser tests and benchmarks (needs the ``test`` extra).

The browser is the system's Chromium (Debian's ``chromium`` and ``chromium-driver``), driven
by Selenium through the given ChromeDriver, so nothing is downloaded. Every start gets a
fresh profile and the flags that keep Chromium from reaching out on its own
(:data:`CHROMIUM_FLAGS`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: Flags of every start: headless, no sandbox (root in CI), no GPU, no background traffic.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--force-device-scale-factor=1",
)

_BROWSERS = ("chromium", "chromium-browser", "google-chrome")
_DRIVERS = ("chromedriver",)


def find_browser() -> tuple[str, str] | str:
    """``(chromium, chromedriver)`` paths, or the reason why there is none (a sentence)."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    browser = _program(os.environ.get("FIELDPLAN_CHROMIUM"), _BROWSERS)
    driver = _program(os.environ.get("FIELDPLAN_CHROMEDRIVER"), _DRIVERS)
    if not browser:
        return "no Chromium found (apt-get install chromium chromium-driver)"
    if not driver:
        return "no ChromeDriver found (apt-get install chromium-driver)"
    return browser, driver


def _program(override: str | None, names: tuple[str, ...]) -> str | None:
    """The program ``override`` names (a path or a name on PATH; ``None`` when it is not
    there), else the first of ``names`` on PATH."""
    if override:
        return shutil.which(override)
    return next((p for p in map(shutil.which, names) if p), None)


@contextmanager
def headless_chromium(width: int = 1400, height: int = 860) -> Iterator[Any]:
    """A Selenium ``WebDriver`` of a fresh headless Chromium, quit on exit.

    Console messages (``driver.get_log("browser")``) and the DevTools network events
    (``driver.get_log("performance")``) are recorded.

    Raises
    ------
    RuntimeError
        Where no browser is installed (the message says why).
    """
    found = find_browser()
    if isinstance(found, str):
        raise RuntimeError(found)
    browser, driver_path = found
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    with tempfile.TemporaryDirectory(prefix="fieldplan-chromium-") as profile:
        options = webdriver.ChromeOptions()
        options.binary_location = browser
        for flag in CHROMIUM_FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--user-data-dir={profile}")
        options.add_argument(f"--window-size={width},{height}")
        options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
        driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
        try:
            driver.set_page_load_timeout(30)
            driver.set_script_timeout(60)
            yield driver
        finally:
            driver.quit()


def open_view(driver: Any, path: str | Path, timeout: float = 15.0) -> float:
    """Load a view file and wait until its first drawing is done; returns the seconds taken
    from the request to the drawn page (bounded by ``timeout``).

    The browser first goes to ``about:blank`` and the console and network logs are emptied,
    so that :func:`console_errors` and :func:`requests_made` see this page only (not the
    browser's own start page)."""
    url = Path(path).resolve().as_uri()
    driver.get("about:blank")
    driver.get_log("browser")
    driver.get_log("performance")
    start = time.perf_counter()
    driver.get(url)
    while time.perf_counter() - start < timeout:
        if driver.execute_script("return !!(window.fieldplanViewer && fieldplanViewer.ready)"):
            return time.perf_counter() - start
        time.sleep(0.02)
    raise TimeoutError(f"the view {path} did not draw within {timeout:g} s")


def console_errors(driver: Any) -> list[str]:
    """The page's console messages of level SEVERE since the last call."""
    return [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]


def requests_made(driver: Any, page: str | Path) -> list[str]:
    """URLs the page requested (DevTools ``Network.requestWillBeSent``), without the page's
    own file, since the last call."""
    own = Path(page).resolve().as_uri()
    urls = []
    for entry in driver.get_log("performance"):
        try:
            msg = json.loads(entry["message"])["message"]
        except (KeyError, ValueError):
            continue
        if msg.get("method") == "Network.requestWillBeSent":
            url = msg.get("params", {}).get("request", {}).get("url", "")
            if url != own:
                urls.append(url)
    return urls


def paint_timings(driver: Any) -> dict[str, float]:
    """Milliseconds from navigation start: first paint, first contentful paint, the viewer's
    first drawing (``fieldplan-first-draw``) and the load event."""
    return dict(
        driver.execute_script(
            """
            const out = {};
            performance.getEntriesByType('paint').forEach(e => { out[e.name] = e.startTime; });
            const m = performance.getEntriesByName('fieldplan-first-draw');
            if (m.length) out['fieldplan-first-draw'] = m[0].startTime;
            const nav = performance.getEntriesByType('navigation');
            if (nav.length) out['load-event-end'] = nav[0].loadEventEnd;
            return out;
            """
        )
    )


def screenshot(driver: Any) -> Any:
    """The viewport as a PIL RGB image (CSS pixels: the device scale factor is 1)."""
    import io

    from PIL import Image

    return Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB")
