"""End to end: the page of `rascene viz` in a real headless Chromium (Debian's package), driven
over the Chrome DevTools Protocol, against the real rascened in simulation mode with one point
target: the target is drawn where it is in a screenshot, on the heatmap and from above, and the
page goes on when the daemon restarts.

Runs when RASCENED_BIN names the daemon binary and Chromium is installed (`chromium` on PATH,
or RASCENE_CHROMIUM); with RASCENE_BROWSER_REQUIRED=1 (CI) a missing Chromium fails instead.
"""

import base64
import contextlib
import io
import json
import os
import shutil
import subprocess
import time
import urllib.request
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from test_recording import RecordedDaemon
from test_viz import (
    DAEMON_BIN,
    MIN_RANGE_M,
    TARGET_AZIMUTH_DEG,
    TARGET_RANGE_M,
    VIRIDIS_TOP,
    Viz,
    start_daemon,
    target_m,
)

CHROMIUM = os.environ.get("RASCENE_CHROMIUM") or shutil.which("chromium")
BROWSER_REQUIRED = os.environ.get("RASCENE_BROWSER_REQUIRED") == "1"
pytestmark = [
    pytest.mark.skipif(not DAEMON_BIN, reason="RASCENED_BIN is not set"),
    pytest.mark.skipif(
        not CHROMIUM and not BROWSER_REQUIRED, reason="no chromium (apt install chromium)"
    ),
]

VIEWPORT = (1280, 900)
BROWSER_START_TIMEOUT_S = 30.0
FRAMES_TIMEOUT_S = 30.0
FRAMES_WANTED = 5
# The detection marker (5 px radius) and the target's interpolated position.
MARKER_TOLERANCE_PX = 8.0
DETECTION_COLOUR = np.array([255, 0, 255])


