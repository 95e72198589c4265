"""System test: `tpmp gcs web` as a process over a live swarm on the mock, in headless Chromium.

Selenium drives Debian's ``/usr/bin/chromium`` through ``/usr/bin/chromedriver``
(both given explicitly, so Selenium Manager never downloads a browser or a
driver). The test sees every UAV and edge drawn, sends a target by clicking
the map and confirming, watches the swarm move and the target turn covered,
holds and resumes the swarm from the buttons, and saves a screenshot
(set ``TPMP_DOCS_SCREENSHOT=1`` to refresh ``docs/img/web.png`` too).
"""

from __future__ import annotations

import io
import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from PIL import Image

pytest.importorskip("selenium", reason="selenium is not installed (the dev extra)")
pytest.importorskip("aiohttp", reason="the web extra (aiohttp) is not installed")

from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By

from agent.messages import State
from gcs.local import LocalSwarm, free_port_base
from gcs.session import Session
from tests.agent.swarm_proc import climb_fast, small_swarm

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(420)]

CHROMIUM, DRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")

FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--window-size=1400,900",
)  # fmt: skip


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[webdriver.Chrome]:
    if not (CHROMIUM.exists() and DRIVER.exists()):
        pytest.skip("no Chromium here: apt-get install chromium chromium-driver")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for f in FLAGS:
        opts.add_argument(f)
    opts.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    service = Service(executable_path=str(DRIVER), log_output=str(tmp_path / "chromedriver.log"))
    driver = webdriver.Chrome(options=opts, service=service)
    try:
        yield driver
    finally:
        driver.quit()


class TileServer(ThreadingHTTPServer):
    """A basemap on loopback: one green PNG for every tile asked, and the paths asked."""

    def __init__(self) -> None:
        buf = io.BytesIO()
        Image.new("RGB", (256, 256), (214, 232, 206)).save(buf, format="PNG")
        png, asked = buf.getvalue(), []
        self.asked: list[str] = asked

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                asked.append(self.path)
                self.send_response(200)
                self.send_header("Content-Type", "image/png")
                self.send_header("Content-Length", str(len(png)))
                self.end_headers()
                self.wfile.write(png)

            def log_message(self, *args: Any) -> None:
                pass

        super().__init__(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.serve_forever, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/{{z}}/{{x}}/{{y}}.png"


def until(pred: Callable[[], Any], timeout_s: float, what: str, why: Callable[[], str]) -> Any:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}\n{why()}")


def positions(driver: webdriver.Chrome) -> dict[int, tuple[float, float]]:
    got = driver.execute_script(
        "return Array.from(document.querySelectorAll('#layer-uavs .uav'))"
        ".map(g => [g.id, +g.dataset.x, +g.dataset.y])"
    )
    return {int(i.split("-")[1]): (x, y) for i, x, y in got}


def click_world(driver: webdriver.Chrome, x: float, y: float) -> None:
    """Click the map at local metres ``(x, y)``."""
    dx, dy = driver.execute_script(
        "const m = document.getElementById('map'); const c = m.getScreenCTM();"
        "const r = m.getBoundingClientRect();"
        "return [c.a * arguments[0] + c.e - (r.left + r.width / 2),"
        "        c.d * -arguments[1] + c.f - (r.top + r.height / 2)];",
        x,
        y,
    )
    area = driver.find_element(By.ID, "map")
    ActionChains(driver).move_to_element_with_offset(area, int(dx), int(dy)).click().perform()


def confirm(driver: webdriver.Chrome, expect: str, why: Callable[[], str]) -> None:
    until(lambda: driver.find_element(By.ID, "confirm").get_attribute("open") is not None, 10,
          "the confirmation dialog", why)  # fmt: skip
    assert expect in driver.find_element(By.ID, "confirm-text").text
    driver.find_element(By.ID, "confirm-ok").click()


def log_texts(driver: webdriver.Chrome) -> list[str]:
    return [li.text for li in driver.find_elements(By.CSS_SELECTOR, "#log li")]


