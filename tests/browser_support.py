"""Helpers of tests/test_browser.py: find Chromium and its driver, serve a notebook with Voila on
127.0.0.1, read the pixels of an image in the page, and sort the browser's console.

Nothing here downloads anything: the browser and the driver are the system's (Debian's
``chromium`` and ``chromium-driver``), given to Selenium by path, so Selenium Manager is never
asked to fetch one.
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

# The browser and its driver: FMOMR_CHROMIUM / FMOMR_CHROMEDRIVER name them, else the first of
# these on PATH or at Debian's paths.
BROWSERS = ("chromium", "chromium-browser", "/usr/bin/chromium")
DRIVERS = ("chromedriver", "/usr/bin/chromedriver", "/usr/lib/chromium/chromedriver")
INSTALL = ("install Chromium and its driver with `apt-get install chromium chromium-driver` (Debian, Ubuntu), "
           "or name them with FMOMR_CHROMIUM=PATH and FMOMR_CHROMEDRIVER=PATH")

# The JupyterLab extensions the page loads: the widget manager and the widgets, nothing else, so
# that an unrelated extension installed beside them (jupytext's, which mkdocs-jupyter brings)
# cannot fail in the console of a page that does not use it.
WIDGET_EXTENSIONS = ("@voila-dashboards/widgets-manager8", "@voila-dashboards/widgets-manager7",
                     "@jupyter-widgets/jupyterlab-manager")

# The pixels of an <img> as a PNG data URL, drawn on a canvas (null until the image has loaded).
IMAGE_PIXELS_JS = """
const img = arguments[0];
if (!img.complete || !img.naturalWidth) return null;
const canvas = document.createElement('canvas');
canvas.width = img.naturalWidth;
canvas.height = img.naturalHeight;
canvas.getContext('2d').drawImage(img, 0, 0);
return canvas.toDataURL('image/png');
"""


def find_executable(env: str, candidates: tuple[str, ...]) -> str | None:
    """The path named by ``env``, else the first candidate on PATH (or at its absolute path)."""
    named = os.environ.get(env)
    if named:
        return named if os.access(named, os.X_OK) else None
    for name in candidates:
        found = shutil.which(name)
        if found:
            return found
    return None


def browser_and_driver() -> tuple[str, str] | str:
    """(chromium, chromedriver), or a sentence saying which is missing and how to install it."""
    browser = find_executable("FMOMR_CHROMIUM", BROWSERS)
    driver = find_executable("FMOMR_CHROMEDRIVER", DRIVERS)
    missing = [name for name, path in (("chromium", browser), ("chromedriver", driver)) if path is None]
    if missing:
        return f"{' and '.join(missing)} not found: {INSTALL}"
    assert browser is not None and driver is not None
    return browser, driver


def free_port() -> int:
    """A port free on 127.0.0.1 just now (Voila moves to a nearby one if it is taken meanwhile)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def descendants(pid: int) -> list[int]:
    """The live descendants of ``pid``, read from /proc (children first; empty off Linux)."""
    parents: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            parents.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is gone for our purpose
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return not Path("/proc").is_dir()