class Browser:
    """Headless Chromium and one page of it, over the DevTools protocol."""

    def __init__(self, directory: Path) -> None:
        if not CHROMIUM:
            pytest.fail("RASCENE_BROWSER_REQUIRED=1 and no chromium (apt install chromium)")
        from websockets.sync.client import connect

        self._stderr_path = directory / "chromium.stderr"
        with open(self._stderr_path, "wb") as stderr:
            # Flags for a closed network: no background connections, no first-run work.
            self.process = subprocess.Popen(
                [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", f"--user-data-dir={directory / 'chromium-profile'}",
                 "--remote-debugging-port=0", f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}",
                 "about:blank"],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr,
            )  # fmt: skip
        port = self._devtools_port()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as reply:
            targets = json.load(reply)
        page = next(t for t in targets if t["type"] == "page")
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
        )
        self._next_id = 0
        width, height = VIEWPORT
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=1, mobile=False)  # fmt: skip

    def _devtools_port(self) -> int:
        deadline = time.monotonic() + BROWSER_START_TIMEOUT_S
        while time.monotonic() < deadline:
            for line in self._stderr_path.read_text(errors="replace").splitlines():
                if line.startswith("DevTools listening on ws://127.0.0.1:"):
                    return int(line.split("127.0.0.1:", 1)[1].split("/", 1)[0])
            if self.process.poll() is not None:
                break
            time.sleep(0.05)
        log = self._stderr_path.read_text(errors="replace")[-2000:]
        pytest.fail(f"chromium did not start: {log}")

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._next_id += 1
        self.ws.send(json.dumps({"id": self._next_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv(timeout=30))
            if reply.get("id") == self._next_id:
                assert "error" not in reply, f"{method}: {reply['error']}"
                return reply["result"]

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        assert "exceptionDetails" not in result, result["exceptionDetails"]
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float, what: str) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if value := self.evaluate(expression):
                return value
            time.sleep(0.1)
        pytest.fail(f"{what}: not within {timeout_s} s")

    def screenshot(self) -> npt.NDArray[np.uint8]:
        from PIL import Image

        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        image = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
        assert image.shape[:2] == (VIEWPORT[1], VIEWPORT[0])
        return image

    def close(self) -> None:
        self._stack.close()
        self.process.kill()
        self.process.wait()


@dataclass
class Shown:
    prefix: str
    directory: Path
    daemon: RecordedDaemon
    browser: Browser


@pytest.fixture(scope="module")
def shown(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Shown]:
    directory = tmp_path_factory.mktemp("viz-page")
    prefix = f"rascene-page-{os.getpid()}-{uuid.uuid4().hex[:12]}"
    viz = Viz(prefix, directory)
    daemons = [start_daemon(directory, prefix)]
    browser = None
    try:
        browser = Browser(directory)
        browser.call("Page.navigate", url=viz.page_url)
        wait_for_frames(browser, FRAMES_WANTED)
        shown = Shown(prefix, directory, daemons[0], browser)
        yield shown
        daemons.append(shown.daemon)
    finally:
        if browser is not None:
            browser.close()
        viz.stop()
        for daemon in daemons:
            daemon.stop()


def wait_for_frames(browser: Browser, at_least: int) -> int:
    return int(
        browser.wait_for(
            f"window.rasceneView && rasceneView.frames >= {at_least} && rasceneView.frames",
            FRAMES_TIMEOUT_S,
            f"{at_least} frames drawn",
        )
    )


def geometry(browser: Browser) -> dict[str, Any]:
    """Where the page draws the target, and the canvases' boxes, in page pixels."""
    x, y, _ = (float(v) for v in target_m())
    return browser.evaluate(f"""(() => {{
        const box = (id) => {{ const b = document.getElementById(id).getBoundingClientRect();
                               return [b.left, b.top, b.width, b.height]; }};
        return {{ target: rasceneView.project({x}, {y}), sensor: rasceneView.project(0, 0),
                  axes: rasceneView.axes, plan: box("top-down") }};
    }})()""")


def crop(image: npt.NDArray[np.uint8], box: list[float]) -> tuple[npt.NDArray[np.uint8], int, int]:
    left, top, width, height = (round(v) for v in box)
    return image[top : top + height, left : left + width], left, top


def check_target_drawn(browser: Browser) -> None:
    g = geometry(browser)
    image = browser.screenshot()
    (tx, ty), (sx, sy) = g["target"], g["sensor"]
    # From above: the target is right of the sensor (+x) and beyond it (up the page).
    assert tx > sx and ty < sy, g
    plan, left, top = crop(image, g["plan"])
    magenta = np.all(np.abs(plan.astype(int) - DETECTION_COLOUR) <= 40, axis=-1)
    assert magenta.any(), "no detection drawn"
    rows, columns = np.nonzero(magenta)
    distance = np.hypot(columns + left - tx, rows + top - ty)
    assert distance.min() <= MARKER_TOLERANCE_PX, f"nearest marker {distance.min():.1f} px away"

    # The heatmap: the yellowest cell beyond the near range is the target's range and azimuth.
    (r0, dr, n_range), (a0, da, n_azimuth) = g["axes"]["range_m"], g["axes"]["azimuth_deg"]
    target_r = round((TARGET_RANGE_M - r0) / dr)
    target_a = round((TARGET_AZIMUTH_DEG - a0) / da)
    near_r = int(np.ceil((MIN_RANGE_M - r0) / dr))
    best, best_cell = None, None
    # Every cell centre in one evaluation.
    centres = browser.evaluate(
        f"Array.from({{length: {n_range}}}, (_, r) => Array.from({{length: {n_azimuth}}}, "
        f"(_, a) => rasceneView.cell(r, a)))"
    )
    for r in range(near_r, n_range):
        for a in range(n_azimuth):
            x, y = centres[r][a]
            pixel = image[int(y), int(x)].astype(int)
            distance_to_top = int(np.abs(pixel - VIRIDIS_TOP).max())
            if best is None or distance_to_top < best:
                best, best_cell = distance_to_top, (r, a)
    assert best is not None and best <= 2, f"no cell at the top of the scale ({best})"
    assert best_cell is not None
    assert abs(best_cell[0] - target_r) <= 1 and abs(best_cell[1] - target_a) <= 1, (
        f"strongest cell {best_cell}, target {(target_r, target_a)}"
    )


def test_the_target_is_drawn_where_it_is(shown: Shown) -> None:
    check_target_drawn(shown.browser)


def test_the_status_is_shown(shown: Shown) -> None:
    text = shown.browser.wait_for(
        "rasceneView.status && document.getElementById('status').textContent",
        5.0,
        "the status panel",
    )
    assert "frames/s" in text and "RF" in text
    # The panel shows the daemon's own figures, read here at the same instant as the text. How
    # many frames a loaded host let the real-time simulated board make is not the page's to
    # judge (test_viz checks the rate): positive, never above the board's 10 per second.
    rate, rounded, shown_text = shown.browser.evaluate(
        "[rasceneView.status.frames_per_s, rasceneView.status.frames_per_s.toFixed(1),"
        " document.getElementById('status').textContent]"
    )
    assert 0.0 < rate <= 12.0
    assert f"frames/s{rounded}RF" in shown_text, shown_text


def test_the_page_says_when_frames_stop_and_goes_on_when_the_daemon_restarts(
    shown: Shown,
) -> None:
    browser = shown.browser
    shown.daemon.interrupt()
    browser.wait_for(
        "getComputedStyle(document.getElementById('stale')).display === 'flex' && "
        "document.getElementById('stale').textContent",
        10.0,
        "the page saying no frames come",
    )
    drawn = int(browser.evaluate("rasceneView.frames"))
    shown.daemon = start_daemon(shown.directory, shown.prefix)
    wait_for_frames(browser, drawn + FRAMES_WANTED)
    assert browser.evaluate("getComputedStyle(document.getElementById('stale')).display") == "none"
    check_target_drawn(browser)
