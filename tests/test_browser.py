"""The page of `deeptiling serve` in headless Chromium (Debian's, /usr/bin/chromium), driven by Playwright:
the server is the real command, run with a tiny random network."""

import base64
import io
import json
import os
import re
import signal
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import interruptible, save_tiny_weights, stripes
from deeptiling import load

CHROMIUM = Path("/usr/bin/chromium")
TINY_FLAGS = ["--scales", "1", "--device", "cpu", "--precision", "fp32"]
START_SECONDS = 60
JOB_MS = 60_000  # the longest a job of these tests may take in the page


@pytest.fixture(scope="module")
def chromium():
    """Playwright's Chromium on Debian's browser; skipped without it here, a failure on CI."""
    if not CHROMIUM.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing; .ci/run installs it (apt-get install chromium)")
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM))
        yield browser
        browser.close()


class Server:
    """`deeptiling serve` in a process of its own, on a free port; `url` is the address it printed."""

    def __init__(self, folder: Path, *flags: str):
        self.workdir = folder / "work"
        weights = save_tiny_weights(folder / "tiny.pth")
        command = [sys.executable, "-m", "deeptiling.cli", "serve", "--port", "0", "--workdir", str(self.workdir),
                   "--weights", weights, *TINY_FLAGS, *flags]
        self.process = interruptible(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.url = self._address()

    def _address(self) -> str:
        found: list[str] = []
        reader = threading.Thread(target=lambda: found.append(self.process.stdout.readline()), daemon=True)
        reader.start()
        reader.join(START_SECONDS)
        match = re.match(r"deeptiling serve: (http://127\.0\.0\.1:\d+/) \(files in ", found[0] if found else "")
        if not match:
            self.process.kill()
            pytest.fail(f"serve did not print its address: {found} {self.process.stderr.read()}")
        return match.group(1)

    def api(self, path: str):
        with urllib.request.urlopen(self.url + path.lstrip("/")) as response:
            return json.loads(response.read())

    def stop(self) -> tuple[int, str]:
        self.process.send_signal(signal.SIGINT)
        try:
            _, err = self.process.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            raise
        return self.process.returncode, err


@pytest.fixture(scope="module")
def server(tmp_path_factory, chromium):
    s = Server(tmp_path_factory.mktemp("serve"), "--iterations", "5")
    yield s
    code, err = s.stop()
    assert code == 0 and "Traceback" not in err, err


@pytest.fixture(scope="module")
def slow_server(tmp_path_factory, chromium):
    """Jobs that run until cancelled: Adam runs every one of its iterations, where L-BFGS stopped the tiny
    network's 48 px extend after 29 (0.6 s), at times before the test's cancel came."""
    s = Server(tmp_path_factory.mktemp("serve_slow"), "--preset", "paper", "--iterations", "100000")
    yield s
    code, err = s.stop()
    assert code == 0 and "Traceback" not in err, err


@pytest.fixture
def wall(tmp_path) -> Path:
    path = tmp_path / "wall.png"
    Image.fromarray(stripes(48, 48)).save(path)
    return path


def open_page(chromium, server, tmp_path):
    page = chromium.new_page(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    page.goto(server.url)
    page.wait_for_selector("body[data-ready=true]")
    return page


def open_image(page, path: Path) -> None:
    page.set_input_files("#open", str(path))
    page.wait_for_function("document.getElementById('image-name').textContent.includes('48×48')")


def wait_for_image(page, name: str) -> None:
    page.wait_for_function(f"document.getElementById('image-name').textContent.startsWith({name!r})",
                           timeout=JOB_MS)


def downloaded(page, selector: str, tmp_path: Path) -> np.ndarray:
    with page.expect_download() as download:
        page.click(selector)
    path = tmp_path / download.value.suggested_filename
    download.value.save_as(path)
    return load(path).pixels


def test_extend_right_by_clicking_the_side(chromium, server, wall, tmp_path):
    page = open_page(chromium, server, tmp_path)
    open_image(page, wall)
    before = page.text_content("#zoom-level")
    page.mouse.move(400, 400)
    page.mouse.wheel(0, -400)  # zoom in, around the pointer
    assert page.text_content("#zoom-level") != before
    page.click("#zoom-fit")
    page.click(".side[data-direction=right]")
    wait_for_image(page, "wall_right · 96×48")
    page.wait_for_selector("#metrics td")  # the evaluation's numbers
    assert "gram" in page.text_content("#metrics") and page.is_visible("#report")
    assert page.text_content("#status") == "extend right: done"
    result = downloaded(page, "#download-png", tmp_path)
    assert result.shape == (48, 96, 3) and np.array_equal(result[:, :48], stripes(48, 48))
    assert downloaded(page, "#download-tif", tmp_path).shape == (48, 96, 3)
    page.screenshot(path=str(tmp_path / "page.png"))
    page.close()


def test_paint_a_mask_and_fill_it(chromium, server, tmp_path):
    path = tmp_path / "wall.png"
    Image.fromarray(stripes(64, 64)).save(path)
    page = open_page(chromium, server, tmp_path)
    page.set_input_files("#open", str(path))
    page.wait_for_function("document.getElementById('image-name').textContent.includes('64×64')")
    page.click("#zoom-one")  # one image pixel per screen pixel: the brush's size is in screen pixels
    box = page.locator("#canvas").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.click("#tool-brush")
    page.fill("#brush-size", "20")
    page.mouse.move(cx - 20, cy)
    page.mouse.down()
    page.mouse.move(cx + 20, cy, steps=5)
    page.mouse.up()
    page.click("#tool-eraser")  # erase the stroke's right end again
    page.mouse.move(cx + 20, cy)
    page.mouse.down()
    page.mouse.up()
    page.click("#fill")
    wait_for_image(page, "wall_filled · 64×64")
    filled = downloaded(page, "#download-png", tmp_path)
    job = server.api("/api/jobs")["jobs"][-1]
    assert job["kind"] == "fill" and job["status"] == "done"
    mask = Image.open(io.BytesIO(urllib.request.urlopen(f"{server.url}api/images/{job['mask']}/image.png").read()))
    missing = np.asarray(mask.convert("L")) >= 128
    assert 100 < missing.sum() < 64 * 64 / 2  # the stroke, less what was erased
    original = stripes(64, 64)
    assert np.array_equal(filled[~missing], original[~missing])  # the known pixels, bit-exact
    assert not np.array_equal(filled[missing], original[missing])
    page.close()


def test_a_queued_job_and_a_running_one_are_cancelled(chromium, slow_server, tmp_path):
    page = open_page(chromium, slow_server, tmp_path)
    buffer = io.BytesIO()
    Image.fromarray(stripes(48, 48)).save(buffer, format="PNG")
    data = base64.b64encode(buffer.getvalue()).decode()
    transfer = page.evaluate_handle("""(data) => {
        const bytes = Uint8Array.from(atob(data), (c) => c.charCodeAt(0));
        const transfer = new DataTransfer();
        transfer.items.add(new File([bytes], "dropped.png", {type: "image/png"}));
        return transfer;
    }""", data)
    page.dispatch_event("#viewport", "drop", {"dataTransfer": transfer})  # drag and drop
    page.wait_for_function("document.getElementById('image-name').textContent.startsWith('dropped · 48×48')")
    page.click(".side[data-direction=down]")
    page.wait_for_function("document.getElementById('status').textContent.includes('it ')", timeout=JOB_MS)
    page.click("#tileable")
    page.wait_for_selector("#queue li.queued:has-text('tileable: waiting, 1st in line')")
    assert page.locator("#progress").evaluate("p => p.value") >= 0
    page.click("#queue li.queued button")  # drop the waiting job
    page.wait_for_selector("#queue li.cancelled:has-text('tileable: cancelled')")
    page.click("#cancel")
    page.wait_for_selector("#queue li.cancelled:has-text('extend down: cancelled')", timeout=JOB_MS)
    statuses = [(j["kind"], j["status"]) for j in slow_server.api("/api/jobs")["jobs"]]
    assert statuses == [("extend", "cancelled"), ("tileable", "cancelled")]
    assert page.text_content("#image-name").startswith("dropped")  # no result replaced the image
    page.close()