class VoilaServer:
    """``voila NOTEBOOK`` on 127.0.0.1 in a process group of its own, its log in ``log``.

    ``stop()`` sends SIGTERM (Voila then shuts its kernels down), waits, and kills whatever of the
    server and its kernels is still alive; it is safe to call twice."""

    def __init__(self, notebook: Path, log: Path, env: dict[str, str], startup_s: float = 120.0):
        self.log = log
        port = free_port()
        command = [sys.executable, "-m", "voila", str(notebook), "--no-browser", f"--port={port}",
                   "--Voila.ip=127.0.0.1", "--VoilaConfiguration.show_tracebacks=True",
                   *(f"--VoilaConfiguration.extension_allowlist={name}" for name in WIDGET_EXTENSIONS)]
        self._log_file = open(log, "wb")  # closed in stop()
        self.process = subprocess.Popen(command, stdout=self._log_file, stderr=subprocess.STDOUT, env=env,
                                        cwd=notebook.parent, start_new_session=True)
        self._kernels: set[int] = set()
        try:
            self.url = self._wait_for_url(startup_s)
        except BaseException:
            self.stop()
            raise

    def _wait_for_url(self, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"voila exited with {self.process.returncode}:\n{self.log_tail()}")
            match = re.search(r"(http://127\.0\.0\.1:\d+/)", self.log.read_text(errors="replace"))
            if match:
                host, port = match.group(1)[7:-1].split(":")
                with socket.socket() as sock:  # listening, not just logged
                    if sock.connect_ex((host, int(port))) == 0:
                        return match.group(1)
            time.sleep(0.2)
        raise TimeoutError(f"voila did not listen within {timeout_s:.0f} s:\n{self.log_tail()}")

    def log_tail(self, lines: int = 40) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"

    def remember_kernels(self) -> None:
        """Note the server's live descendants (its kernels), to kill any that outlive ``stop()``."""
        if self.process.poll() is None:
            self._kernels.update(descendants(self.process.pid))

    def stop(self, grace_s: float = 20.0) -> None:
        self.remember_kernels()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(10)
        deadline = time.monotonic() + grace_s
        while any(_alive(pid) for pid in self._kernels) and time.monotonic() < deadline:
            time.sleep(0.1)
        for pid in self._kernels:  # a kernel runs in a session of its own: killed by pid
            if _alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        self._log_file.close()


# An IPython start-up file for the kernel: an error it handles without raising is written to the
# kernel process's own stderr, which is the server's log. ipywidgets shows the exception of a
# widget's observer with the shell's showtraceback, which sends it to the front end as the
# output of the message that changed the widget, and Voila's page shows no such output. Also
# written there: an error logged (ipykernel's comm manager) and an exception in a thread (the
# explorer's debounce timer). The file announces itself in the log with KERNEL_HOOKED.
KERNEL_HOOKED = "[kernel] errors are logged here"
KERNEL_STARTUP = f"""\
import logging, sys, threading, traceback

from IPython import get_ipython


def _to_log(title, exc_type, exc_value, exc_traceback):
    print("[kernel] ERROR", title, file=sys.__stderr__)
    traceback.print_exception(exc_type, exc_value, exc_traceback, file=sys.__stderr__)
    sys.__stderr__.flush()


_shell = get_ipython()
_showtraceback = _shell.showtraceback


def _showtraceback_too(*args, **kwargs):
    exc = kwargs.get("exc_tuple") or (args[0] if args else None) or sys.exc_info()
    if exc[0] is not None:
        _to_log("shown by the shell", *exc)
    return _showtraceback(*args, **kwargs)


_shell.showtraceback = _showtraceback_too
_handler = logging.StreamHandler(sys.__stderr__)
_handler.setLevel(logging.ERROR)
_handler.setFormatter(logging.Formatter("[kernel] %(levelname)s %(name)s: %(message)s"))
logging.getLogger().addHandler(_handler)
_threading_hook = threading.excepthook


def _thread_exception(args):
    _to_log(f"in thread {{args.thread}}", args.exc_type, args.exc_value, args.exc_traceback)
    _threading_hook(args)


threading.excepthook = _thread_exception
print({KERNEL_HOOKED!r}, file=sys.__stderr__, flush=True)
"""


def write_kernel_startup(ipython_dir: Path) -> None:
    """``ipython_dir`` as an IPYTHONDIR whose default profile runs KERNEL_STARTUP."""
    startup = ipython_dir / "profile_default" / "startup"
    startup.mkdir(parents=True, exist_ok=True)
    (startup / "00-errors-to-server-log.py").write_text(KERNEL_STARTUP)


def image_png(driver, element) -> bytes | None:
    """The PNG of what an <img> element shows now (None until it has loaded)."""
    url = driver.execute_script(IMAGE_PIXELS_JS, element)
    if not url:
        return None
    return base64.b64decode(url.split(",", 1)[1])


def page_errors(entries: list[dict], origin: str) -> list[str]:
    """The console's SEVERE entries that come from the page itself.

    Left out: resources on other hosts that fail to load (the template's web font from a CDN,
    unreachable offline); the page must work without them."""
    errors = []
    for entry in entries:
        if entry.get("level") != "SEVERE":
            continue
        message = entry.get("message", "")
        if entry.get("source") == "network" and not message.startswith(origin):
            continue
        errors.append(message)
    return errors
