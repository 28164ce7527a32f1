"""The nerfstudio viewer on sparsepose runs, opened the way a user opens it: in a (headless) Chromium.

Two ways users meet it: ``ns-viewer --load-config`` on a finished run, and the live viewer of
``ns-train`` (``--vis viewer``). Each test starts the server on a free local port, connects Chromium
through Selenium (Debian's ``chromium`` + ``chromium-driver``, installed by ``scripts/setup.sh``),
waits until the server has sent a render, and checks the screenshot's render area.

The viewer's default "Max res" is 512 rows, which a CPU renders in minutes; like a CPU user, the
tests first type 64 into that field (which also interrupts the large render in progress).
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Callable, List, Optional, Tuple

import numpy as np
import pytest
from PIL import Image

from conftest import REPO

pytestmark = [pytest.mark.slow, pytest.mark.serial]  # a browser with timeouts: alone (scripts/test.sh)

BIN = Path(sys.executable).parent
TESTS_DIR = Path(__file__).resolve().parent

# Flags without which headless Chromium hangs or phones home on a closed network.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",  # containers often have a small /dev/shm
    "--window-size=800,600",
)
STATS = re.compile(r"Step: (\d+)\s+Resolution: (\d+)x(\d+)px")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def wait_until(condition: Callable[[], object], timeout: float, what: str, poll: float = 0.25, log: Optional[Path] = None):
    """Poll ``condition`` until it returns something truthy; fail naming ``what`` (and the server log's tail)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if isinstance(value, np.ndarray) or value:  # arrays count as found; None, False, empty mean not yet
            return value
        time.sleep(poll)
    tail = ""
    if log is not None and log.exists():
        tail = "\n--- server log (tail) ---\n" + "\n".join(log.read_text(errors="replace").splitlines()[-25:])
    pytest.fail(f"timed out after {timeout:.0f}s waiting for {what}{tail}")


class ServerProcess:
    """A viewer server started as a subprocess, its output in ``log``; stopped by its pid only."""

    def __init__(self, args: List[str], log: Path, port: int):
        self.log = log
        self.port = port
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")  # modest CPU on a shared machine
        self._log_handle = open(log, "w")
        self.process = subprocess.Popen(
            args, cwd=REPO, stdout=self._log_handle, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )

    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def wait_listening(self, timeout: float = 120.0) -> None:
        def listening() -> bool:
            if self.process.poll() is not None:
                pytest.fail(f"the viewer process exited with {self.process.returncode}:\n{self.log.read_text()[-3000:]}")
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
                return sock.connect_ex(("127.0.0.1", self.port)) == 0

        wait_until(listening, timeout, f"the viewer to listen on port {self.port}", poll=0.5, log=self.log)

    def stop(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)  # the group of the process this test started
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=15)
        self._log_handle.close()


