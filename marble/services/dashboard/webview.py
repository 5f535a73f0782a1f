"""The web viewer as marble serves it: Rerun's viewer files behind a Content-Security-Policy that keeps the
page on this machine.

Rerun's own web server (``rr.serve_web_viewer``) serves a page whose viewer, in the browser, sends usage
analytics (``tel.rerun.io``), checks GitHub for releases, fetches an examples manifest and Google Fonts; no
process-side setting turns that off (seen with headless Chromium: tests/dashboard/test_web_viewer_browser.py).
So the dashboard runs Rerun's server on an internal port, only while it copies its files (that server listens on
every interface and has no bind option: :meth:`ViewerServer.copy_from`), and serves them itself, adding a CSP whose
``connect-src`` allows only this page's origin and the Rerun gRPC (data) port: the browser refuses every other
request before it is sent. The Google Fonts links are dropped from the page (the viewer has its own fonts).

No rerun import here: this is plain HTTP in a daemon thread. Files are fetched from the internal server once
and kept in memory (the 43 MB wasm included), so each browser costs one copy, not a re-fetch.
"""

from __future__ import annotations

import re
import threading
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

PASS_HEADERS = ("Content-Type", "rerun-final-length")


def content_security_policy(grpc_port: int) -> str:
    return "; ".join([
        "default-src 'self'",
        "script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'",  # the page's inline loader; the viewer's wasm
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        "font-src 'self' data:",
        f"connect-src 'self' http://*:{grpc_port} https://*:{grpc_port}",  # the recording, over gRPC-web
        "worker-src 'self' blob:",
        "frame-ancestors 'self'",
    ])


def strip_external(html: bytes) -> bytes:
    """The page without its links to Google Fonts (preconnect and stylesheet)."""
    return re.sub(rb"<link[^>]*fonts\.(googleapis|gstatic)\.com[^>]*>", b"", html, flags=re.S)


class ViewerServer:
    """Serves ``http://BIND:PORT/`` from Rerun's internal viewer server with the CSP above."""

    def __init__(self, bind: str, port: int, upstream_port: int | None, grpc_port: int) -> None:
        self.upstream = None if upstream_port is None else f"http://127.0.0.1:{upstream_port}"
        self.csp = content_security_policy(grpc_port)
        self._cache: dict[str, tuple[int, dict[str, str], bytes]] = {}
        self._lock = threading.Lock()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                status, headers, body = owner.get(self.path.split("?", 1)[0])
                self.send_response(status)
                for k, v in headers.items():
                    self.send_header(k, v)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Content-Security-Policy", owner.csp)
                self.send_header("Cache-Control", "no-cache")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, format: str, *args: object) -> None:
                pass

        self.httpd = ThreadingHTTPServer((bind, port), Handler)
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="viewer-http", daemon=True)

    def start(self) -> ViewerServer:
        self._thread.start()
        return self

    def get(self, path: str) -> tuple[int, dict[str, str], bytes]:
        path = "/index.html" if path in ("", "/") else path
        with self._lock:
            cached = self._cache.get(path)
        if cached is not None:
            return cached
        if self.upstream is None:  # every file was copied; Rerun's server is gone
            return 404, {}, b""
        try:
            with urllib.request.urlopen(self.upstream + path, timeout=30) as r:
                status, body = r.status, r.read()
                headers = {k: r.headers[k] for k in PASS_HEADERS if r.headers[k] is not None}
        except urllib.error.HTTPError as exc:
            return exc.code, {}, b""
        except OSError:
            return 502, {"Content-Type": "text/plain"}, b"the Rerun viewer server is not reachable"
        if path == "/index.html":
            body = strip_external(body)
            headers["rerun-final-length"] = str(len(body))
        with self._lock:
            self._cache[path] = (status, headers, body)
        return status, headers, body

    def copy_from(self, upstream_port: int, paths: tuple[str, ...], timeout_s: float = 30.0) -> None:
        """Copy ``paths`` from Rerun's server on ``upstream_port`` (waiting for it to answer), then serve only
        the copies: the caller may stop that server."""
        import time

        self.upstream = f"http://127.0.0.1:{upstream_port}"
        deadline = time.monotonic() + timeout_s
        while self.get("/index.html")[0] == 502:
            if time.monotonic() > deadline:
                raise ConnectionError(f"Rerun's viewer server on port {upstream_port} did not answer in {timeout_s} s")
            with self._lock:
                self._cache.pop("/index.html", None)
            time.sleep(0.1)
        for path in paths:
            self.get(path)
        self.upstream = None

    def close(self) -> None:
        if self._thread.is_alive():  # shutdown() waits for serve_forever(), which never ran if not started
            self.httpd.shutdown()
        self.httpd.server_close()
