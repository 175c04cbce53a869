"""The report in a real browser: Debian's chromium, headless (scripts/install_chromium.sh
installs it; this test runs that script if chromium is missing), driven through the Chrome
DevTools protocol on a loopback port. The report is copied alone into another directory
and loaded from there as a file: no console error, no failed load, every image decoded
(naturalWidth > 0), the table of contents and the resolved scenario present; a screenshot
is kept beside it."""

from __future__ import annotations

import asyncio
import base64
import json
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from bus_support import stop_process

REPO = Path(__file__).resolve().parents[1]


def _chromium() -> str:
    exe = shutil.which("chromium")
    if exe is None:
        subprocess.run(["bash", str(REPO / "scripts" / "install_chromium.sh")], check=False, timeout=900)
        exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed and scripts/install_chromium.sh could not install it here")
    return exe


async def _cdp(ws_url: str, page_url: str, screenshot: Path) -> dict[str, Any]:
    from tornado.websocket import websocket_connect

    conn = await websocket_connect(ws_url, max_message_size=256 << 20)
    seq = 0
    events: list[dict[str, Any]] = []

    async def call(method: str, **params: Any) -> dict[str, Any]:
        nonlocal seq
        seq += 1
        mine = seq
        await conn.write_message(json.dumps({"id": mine, "method": method, "params": params}))
        while True:
            msg = await asyncio.wait_for(conn.read_message(), 60)
            assert msg is not None, "the browser closed the connection"
            data = json.loads(msg)
            if data.get("id") == mine:
                assert "error" not in data, data
                return data.get("result", {})
            events.append(data)

    for domain in ("Page", "Runtime", "Log", "Network"):
        await call(f"{domain}.enable")
    await call("Page.navigate", url=page_url)
    deadline = time.monotonic() + 60
    while not any(e.get("method") == "Page.loadEventFired" for e in events):
        assert time.monotonic() < deadline, "the page did not load"
        msg = await asyncio.wait_for(conn.read_message(), 60)
        assert msg is not None
        events.append(json.loads(msg))
    probe = ("JSON.stringify({images: Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth]),"
             "toc: document.querySelectorAll('nav a').length, sections: document.querySelectorAll('section').length,"
             "scenario: !!document.getElementById('scenario'), animation: !!document.getElementById('animation'),"
             "external: Array.from(document.querySelectorAll('[src]')).filter(e => !e.src.startsWith('data:')).length})")
    # every image decoded: wait for the decode promises, then read the sizes
    await call("Runtime.evaluate", expression="Promise.all(Array.from(document.images).map(i => i.decode()))",
               awaitPromise=True)
    result = await call("Runtime.evaluate", expression=probe, returnByValue=True)
    shot = await call("Page.captureScreenshot", format="png")
    screenshot.write_bytes(base64.b64decode(shot["data"]))
    conn.close()
    page = json.loads(result["result"]["value"])
    page["errors"] = [e for e in events if e.get("method") == "Runtime.exceptionThrown"
                      or (e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") == "error")
                      or (e.get("method") == "Log.entryAdded" and e["params"]["entry"].get("level") == "error")
                      or e.get("method") == "Network.loadingFailed"]
    return page


@pytest.mark.slow
def test_a_copied_report_shows_everything_in_chromium(tmp_path: Path):
    exe = _chromium()
    run = tmp_path / "run"
    base = [sys.executable, "-m", "relnav"]
    for args in (["run", "configs/thruster_manoeuvre.toml", "--out", str(run), "--set", "scenario.duration_s=10.0",
                  "--set", "filter.gate_probability=0.99"],
                 ["animate", str(run), "--frames", "8"], ["report", str(run)]):
        p = subprocess.run(base + args, cwd=REPO, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr[-3000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    page_file = elsewhere / "report.html"
    shutil.copy(run / "report.html", page_file)
    n_png = len(list(run.glob("*.png")))
    assert n_png >= 10

    profile = tmp_path / "profile"
    log = tmp_path / "chromium.log"
    with open(log, "wb") as f:
        browser = subprocess.Popen([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                    "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
                                    f"--user-data-dir={profile}", "--window-size=1200,1600", "about:blank"],
                                   stdout=f, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        port = None
        while port is None:
            assert browser.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, "chromium did not open its DevTools port:\n" + log.read_text()[-3000:]
            active = profile / "DevToolsActivePort"
            if active.exists() and len(active.read_text().split()) >= 2:
                port = int(active.read_text().split()[0])
            time.sleep(0.1)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            targets = [t for t in json.loads(r.read()) if t.get("type") == "page"]
        assert targets, "no page target"
        page = asyncio.run(_cdp(targets[0]["webSocketDebuggerUrl"], page_file.as_uri(), tmp_path / "report.png"))
    finally:
        stop_process(browser)
    assert page["errors"] == [], page["errors"]
    assert page["external"] == 0, "everything is embedded"
    images = page["images"]
    assert len(images) == n_png + 1, images  # every figure and the animation
    assert all(complete and width > 0 for _, complete, width in images), images
    assert page["toc"] == page["sections"] >= n_png + 3
    assert page["scenario"] and page["animation"]
    assert (tmp_path / "report.png").stat().st_size > 10_000
