"""The dashboard's web viewer: Rerun's files served from a copy, behind a CSP, with nothing left on 0.0.0.0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import psutil
import pytest

from marble.runtime.config import free_port
from marble.services.dashboard.webview import ViewerServer

FILES = {"/index.html": b'<html><link href="https://fonts.googleapis.com/css" rel="stylesheet">viewer</html>',
         "/re_viewer.js": b"js", "/re_viewer_bg.wasm": b"\0asm" + bytes(1000)}


def fake_rerun_server() -> ThreadingHTTPServer:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = FILES.get("/index.html" if self.path == "/" else self.path)
            self.send_response(200 if body is not None else 404)
            self.send_header("Content-Type", "application/wasm" if self.path.endswith(".wasm") else "text/html")
            self.end_headers()
            self.wfile.write(body or b"")

        def log_message(self, format: str, *args: object) -> None:
            pass

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


def fetch(url: str) -> tuple[int, dict[str, str], bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), b""


def test_copied_viewer_files_are_served_after_rerun_s_server_is_gone():
    upstream = fake_rerun_server()
    viewer = ViewerServer("127.0.0.1", 0, None, grpc_port=9876).start()
    try:
        viewer.copy_from(upstream.server_address[1], (*FILES, "/favicon.svg"))
        upstream.shutdown()
        upstream.server_close()
        base = f"http://127.0.0.1:{viewer.port}"
        status, headers, body = fetch(base + "/")
        assert status == 200 and b"viewer" in body and b"googleapis" not in body, "the page, without Google Fonts"
        assert "connect-src 'self' http://*:9876" in headers["Content-Security-Policy"]
        assert fetch(base + "/re_viewer_bg.wasm")[2] == FILES["/re_viewer_bg.wasm"]
        assert fetch(base + "/favicon.svg")[0] == 404, "a 404 upstream stays a 404"
        assert fetch(base + "/anything-else")[0] == 404, "nothing is fetched once the copy is done"
    finally:
        viewer.close()


def test_copy_gives_up_with_a_clear_error_when_rerun_s_server_never_answers():
    viewer = ViewerServer("127.0.0.1", 0, None, grpc_port=9876)
    with pytest.raises(ConnectionError, match="did not answer"):
        viewer.copy_from(free_port(), tuple(FILES), timeout_s=0.5)
    viewer.close()


@pytest.mark.integration
@pytest.mark.timeout(90)
def test_the_running_dashboard_listens_only_on_loopback_and_serves_the_real_viewer(tmp_path):
    web = free_port()
    proc = subprocess.Popen([sys.executable, "-u", "-m", "marble.services.dashboard", "--robot", "webviewtest",
                             "--web-port",
                             str(web), "--grpc-port", str(free_port()), "--connect", f"tcp/127.0.0.1:{free_port()}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        line = ""
        while " ready" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
        assert " ready" in line, "the dashboard printed its ready line"
        tree = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
        listening = {(c.laddr.ip, c.laddr.port) for p in tree for c in p.net_connections(kind="inet")
                     if c.status == psutil.CONN_LISTEN}
        assert listening and all(ip == "127.0.0.1" for ip, _ in listening), listening
        assert len(tree) == 1, "Rerun's viewer server (it listens on every interface) is gone after the copy"
        status, _, body = fetch(f"http://127.0.0.1:{web}/re_viewer_bg.wasm")
        assert status == 200 and body[:4] == b"\0asm" and len(body) > 10_000_000, "Rerun's real wasm, from the copy"
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=20)
        if proc.stdout is not None:
            proc.stdout.close()
