"""The explorer in a real browser: notebooks/00_explore.ipynb served by Voila on 127.0.0.1 and
driven from headless Chromium through Selenium.

The page loads, the explorer's widgets and plot render, a slider moved with the keyboard redraws
the plot, and no error shows: none in the page (a traceback, a stderr output, a widget that failed
to render, a message in the explorer's error line), none in the browser's console from the page,
none in the server's log (where the kernel logs an exception raised while it handles a widget's
change). A screenshot of the page is saved (also at FMOMR_BROWSER_SCREENSHOT=PATH when set).

Slow (a kernel starts and compiles the loops): behind the ``browser`` and ``extended`` markers,
run with ``python -m pytest -m browser tests/test_browser.py``. Skipped, with the reason, where
Chromium, its driver, Voila or Selenium is missing.
"""

import contextlib
import os
import re
import shutil
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

INSTALL = "pip install -e '.[test]'"
pytest.importorskip("voila", reason=f"voila is not installed: {INSTALL}")
pytest.importorskip("selenium", reason=f"selenium is not installed: {INSTALL}")

from browser_support import (  # noqa: E402
    KERNEL_HOOKED,
    VoilaServer,
    browser_and_driver,
    image_png,
    page_errors,
    write_kernel_startup,
)
from selenium import webdriver  # noqa: E402
from selenium.common.exceptions import StaleElementReferenceException, TimeoutException  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

pytestmark = [pytest.mark.extended, pytest.mark.browser]

NOTEBOOK = Path(__file__).parent.parent / "notebooks" / "00_explore.ipynb"
# Kernel start, the notebook's cells and a cold compile of the loops, on two busy cores (about
# 15 s with a warm compilation cache and idle cores).
LOAD_S = 300.0
# A value change never compiles: one update is well under a second; the margin is for load.
UPDATE_S = 90.0
# The slider moved and how: "start x" (step 0.01 m) moves the run's start, which redraws the
# trajectory and the errors; ten presses of the right arrow take it from 0 to 0.1 m.
SLIDER, PRESSES, MOVED_TO = "start x", 10, 0.1
STATUS = re.compile(r"\d+ of \d+ runs held the bound on every axis; update \d+ ms")
# Text in the page that says something failed: a traceback, a widget that did not render, Voila's
# messages for a cell that raised or timed out.
PAGE_ERRORS = ("Traceback", "Error displaying widget", "Error rendering", "Cell execution timed out",
               "There was an error when executing", "An exception occurred")
ERROR_OUTPUTS = '[data-mime-type="application/vnd.jupyter.stderr"], [data-mime-type="application/vnd.jupyter.error"]'
LOG_ERRORS = re.compile(r"Traceback|\[kernel\] ERROR|\| ERROR \||\[E |Exception in ")
WINDOW = (1600, 1200)


@pytest.fixture(scope="module")
def chromium():
    found = browser_and_driver()
    if isinstance(found, str):
        pytest.skip(found)
    return found


