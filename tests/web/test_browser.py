"""The commissioning page in a real headless Chromium (Debian's package, driven by Playwright) against
``carrier-appliance run`` with the synthetic camera: it loads, shows the live image, shows a result
after a PLC request and answers a test request."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
from pathlib import Path

import aiohttp
import pytest

from appliance.config import DEFAULT_MODEL_PATH
from appliance.loopback import free_loopback_port
from appliance.plc.link import ControlBits, RequestBlock, StatusBits

CHROMIUM = Path("/usr/bin/chromium")
# Never a browser of Playwright's own (it would download one); no network, no updater, no GPU.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run"]

playwright_api = pytest.importorskip("playwright.async_api", reason="the playwright package is not installed")
pytestmark = [
    pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} is missing: Debian's chromium package is not "
                       "installed (scripts/test installs it with apt-get)"),
    pytest.mark.skipif(not DEFAULT_MODEL_PATH.exists(), reason="the shipped landmark model is not in the tree"),
]


def _config(tmp_path: Path, plc_port: int, http_port: int) -> Path:
    path = tmp_path / "appliance.yaml"
    path.write_text("camera: {plugin: synthetic, options: {fps: 5, carrier_types: [euro_pallet],"
                    " start_depth_mm: 2100, end_depth_mm: 1900}}\n"
                    f"plc: {{options: {{role: server, host: 127.0.0.1, port: {plc_port}}}}}\n"
                    "diagnostics:\n"
                    f"  state_dir: {tmp_path / 'state'}\n"
                    "  images: {enabled: true}\n"
                    "  result_log: {enabled: true}\n"
                    f"  http: {{enabled: true, port: {http_port}, commissioning: true}}\n")
    return path


async def _wait_ready(url: str, proc: subprocess.Popen, timeout_s: float = 90.0) -> None:
    async with aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=5)) as client:
        async with asyncio.timeout(timeout_s):
            while proc.poll() is None:
                try:
                    async with client.get(f"{url}/healthz") as r:
                        if r.status == 200:
                            return
                except aiohttp.ClientError:
                    pass  # not listening yet
                await asyncio.sleep(0.2)
    raise AssertionError(f"carrier-appliance run ended with {proc.returncode} before it was ready")


async def _plc_request(port: int, request_id: int) -> None:
    from plugins.plc.modbus import ModbusPlcClient

    plc = ModbusPlcClient({"role": "server", "host": "127.0.0.1", "port": port})
    await plc.open()
    try:
        await plc.write_request(RequestBlock(ControlBits.REQUEST, request_id, 1, 2000.0, 0.0, 0.0, 1))
        async with asyncio.timeout(20):
            while True:
                block = await plc.read_response()
                if block.status & StatusBits.DONE and block.response_id == request_id:
                    break
                await asyncio.sleep(0.02)
        await plc.write_request(RequestBlock(0, request_id, 1, 2000.0, 0.0, 0.0, 2))
    finally:
        await plc.close()


async def test_the_page_shows_the_camera_a_plc_result_and_a_test_request(tmp_path):
    plc_port, http_port = free_loopback_port(), free_loopback_port()
    url = f"http://127.0.0.1:{http_port}"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "appliance.cli", "run", "--config",
                             str(_config(tmp_path, plc_port, http_port))],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        await _wait_ready(url, proc)
        async with playwright_api.async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                page = await browser.new_page(viewport={"width": 1400, "height": 1300})
                errors: list[str] = []
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                await page.goto(url + "/")
                # the image element reloads all the time: take its size in the moment it has one
                width = await page.wait_for_function("document.getElementById('live-colour').naturalWidth",
                                                     timeout=15000)
                assert await width.json_value() == 640  # the synthetic camera's colour frame
                await page.wait_for_selector("#overlay-colour polygon", state="attached", timeout=10000)
                assert await page.text_content("#health") == "READY"
                await _plc_request(plc_port, 1)
                row = page.locator("#results tr", has_text="plc").first
                await row.wait_for(timeout=10000)
                code = await row.locator("td").nth(4).text_content()
                assert code.split()[0] in ("OK", "LOW_CONFIDENCE", "NO_CARRIER", "TIMEOUT"), code
                await page.click("#test-button")
                await page.wait_for_function("document.getElementById('test-result').textContent.includes(':')",
                                             timeout=15000)
                assert (await page.text_content("#test-result")).split(":")[0].split()[0] in (
                    "OK", "LOW_CONFIDENCE", "NO_CARRIER", "OUT_OF_RANGE", "TIMEOUT")
                await page.locator("#results tr", has_text="page").first.wait_for(timeout=5000)
                await page.locator("#csv-link").wait_for(timeout=10000)
                await page.screenshot(path=str(tmp_path / "page.png"))
                assert not errors, errors
            finally:
                await browser.close()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            out = await asyncio.to_thread(proc.communicate, timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()
    assert proc.returncode == 0, out[0][-3000:]
