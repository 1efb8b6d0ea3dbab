"""A local HTTP server for the download tests: one payload, Range support, and ways to misbehave.

``ModelServer`` (a context manager) serves ``payload`` at ``/<any name>`` on 127.0.0.1 in a
thread. ``cut_after``: close the connection after that many body bytes of the next responses
(the Content-Length still announces the whole); ``honour_range``: answer a Range request with
206 and the rest (else 200 and everything); ``requests`` logs (path, Range header) per request.
"""

from __future__ import annotations

import http.server
import re
import sys
import threading


class _QuietServer(http.server.ThreadingHTTPServer):
    """A client that hangs up mid-response (a test that stops reading) is expected, not an error to print."""

    daemon_threads = True

    def handle_error(self, request, client_address) -> None:
        if not isinstance(sys.exc_info()[1], ConnectionError):
            super().handle_error(request, client_address)


class ModelServer:
    def __init__(self, payload: bytes):
        self.payload = payload
        self.cut_after: int | None = None
        self.honour_range = True
        self.requests: list[tuple[str, str | None]] = []
        self.sent = 0
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args):  # quiet
                pass

            def do_GET(self):
                rng = self.headers.get("Range")
                server.requests.append((self.path, rng))
                body, start = server.payload, 0
                m = re.fullmatch(r"bytes=(\d+)-", rng or "")
                if m and server.honour_range:
                    start = int(m.group(1))
                    if start >= len(body):
                        self.send_response(416)
                        self.send_header("Content-Range", f"bytes */{len(body)}")
                        self.send_header("Content-Length", "0")
                        self.end_headers()
                        return
                    self.send_response(206)
                    self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
                else:
                    self.send_response(200)
                self.send_header("Content-Length", str(len(body) - start))
                self.send_header("Content-Type", "application/octet-stream")
                self.send_header("Accept-Ranges", "bytes")
                self.end_headers()
                chunk = body[start:] if server.cut_after is None else body[start : start + server.cut_after]
                # counted before the write: the client may read it all, and a test read ``sent``, before
                # this thread runs again
                server.sent += len(chunk)
                self.wfile.write(chunk)
                self.wfile.flush()
                if server.cut_after is not None:
                    self.close_connection = True

        self.httpd = _QuietServer(("127.0.0.1", 0), Handler)

    def url(self, name: str = "model.bin") -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/{name}"

    def __enter__(self) -> "ModelServer":
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
