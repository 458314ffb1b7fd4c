"""The calibration certificate in a real browser: headless Chromium (Debian's `chromium`,
which scripts/test.sh installs) opens the certificate of a simulated run through the Chrome
DevTools protocol, with no console error and no network request; its screenshot is not blank;
its PDF (printed by `gyrocal ... --pdf` with the same browser) has the expected text and pages.

GYROCAL_BIN names the command line (scripts/test.sh sets it).
"""

import asyncio
import base64
import json
import re
import shutil
import subprocess
import urllib.request

import pytest
from websockets.asyncio.client import connect

from png_check import png_colours
from test_attitude_output import gyrocal_bin

NEAR_CLOCKS = ["--max-time-offset-s", "0.5", "--terms", "K,bias,time_offset"]
LISTENING = re.compile(r"DevTools listening on (ws://\S+)")


def tool(*names):
    for n in names:
        found = shutil.which(n)
        if found:
            return found
    pytest.fail(f"none of {names} on PATH: apt-get install chromium poppler-utils")


@pytest.fixture(scope="module")
def cert(tmp_path_factory):
    d = tmp_path_factory.mktemp("cert") / "demo"
    result = subprocess.run(
        [gyrocal_bin(), "demo", "--duration-s", "1", "--quiet", *NEAR_CLOCKS,
         "--certificate", d, "--unit-model", "XG-100", "--unit-serial", "SN 0042",
         "--operator", "A. Lab", "--pdf", d / "certificate.pdf"],
        capture_output=True, text=True, timeout=900,
    )
    assert result.returncode == 0, result.stderr
    return d


async def visit(browser_ws, url):
    """Opens `url` in the headless browser's page; returns the page's events and a
    screenshot (PNG bytes)."""
    port = re.search(r":(\d+)/", browser_ws)[1]
    pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list"))
    page = next(p for p in pages if p["type"] == "page")
    events, next_id = [], 0
    async with connect(page["webSocketDebuggerUrl"], max_size=None) as ws:
        async def call(method, **params):
            nonlocal next_id
            next_id += 1
            mine = next_id
            await ws.send(json.dumps({"id": mine, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == mine:
                    assert "error" not in msg, msg
                    return msg.get("result", {})
                events.append(msg)

        for domain in ["Page", "Network", "Runtime", "Log"]:
            await call(f"{domain}.enable")
        await call("Page.navigate", url=url)
        while not any(e.get("method") == "Page.loadEventFired" for e in events):
            events.append(json.loads(await ws.recv()))
        # Let late errors (a blocked fetch, a script) arrive.
        try:
            while True:
                events.append(json.loads(await asyncio.wait_for(ws.recv(), timeout=1.0)))
        except asyncio.TimeoutError:
            pass
        shot = await call("Page.captureScreenshot", format="png")
    return events, base64.b64decode(shot["data"])


def test_the_certificate_opens_in_chromium_without_errors_or_requests(cert, tmp_path):
    browser = tool("chromium", "chromium-browser", "google-chrome")
    proc = subprocess.Popen(
        [browser, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--remote-debugging-port=0", f"--user-data-dir={tmp_path / 'profile'}",
         "--window-size=1000,1400", "about:blank"],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        for line in proc.stderr:
            m = LISTENING.search(line)
            if m:
                break
        else:
            pytest.fail("the browser printed no DevTools address")
        url = (cert / "certificate.html").resolve().as_uri()
        events, shot = asyncio.run(asyncio.wait_for(visit(m[1], url), timeout=120))
    finally:
        proc.kill()
        proc.wait()
    requests = [e["params"]["request"]["url"] for e in events
                if e.get("method") == "Network.requestWillBeSent"]
    assert requests and requests[0] == url
    fetched = [u for u in requests if u != url and not u.startswith("data:")]
    assert not fetched, f"the certificate fetched {fetched}"
    errors = [e for e in events if e.get("method") in ("Runtime.exceptionThrown",)
              or (e.get("method") == "Runtime.consoleAPICalled"
                  and e["params"]["type"] in ("error", "warning", "assert"))
              or (e.get("method") == "Log.entryAdded"
                  and e["params"]["entry"]["level"] in ("error", "warning"))]
    assert not errors, f"console: {errors}"
    (w, h), colours = png_colours(shot, step=97)
    assert w >= 800 and h >= 600, (w, h)
    assert len(colours) > 20, f"only {len(colours)} colours: a blank page?"


def test_the_pdf_has_the_certificate_on_a_few_pages(cert):
    pdf = cert / "certificate.pdf"
    assert pdf.read_bytes()[:5] == b"%PDF-"
    info = subprocess.run([tool("pdfinfo"), pdf], capture_output=True, text=True, check=True)
    pages = int(re.search(r"^Pages:\s+(\d+)", info.stdout, re.M)[1])
    # The unit, reference and results tables, the checks and three plots on A4.
    assert 3 <= pages <= 8, f"{pages} pages"
    text = subprocess.run([tool("pdftotext"), "-layout", pdf, "-"],
                          capture_output=True, text=True, check=True).stdout
    for needle in ["Gyro calibration certificate", "XG-100", "SN 0042", "A. Lab", "NOT JUDGED",
                   "SHA-256", "scale_factor_error_ppm.x", "Hold-out check", "Issued by gyrocal"]:
        assert needle in text, f"the PDF lacks {needle!r}"