@pytest.fixture(scope="module")
def page(chromium, tmp_path_factory):
    """The explorer's page, loaded and rendered, with its driver, server and console so far."""
    browser, driver_path = chromium
    work = tmp_path_factory.mktemp("browser")
    env = {**os.environ, "FMOMR_SMALL": "1", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1",
           # A Jupyter configuration of the test's own: none of the user's settings apply.
           # (kernels and extensions then come from the environment's share/jupyter).
           "JUPYTER_CONFIG_DIR": str(work / "jupyter-config"), "JUPYTER_DATA_DIR": str(work / "jupyter-data"),
           "JUPYTER_RUNTIME_DIR": str(work / "jupyter-runtime"),
           # ... and an IPython profile of its own, whose start-up file sends the kernel's errors to the log.
           "IPYTHONDIR": str(work / "ipython")}
    write_kernel_startup(work / "ipython")
    with contextlib.ExitStack() as stack, pytest.MonkeyPatch.context() as mp:
        mp.setenv("SE_OFFLINE", "true")  # Selenium Manager never downloads (the paths are given anyway)
        server = VoilaServer(NOTEBOOK, work / "voila.log", env)
        stack.callback(server.stop)
        options = webdriver.ChromeOptions()
        options.binary_location = browser
        # --no-sandbox: Chromium refuses to start as root without it (CI containers); the page is local.
        for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                    "--no-first-run", "--disable-background-networking", "--disable-component-update",
                    "--disable-sync", f"--window-size={WINDOW[0]},{WINDOW[1]}",
                    f"--user-data-dir={work / 'chromium-profile'}"):
            options.add_argument(arg)
        options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        service = Service(executable_path=driver_path, log_output=str(work / "chromedriver.log"))
        driver = webdriver.Chrome(service=service, options=options)
        stack.callback(service.stop)  # the driver's process, should quit() fail
        stack.callback(driver.quit)
        page = SimpleNamespace(driver=driver, server=server, console=[], work=work, origin=server.url.rstrip("/"))
        driver.set_page_load_timeout(LOAD_S)
        deadline = time.monotonic() + LOAD_S
        try:
            try:
                driver.get(server.url)  # returns once Voila has run every cell
            except TimeoutException:
                pytest.fail(f"the page did not load within {LOAD_S:.0f} s\n{report(page)}", pytrace=False)
            wait(page, deadline - time.monotonic(), "the explorer's plot to render",
                 lambda d: d.find_elements(By.CSS_SELECTOR, ERROR_OUTPUTS) or plot_png(page) is not None)
        finally:
            server.remember_kernels()
        assert KERNEL_HOOKED in server.log.read_text(errors="replace"), (
            f"the kernel did not run its start-up file, so its errors would not be seen\n{report(page)}")
        yield page


def wait(page, timeout_s, what, condition):
    """``condition(driver)`` once truthy; on timeout, a failure with the page's text and the log."""
    try:
        return WebDriverWait(page.driver, max(timeout_s, 1.0), poll_frequency=0.25,
                             ignored_exceptions=(StaleElementReferenceException,)).until(condition)
    except TimeoutException:
        pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}\n{report(page)}", pytrace=False)


def report(page) -> str:
    """What the page shows and the server logged, and a screenshot (for a failure)."""
    shot = page.work / "failure.png"
    with contextlib.suppress(Exception):
        page.driver.save_screenshot(str(shot))
    try:
        text = page.driver.execute_script("return document.body.innerText")
    except Exception as err:  # a report must not raise
        text = f"(page text unavailable: {err})"
    return (f"--- page text ---\n{text[-3000:]}\n--- voila log ---\n{page.server.log_tail()}\n"
            f"--- screenshot: {shot}")


def plot(page):
    images = page.driver.find_elements(By.CSS_SELECTOR, "img.widget-image")
    return images[0] if images else None


def plot_png(page) -> bytes | None:
    """The PNG the explorer's plot shows now (None before it has rendered)."""
    image = plot(page)
    return None if image is None else image_png(page.driver, image)


def steady_plot(page, timeout_s, reads=4, apart_s=0.5) -> bytes:
    """The plot once ``reads`` reads ``apart_s`` apart find it the same (no update under way)."""
    seen: list = []

    def steady(_driver):
        time.sleep(apart_s)
        seen.append(plot_png(page))
        last = seen[-reads:]
        return last[0] if len(last) == reads and last[0] is not None and last.count(last[0]) == reads else None

    return wait(page, timeout_s, "the plot to stop changing", steady)


def slider(page, label):
    return page.driver.find_element(
        By.XPATH, f"//div[contains(@class, 'widget-slider')][.//label[normalize-space() = '{label}']]")


