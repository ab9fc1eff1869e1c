"""A loopback HTTP proxy in front of rerun's web-viewer server that keeps the page from calling out.

The Rerun web viewer, once in the browser, sends usage analytics, checks GitHub
for a newer release, fetches the examples list and a Google font, whatever the
server was told (``CI=1`` only quiets the server process). Serving the page
with a Content-Security-Policy that allows nothing but this proxy and the
recording's gRPC port makes the browser refuse those requests, so reviewing a
campaign in a browser sends nothing anywhere. Requests whose Host is not the
loopback address are refused too (a guard against DNS rebinding).
"""

from __future__ import annotations

import http.client
import shutil
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from ..errors import ViewerError
from .rerun_tool import LOOPBACK

UPSTREAM_TIMEOUT_S = 30.0
_HOP_BY_HOP = {"connection", "keep-alive", "transfer-encoding", "te", "trailer", "upgrade",
               "proxy-authenticate", "proxy-authorization", "content-security-policy"}


def content_security_policy(grpc_port: int) -> str:
    """What the viewer page may load: its own files, inline code, wasm, and the recording's stream."""
    return "; ".join([
        "default-src 'none'",
        "script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        "font-src 'self' data:",
        "media-src 'self' blob:",
        "worker-src 'self' blob:",
        f"connect-src 'self' http://{LOOPBACK}:{grpc_port}",
        "base-uri 'none'",
        "form-action 'none'",
    ])


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    # One request per connection: simple, and the page only fetches a handful of files.
    protocol_version = "HTTP/1.0"
    error_content_type = "text/plain"

    def do_GET(self) -> None:
        self._forward(send_body=True)

    def do_HEAD(self) -> None:
        self._forward(send_body=False)

    def _forward(self, *, send_body: bool) -> None:
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        if host not in (LOOPBACK, "localhost"):
            self.send_error(403, "only http://127.0.0.1 is served")
            return
        upstream = http.client.HTTPConnection(LOOPBACK, self.server.upstream_port,
                                              timeout=UPSTREAM_TIMEOUT_S)
        try:
            headers = {"Accept-Encoding": self.headers.get("Accept-Encoding", "identity")}
            upstream.request(self.command, self.path, headers=headers)
            resp = upstream.getresponse()
            self.send_response(resp.status, resp.reason)
            for name, value in resp.getheaders():
                if name.lower() not in _HOP_BY_HOP:
                    self.send_header(name, value)
            self.send_header("Content-Security-Policy", self.server.csp)
            self.send_header("Referrer-Policy", "no-referrer")
            self.end_headers()
            if send_body:
                shutil.copyfileobj(resp, self.wfile, 1 << 16)
        except (OSError, http.client.HTTPException):
            # The viewer went away or the browser hung up: nothing useful to say to either.
            self.close_connection = True
        finally:
            upstream.close()

    def log_message(self, format: str, *args: object) -> None:
        pass


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False

    def __init__(self, port: int, upstream_port: int, csp: str) -> None:
        self.upstream_port = upstream_port
        self.csp = csp
        super().__init__((LOOPBACK, port), _Handler)


class CspProxy:
    """Serves ``http://127.0.0.1:port/`` from rerun's web server at ``upstream_port``; a context manager."""

    def __init__(self, port: int, upstream_port: int, grpc_port: int) -> None:
        try:
            self._server = _Server(port, upstream_port, content_security_policy(grpc_port))
        except OSError as exc:
            raise ViewerError(f"cannot serve the web viewer on {LOOPBACK}:{port}: {exc.strerror}") from exc
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="ruanvision-web-proxy", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._thread.is_alive():
            self._server.shutdown()
            self._thread.join(timeout=5)
        self._server.server_close()

    def __enter__(self) -> CspProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
