"""The teleop page's server: standard library only (`http.server`), on 127.0.0.1, behind a random token.

    server = TeleopServer(session, host="127.0.0.1", port=0).start()
    print(server.url)        # http://127.0.0.1:PORT/?token=...   (the only way in)
    ...
    server.stop()

Routes (every one needs `?token=TOKEN`; without it, or with another: 403):

| route | what |
|---|---|
| GET / | the page (`page.html`, package data) |
| GET /scene | the env's scene from above as JSON, `{"scene": ...}` (`envs.picture.EnvPicture.scene_data`; null for an env without one): the page draws the state over it |
| GET /image | the latest frame of a MuJoCo env (Gymnasium's, or a Brax task stepped from the host) drawn by MuJoCo (JPEG, `host.teleop.frames`); 404 before one is drawn |
| GET /frame?after=SEQ | the latest frame (JSON) once its `seq` exceeds SEQ, or after a second whatever it is (a long poll) |
| POST /input | one message of the page (JSON, `session.FIELDS`): 204; a malformed one: 400 and its one-line reason |

A refused request changes nothing and never stops the run; each request
from the page also counts as the page being there (`TeleopSession.seen`),
which the pacer reads to pause the run while the page is away.
"""

from __future__ import annotations

import hmac
import json
import secrets
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from tubedagger.host.teleop.session import MAX_BODY, BadMessage, TeleopSession

POLL_SECONDS = 1.0
"""How long GET /frame waits for a newer frame."""


def page_html() -> bytes:
    """The page, from the package data."""
    return resources.files("tubedagger.host.teleop").joinpath("page.html").read_bytes()


class TeleopServer:
    """The HTTP server of one session (see the module docstring); it runs in a daemon thread."""

    def __init__(self, session: TeleopSession, *, host: str = "127.0.0.1", port: int = 0, token: str | None = None):
        self.session = session
        self.token = token or secrets.token_urlsafe(24)
        handler = type("Handler", (_Handler,), {"server_session": session, "token": self.token,
                                                 "page": page_html()})
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as error:
            raise ValueError(f"cannot serve the teleop page on {host}:{port}: {error.strerror or error}; allowed: "
                             "a free port (--teleop-port 0 picks one) on an address of this machine") from None
        self.httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/?token={self.token}"

    def start(self) -> "TeleopServer":
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="teleop-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> "TeleopServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class _Handler(BaseHTTPRequestHandler):
    server_session: TeleopSession
    token: str
    page: bytes
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args):  # noqa: A002  (the page polls many times a second: no log lines)
        pass

    def _reply(self, status: int, body: bytes = b"", content_type: str = "text/plain; charset=utf-8") -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if body and self.command != "HEAD":
            try:
                self.wfile.write(body)
            except (BrokenPipeError, ConnectionResetError):  # a tab closed while its poll waited: nothing to tell
                self.close_connection = True

    def _refuse(self, status: int, reason: str) -> None:
        self._reply(status, (reason + "\n").encode())

    def _admitted(self) -> tuple[str, dict] | None:
        """(path, query) of a request with the token; otherwise replies 403 and returns None."""
        parts = urlsplit(self.path)
        query = parse_qs(parts.query)
        given = query.get("token", [""])[0]
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            self._refuse(403, "forbidden: this page needs the token of the URL the command printed")
            return None
        self.server_session.seen()
        return parts.path, query

    def do_GET(self):  # noqa: N802
        admitted = self._admitted()
        if admitted is None:
            return
        path, query = admitted
        if path in ("/", "/index.html"):
            self.server_session.opened()
            self._reply(200, self.page, "text/html; charset=utf-8")
        elif path == "/frame":
            raw = query.get("after", ["0"])[0]
            try:
                after = int(raw)
            except ValueError:
                self._refuse(400, f"after = {raw[:40]!r}; allowed: an integer (the last frame's seq)")
                return
            frame = self.server_session.frame_after(after, POLL_SECONDS)
            self._reply(200, json.dumps(frame).encode(), "application/json")
        elif path == "/image":
            image = self.server_session.image
            if image is None:
                self._refuse(404, "no image yet; allowed once a frame names one (a MuJoCo env's run)")
                return
            self._reply(200, image, "image/jpeg")
        elif path == "/scene":
            self._reply(200, json.dumps({"scene": self.server_session.scene}).encode(), "application/json")
        else:
            self._refuse(404, f"no such page {path[:60]!r}; allowed: /, /frame, /scene, /image, POST /input")

    def do_POST(self):  # noqa: N802
        admitted = self._admitted()
        if admitted is None:
            self._drain()
            return
        path, _ = admitted
        if path != "/input":
            self._drain()
            self._refuse(404, f"no such route POST {path[:60]!r}; allowed: POST /input")
            return
        raw_length = self.headers.get("Content-Length")
        try:
            length = int(raw_length)
            if length < 0:
                raise ValueError
        except (TypeError, ValueError):
            self._refuse(400, f"Content-Length {raw_length!r}; allowed: the body's size in bytes")
            self.close_connection = True
            return
        if length > MAX_BODY:
            self._refuse(400, f"a body of {length} bytes; allowed: at most {MAX_BODY}")
            self.close_connection = True
            return
        body = self.rfile.read(length)
        try:
            self.server_session.receive(body)
        except BadMessage as error:
            self._refuse(400, f"refused: {error}")
            return
        self._reply(204)

    def _drain(self) -> None:
        """Read a refused POST's body (up to MAX_BODY) so that the connection stays in step."""
        try:
            length = min(int(self.headers.get("Content-Length") or 0), MAX_BODY)
        except ValueError:
            length = 0
        if length > 0:
            self.rfile.read(length)
        if length >= MAX_BODY:
            self.close_connection = True