@pytest.fixture
def browser(tmp_path: Path):
    """Headless Chromium driven by Selenium through Debian's chromedriver (no driver download)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium = shutil.which("chromium")
    chromedriver = shutil.which("chromedriver")
    assert chromium and chromedriver, "Debian packages chromium and chromium-driver are missing: run scripts/setup.sh"
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="chromium-profile-", dir=tmp_path)
    options.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(options=options, service=Service(chromedriver, log_output=str(tmp_path / "chromedriver.log")))
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


class ViewerPage:
    """The nerfstudio (viser) web client as seen by the user: stats text, control panel, render canvas."""

    def __init__(self, driver, log: Path, shots: Path):
        self.driver = driver
        self.log = log
        self.shots = shots

    def stats(self) -> Optional[Tuple[int, int, int]]:
        """(step, width, height) from the "Step: N / Resolution: WxHpx" panel text, None before it shows."""
        texts = self.driver.execute_script(
            "return Array.from(document.querySelectorAll('p')).map(p => p.innerText)"
            ".filter(t => t.startsWith('Step:'))"
        )
        match = STATS.search(texts[0]) if texts else None
        return tuple(int(g) for g in match.groups()) if match else None

    def wait_for_full_render(self, max_res: int, timeout: float = 90.0) -> Tuple[int, int, int]:
        """Wait until the server has sent its full-resolution render (longer side ``max_res``); returns stats.

        While the camera moves or the render speed is unknown, the viewer first sends smaller previews.
        """
        return wait_until(
            lambda: (lambda s: s if s is not None and max(s[1], s[2]) == max_res else None)(self.stats()),
            timeout, f"a render of {max_res} px (the Max res)", log=self.log,
        )

    def _control_input(self, label: str, css: str):
        from selenium.webdriver.common.by import By

        xpath = f"//label[normalize-space()='{label}']/ancestor::div[contains(@class, 'mantine-Flex-root')][1]"
        return self.driver.find_element(By.XPATH, xpath).find_element(By.CSS_SELECTOR, css)

    def set_max_res(self, rows: int) -> None:
        from selenium.webdriver.common.keys import Keys

        field = wait_until(
            lambda: self._find(lambda: self._control_input("Max res", "input.mantine-NumberInput-input")),
            60, "the Max res field", log=self.log,
        )
        field.send_keys(Keys.CONTROL, "a")
        field.send_keys(str(rows), Keys.ENTER)
        wait_until(lambda: field.get_attribute("value") == str(rows), 10, f"Max res to read {rows}")

    @staticmethod
    def _find(finder):
        from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException

        try:
            return finder()
        except (NoSuchElementException, StaleElementReferenceException):
            return None

    def output_type_field(self):
        return self._control_input("Output type", "input.mantine-Select-input")

    def _open_output_options(self) -> list:
        """The option elements of the open "Output type" dropdown (opening it when closed)."""
        from selenium.webdriver.common.by import By

        def options():
            listbox = self.output_type_field().get_attribute("aria-controls")
            found = self.driver.find_elements(By.CSS_SELECTOR, f"[id='{listbox}'] [role=option]") if listbox else []
            return [o for o in found if o.is_displayed() and o.get_attribute("textContent")]

        if not options():
            self.output_type_field().click()
        return wait_until(options, 10, "the Output type dropdown to open")

    def output_options(self) -> List[str]:
        """Entries of the "Output type" dropdown (the dropdown is left open)."""
        return [o.get_attribute("textContent") for o in self._open_output_options()]

    def select_output(self, name: str) -> None:
        option = next((o for o in self._open_output_options() if o.get_attribute("textContent") == name), None)
        assert option is not None, f"Output type has no {name} entry"
        option.click()
        wait_until(lambda: self.output_type_field().get_attribute("value") == name, 10, f"Output type to read {name}")

    def render_area(self, name: str) -> np.ndarray:
        """``(H, W, 3)`` uint8 middle of the 3D canvas in a screenshot (saved as ``name``.png).

        The middle 60% leaves out the axes gizmo (bottom left) and the training-camera frustums.
        """
        png = self.driver.get_screenshot_as_png()
        (self.shots / f"{name}.png").write_bytes(png)
        rect = self.driver.execute_script(
            "const c = document.querySelector('canvas[data-engine]'); return c && c.getBoundingClientRect().toJSON();"
        )
        assert rect, "the page has no three.js canvas"
        image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        scale = image.shape[1] / self.driver.execute_script("return window.innerWidth")
        x0, y0 = rect["left"] * scale, rect["top"] * scale
        w, h = rect["width"] * scale, rect["height"] * scale
        crop = image[int(y0 + 0.2 * h) : int(y0 + 0.8 * h), int(x0 + 0.2 * w) : int(x0 + 0.8 * w)]
        assert crop.size > 0, f"empty render area {rect}"
        return crop


def assert_not_blank(area: np.ndarray, what: str) -> None:
    gray = area.astype(np.float64).mean(axis=2)
    assert gray.std() > 2.0, f"{what}: the render area is flat (std {gray.std():.2f} grey levels)"


def mean_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean())


def wait_for_new_picture(page: ViewerPage, previous: np.ndarray, name: str, timeout: float = 60.0) -> np.ndarray:
    """Screenshots until the render area differs clearly from ``previous`` (a new output arrived)."""
    return wait_until(
        lambda: (lambda area: area if mean_abs_difference(area, previous) > 8.0 else None)(page.render_area(name)),
        timeout, f"the {name} render to replace the previous picture", poll=0.5, log=page.log,
    )


def test_ns_viewer_shows_render_and_depth_accumulation_outputs(trained_run, browser, tmp_path: Path):
    port = free_port()
    server = ServerProcess(
        [str(BIN / "ns-viewer"), "--load-config", str(trained_run["config_path"]),
         "--viewer.websocket-port", str(port), "--viewer.websocket-host", "127.0.0.1"],
        tmp_path / "ns-viewer.log", port,
    )
    try:
        server.wait_listening()
        browser.get(server.url())
        page = ViewerPage(browser, server.log, tmp_path)
        # Seen once under load: right after browser.get the title was still empty.
        wait_until(lambda: browser.title == "Viser", 30, "the page title to become Viser", log=server.log)
        wait_until(lambda: "Connected" in browser.find_element("tag name", "body").text, 30, "the client to connect")
        # Typing a max res also interrupts a full-size render the server may have started already.
        page.set_max_res(64)
        _, width, height = page.wait_for_full_render(64)
        assert min(width, height) > 0
        rgb = page.render_area("rgb")
        assert_not_blank(rgb, "rgb")

        options = page.output_options()
        assert {"rgb", "depth", "expected_depth", "accumulation"} <= set(options), options
        page.select_output("depth")
        depth = wait_for_new_picture(page, rgb, "depth")
        assert_not_blank(depth, "depth")
        page.select_output("accumulation")
        accumulation = wait_for_new_picture(page, depth, "accumulation")
        assert mean_abs_difference(accumulation, rgb) > 8.0
    finally:
        server.stop()


LIVE_TRAINING = textwrap.dedent(
    """
    import sys
    from pathlib import Path

    sys.path.insert(0, {tests_dir!r})
    from conftest import tiny_trainer_config, train

    config = tiny_trainer_config(Path({data!r}), Path({output_dir!r}), steps=100_000)
    config.vis = "viewer"
    config.viewer.websocket_port = {port}
    config.viewer.websocket_host = "127.0.0.1"
    config.viewer.quit_on_train_completion = True
    config.steps_per_save = 100_000
    train(config)
    """
)


def test_live_viewer_during_training(fern_dir: Path, browser, tmp_path: Path):
    port = free_port()
    script = tmp_path / "train_with_viewer.py"
    script.write_text(
        LIVE_TRAINING.format(tests_dir=str(TESTS_DIR), data=str(fern_dir), output_dir=str(tmp_path / "runs"), port=port)
    )
    server = ServerProcess([sys.executable, str(script)], tmp_path / "ns-train.log", port)
    try:
        server.wait_listening()
        browser.get(server.url())
        page = ViewerPage(browser, server.log, tmp_path)
        wait_until(lambda: "Pause Training" in browser.find_element("tag name", "body").text, 60,
                   "the Pause Training button of a running training", log=server.log)
        page.set_max_res(64)
        first_step = page.wait_for_full_render(64)[0]
        untrained = page.render_area("live_first")  # a flat grey at step 0: nothing learnt yet
        # While it trains, the trainer pushes re-renders with its step number.
        later_step = wait_until(
            lambda: (lambda s: s[0] if s is not None and s[0] > first_step else None)(page.stats()),
            120, "the viewer to show a later training step", poll=0.5, log=server.log,
        )
        trained = wait_for_new_picture(page, untrained, "live_later")
        assert later_step > first_step
        assert_not_blank(trained, f"live render at step {later_step}")
        assert server.process.poll() is None, "training stopped while the viewer was connected"
    finally:
        server.stop()
