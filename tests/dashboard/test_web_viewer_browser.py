"""The live dashboard in a real browser: headless Chromium (SwiftShader) opens the served web viewer.

Runs `marble up` in real time (its own router port, robot name and viewer ports), opens the URL the dashboard
prints, waits for the 43 MB wasm viewer to load and draw, and keeps a screenshot at artifacts/dashboard.png
(CI keeps it as an artifact). Needs Debian's `chromium` (`apt-get install -y chromium`); skipped without it.
Talks to Chromium over the DevTools protocol with a small stdlib WebSocket client (no extra dependency).
"""

from __future__ import annotations

import base64
import json
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from marble.runtime.config import free_port

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
ARTIFACT = ROOT / "artifacts" / "dashboard.png"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
VIEWPORT = (1600, 1000)
RENDER_FIRST_S = 20.0  # the wasm viewer takes 15-25 s to load and draw under SwiftShader here
RENDER_MAX_S = 90.0  # ... and longer when the machine is busy
MIN_COLOURFUL = 0.02  # share of strongly coloured pixels: the heat map alone is ~4 %, an empty viewer ~0.3 %


def colourful_share(path: Path) -> float:
    """Share of pixels with a strong colour (max - min channel > 80): heat map, plot lines, the arm's scene."""
    with Image.open(path) as im:
        px = np.asarray(im.convert("RGB"), dtype=int)
    return float(((px.max(axis=2) - px.min(axis=2)) > 80).mean())


class DevTools:
    """The smallest DevTools client: one page target, JSON-RPC over a client-masked WebSocket."""

    def __init__(self, ws_url: str) -> None:
        m = re.match(r"ws://([^:/]+):(\d+)(/.*)", ws_url)
        assert m, ws_url
        self.sock = socket.create_connection((m[1], int(m[2])), timeout=120)  # a busy page answers late
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {m[3]} HTTP/1.1\r\nHost: {m[1]}:{m[2]}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
                          .encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert b" 101 " in head.split(b"\r\n")[0], head
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def _send(self, text: str) -> None:
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        header = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                  bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                                  bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def _exact(self, n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("DevTools closed the socket")
            buf += chunk
        return bytes(buf)

    def _recv(self) -> dict[str, Any]:
        message = b""
        while True:
            b0, b1 = self._exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._exact(8))[0]
            message += self._exact(n)
            if b0 & 0x80:  # FIN
                return json.loads(message)

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        self._send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = self._recv()
            if msg.get("id") == self.next_id:
                assert "error" not in msg, msg
                return msg.get("result", {})
            self.events.append(msg)

    def close(self) -> None:
        self.sock.close()


def wait_for(predicate, timeout_s: float, what: str):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise TimeoutError(what)


@pytest.fixture
def live_dashboard(tmp_path):  # type: ignore[no-untyped-def]
    """`marble up` in real time (250 Hz: light on a shared machine); yields the viewer URL."""
    logs = tmp_path / "logs"
    env = {**os.environ, "MARBLE_WEB_PORT": str(free_port()), "MARBLE_GRPC_PORT": str(free_port())}
    up = subprocess.Popen(
        [sys.executable, "-m", "marble", "up", "--duration", "90",
         "--rate", "250", "--scenario", "invaders", "--quiet", "--router", f"tcp/127.0.0.1:{free_port()}",
         "--robot", "browsertest", "--log-dir", str(logs)],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        log = logs / "dashboard.log"
        line = wait_for(lambda: log.exists() and next((x for x in log.read_text().splitlines() if " ready" in x), None),
                        60, "the dashboard did not print its ready line")
        url = re.search(r"http://\S+", line)
        assert url, f"no URL on the dashboard's ready line: {line!r}"
        yield url[0].rstrip(";")
    finally:
        os.killpg(up.pid, signal.SIGINT)
        try:
            up.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install -y chromium)")
@pytest.mark.timeout(240)
def test_web_viewer_renders_the_live_dashboard_in_headless_chromium(live_dashboard):
    url = live_dashboard
    assert url.startswith("http://127.0.0.1:") and "rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url, url
    port = free_port()
    profile = tempfile.mkdtemp(prefix="marble-chromium-")
    chromium = subprocess.Popen(
        [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
         f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}", f"--remote-debugging-port={port}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    devtools = None
    try:
        def page_ws() -> str | None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                    pages = [t for t in json.load(r) if t.get("type") == "page"]
            except OSError:
                return None
            return pages[0]["webSocketDebuggerUrl"] if pages else None

        devtools = DevTools(wait_for(page_ws, 30, "chromium's DevTools did not come up"))
        devtools.call("Network.enable")
        devtools.call("Log.enable")  # CSP refusals are reported here (the request is never created)
        devtools.call("Emulation.setDeviceMetricsOverride", width=VIEWPORT[0], height=VIEWPORT[1],
                      deviceScaleFactor=1, mobile=False)
        devtools.call("Page.navigate", url=url)
        ARTIFACT.parent.mkdir(parents=True, exist_ok=True)
        started = time.monotonic()
        time.sleep(RENDER_FIRST_S)
        while True:  # until the views have drawn (many colours), or RENDER_MAX_S
            shot = devtools.call("Page.captureScreenshot", format="png")
            ARTIFACT.write_bytes(base64.b64decode(shot["data"]))
            if colourful_share(ARTIFACT) > MIN_COLOURFUL or time.monotonic() - started > RENDER_MAX_S:
                break
            time.sleep(5.0)
        devtools.call("Runtime.evaluate", expression="1")  # collect the events queued so far
        requested = {e["params"]["requestId"]: e["params"]["request"]["url"] for e in devtools.events
                     if e.get("method") == "Network.requestWillBeSent"}
        blocked = {e["params"]["requestId"] for e in devtools.events if e.get("method") == "Network.loadingFailed"
                   and e["params"].get("blockedReason") == "csp"}
        devtools_log = [e for e in devtools.events if e.get("method") == "Log.entryAdded"]
    finally:
        if devtools is not None:
            devtools.close()
        chromium.terminate()
        try:
            chromium.wait(timeout=10)
        except subprocess.TimeoutExpired:
            chromium.kill()
        shutil.rmtree(profile, ignore_errors=True)
    with Image.open(ARTIFACT) as im:
        pixels = np.asarray(im.convert("RGB"), dtype=float)
    assert pixels.shape[:2] == (VIEWPORT[1], VIEWPORT[0]), pixels.shape
    assert pixels.var() > 200.0, f"the screenshot is blank (pixel variance {pixels.var():.1f}): {ARTIFACT}"
    share = colourful_share(ARTIFACT)
    assert share > MIN_COLOURFUL, f"only {100 * share:.2f} % coloured pixels in {ARTIFACT}: the views did not draw"
    local = re.compile(r"(https?|wss?)://127\.0\.0\.1[:/]|(data|blob|about):")
    outside = {rid: u for rid, u in requested.items() if not local.match(u)}
    sent = sorted(u for rid, u in outside.items() if rid not in blocked)
    assert not sent, f"the page sent requests beyond this machine (phone-home): {sent}"
    refused = sorted(set(re.findall(r"(?:Connecting to|Loading the \w+) '([^']+)' violates",
                                    " ".join(e["params"]["entry"].get("text", "") for e in devtools_log))))
    print(f"\nrefused by the page's Content-Security-Policy before any request was made: {refused}")