def assert_no_error(page):
    driver = page.driver
    outputs = [e.text for e in driver.find_elements(By.CSS_SELECTOR, ERROR_OUTPUTS)]
    assert not outputs, f"error or stderr output in the page: {outputs}\n{report(page)}"
    text = driver.execute_script("return document.body.innerText")
    shown = [marker for marker in PAGE_ERRORS if marker in text]
    assert not shown, f"the page shows {shown}\n{report(page)}"
    # The explorer's two HTML lines: its status, and its error line, which must be empty.
    lines = [e.text.strip() for e in driver.find_elements(By.CSS_SELECTOR, ".widget-html")]
    assert any(STATUS.match(line) for line in lines), f"no status line in {lines}\n{report(page)}"
    other = [line for line in lines if line and not STATUS.match(line)]
    assert not other, f"the explorer shows a message: {other}\n{report(page)}"
    page.console.extend(driver.get_log("browser"))
    console = page_errors(page.console, page.origin)
    assert not console, "the browser's console has errors from the page:\n" + "\n".join(console)
    logged = [line for line in page.server.log.read_text(errors="replace").splitlines() if LOG_ERRORS.search(line)]
    assert not logged, f"the server logged errors: {logged}\n{report(page)}"


def save_screenshot(page, path: Path) -> Path:
    """The whole page as a PNG at ``path``, from the top."""
    driver = page.driver
    # Voila's page scrolls in a panel of its own: the window grows to the tallest scrolled content.
    content, chrome = driver.execute_script(
        "return [Math.max(...Array.from(document.querySelectorAll('*'), e => e.scrollHeight)),"
        " window.outerHeight - window.innerHeight]")
    driver.set_window_size(WINDOW[0], max(WINDOW[1], min(int(content) + int(chrome) + 40, 8000)))
    driver.execute_script("document.querySelectorAll('*').forEach(e => { e.scrollTop = 0; })")
    time.sleep(0.3)  # let the resized page paint
    path.parent.mkdir(parents=True, exist_ok=True)
    assert driver.save_screenshot(str(path)), f"no screenshot written to {path}"
    driver.set_window_size(*WINDOW)
    return path


def test_the_page_shows_the_explorers_controls_and_plot(page):
    assert_no_error(page)
    labels = {e.text.strip() for e in page.driver.find_elements(By.CSS_SELECTOR, ".widget-label")}
    expected = {"controller", "g (both laws)", "discretization", "plant", "Kalman filter", "horizon [s]", "set",
                "outer.T_y [s]", "start x", "start y", "start theta"}
    assert expected <= labels, f"missing controls {sorted(expected - labels)}\n{report(page)}"
    png = plot_png(page)
    assert png is not None and png[:4] == b"\x89PNG"
    width, height = int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
    assert width >= 400 and height >= 300, f"the plot is {width}x{height} px"


def test_a_slider_moved_with_the_keyboard_redraws_the_plot(page, tmp_path):
    before = steady_plot(page, UPDATE_S)
    control = slider(page, SLIDER)
    handle = control.find_element(By.CSS_SELECTOR, ".noUi-handle")
    for _ in range(PRESSES):
        handle.send_keys(Keys.ARROW_RIGHT)
    wait(page, UPDATE_S, f"the {SLIDER!r} slider to reach {MOVED_TO}",
         lambda d: abs(float(handle.get_attribute("aria-valuenow")) - MOVED_TO) < 1e-9)
    wait(page, UPDATE_S, "the plot to change", lambda d: (plot_png(page) or before) != before)
    after = steady_plot(page, UPDATE_S)
    assert after != before
    readout = control.find_element(By.CSS_SELECTOR, ".widget-readout").text
    assert float(readout) == pytest.approx(MOVED_TO), readout
    assert_no_error(page)
    (tmp_path / "plot_before.png").write_bytes(before)
    (tmp_path / "plot_after.png").write_bytes(after)
    shot = save_screenshot(page, tmp_path / "explorer.png")
    if os.environ.get("FMOMR_BROWSER_SCREENSHOT"):
        shutil.copyfile(shot, Path(os.environ["FMOMR_BROWSER_SCREENSHOT"]).expanduser())