def test_the_operator_flies_the_swarm_from_the_browser(
    tmp_path: Path, browser: webdriver.Chrome
) -> None:
    sw = LocalSwarm(small_swarm(3, 4), tmp_path / "swarm", area_half_m=250.0)
    climb_fast(sw.files.sitl, "px4")  # the take-off is not the point
    with sw:
        swarm = str(sw.files.swarm)
        with Session(sw.info, connect_timeout_s=30) as s:
            s.wait_for_swarm()
            ready: set[int] = set()
            deadline = time.time() + 90
            while len(ready) < 3 and time.time() < deadline:
                ready |= {
                    m.uav for _, _, m, _ in s.drain(0.2)
                    if isinstance(m, State) and m.phase == "ready"
                }  # fmt: skip
            assert len(ready) == 3, sw.log_tails()
        port = free_port_base(1, socket.SOCK_STREAM)
        tiles = TileServer()
        fence = "[[-240, -240], [240, -240], [240, 240], [-240, 240]]"
        (tmp_path / "map.toml").write_text(f'[map]\ntile_url = "{tiles.url}"\nfence = {fence}\n')
        web_log = tmp_path / "web.log"
        with web_log.open("w") as out:
            web = subprocess.Popen(
                [sys.executable, "-m", "tpmp", "gcs", "--swarm", swarm, "web", "--port",
                 str(port), "--map", str(tmp_path / "map.toml")],
                stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )  # fmt: skip

        def why() -> str:
            return f"--- web\n{web_log.read_text()}\n{sw.log_tails()}"

        try:
            url = f"http://127.0.0.1:{port}/"
            until(lambda: "serving the map" in web_log.read_text(), 60, "the web server", why)
            browser.get(url)
            uavs, edges = sw.info.uavs, sw.info.edges
            until(lambda: len(positions(browser)) == len(uavs), 30, "every UAV drawn", why)
            for a, b in edges:
                line = browser.find_element(By.ID, f"edge-{a}-{b}")
                assert line.get_attribute("visibility") == "visible"
                assert line.get_attribute("data-band") == "ok"
                assert float(line.get_attribute("data-length")) < sw.info.r_c
            for u in uavs:
                row = browser.find_element(By.ID, f"row-{u}").text
                assert "ready" in row, row
            assert browser.find_element(By.ID, "fence").get_attribute("class") == "fence"
            drawn_tiles = browser.find_elements(By.CSS_SELECTOR, "#layer-tiles image")
            assert drawn_tiles
            until(lambda: len(tiles.asked) >= len(drawn_tiles), 20, "the basemap's tiles", why)
            rate = until(lambda: browser.execute_script("return window.tpmp.rate"), 10,
                         "a measured update rate", why)  # fmt: skip
            print(f"page updates: {rate:.1f}/s")
            assert rate >= 5.0
            before = positions(browser)
            edge_before = browser.find_element(By.ID, f"edge-{edges[0][0]}-{edges[0][1]}")
            x1_before = float(edge_before.get_attribute("x1"))

            # a target by a click on the map, 100 m from the formation's centre
            cx = sum(p[0] for p in before.values()) / len(before)
            cy = sum(p[1] for p in before.values()) / len(before)
            tx, ty = cx + 100.0, cy - 60.0
            click_world(browser, tx, ty)
            confirm(browser, "Send a target at", why)
            target = until(
                lambda: browser.find_elements(By.CSS_SELECTOR, "#layer-targets .target"),
                30, "the target drawn", why,
            )[0]  # fmt: skip
            drawn = (float(target.get_attribute("cx")), -float(target.get_attribute("cy")))
            assert math.dist(drawn, (tx, ty)) < 3.0, (drawn, (tx, ty))
            assert any("accepted" in t for t in log_texts(browser))
            until(lambda: target.get_attribute("data-status") == "covered", 200,
                  "the target covered", why)  # fmt: skip
            after = positions(browser)
            moved = max(math.dist(before[u], after[u]) for u in uavs)
            assert moved > 20.0, f"the UAVs moved only {moved:.1f} m"
            edge_after = browser.find_element(By.ID, f"edge-{edges[0][0]}-{edges[0][1]}")
            assert float(edge_after.get_attribute("x1")) != x1_before
            for a, b in edges:  # every edge is drawn between its two UAVs, where they are now
                line = browser.find_element(By.ID, f"edge-{a}-{b}")
                ends = [(float(line.get_attribute(f"x{i}")), -float(line.get_attribute(f"y{i}")))
                        for i in (1, 2)]  # fmt: skip
                assert math.dist(ends[0], after[a]) < 1.0 and math.dist(ends[1], after[b]) < 1.0
            assert "covered" in target.find_element(By.TAG_NAME, "title").get_attribute(
                "textContent"
            )
            assert any("covered by UAV" in t for t in log_texts(browser))
            bands = {e.get_attribute("data-band") for e in browser.find_elements(
                By.CSS_SELECTOR, "#layer-edges .edge")}  # fmt: skip
            assert bands <= {"ok", "amber"}, bands

            # hold, then resume, from the buttons
            browser.find_element(By.ID, "btn-hold").click()
            confirm(browser, "Send HOLD to every UAV", why)
            until(lambda: all("hold" in browser.find_element(By.ID, f"row-{u}").text
                              for u in uavs), 30, "every UAV holding", why)  # fmt: skip
            sent = "operator: hold sent to the swarm"
            until(lambda: any(sent in t for t in log_texts(browser)), 10, "the log line", why)
            browser.find_element(By.ID, "btn-resume").click()
            confirm(browser, "Send RESUME to every UAV", why)
            until(lambda: all("ready" in browser.find_element(By.ID, f"row-{u}").text
                              for u in uavs), 60, "every UAV ready again", why)  # fmt: skip

            shot = tmp_path / "web.png"
            browser.save_screenshot(str(shot))
            assert shot.stat().st_size > 20_000
            if os.environ.get("TPMP_DOCS_SCREENSHOT"):
                shutil.copy(shot, Path(__file__).parents[2] / "docs" / "img" / "web.png")
            assert web.poll() is None, why()
        finally:
            web.terminate()
            web.wait(timeout=15)
            tiles.shutdown()
        assert web.returncode == 0, why()
