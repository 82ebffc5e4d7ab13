"""Serving the page: a Bokeh server on one address and port, with an access token
when the address is not this machine's loopback.

:func:`serve` runs until Ctrl-C (or SIGTERM): it lowers its own CPU priority (a run
on the same machine comes first), starts the :class:`~reachlab.watch.hub.Hub` and
the :class:`~reachlab.watch.arm.FrameService`, binds, prints the page's address and
serves. Bound to a loopback address (127.0.0.1, the default) only this machine
reaches the page; bound elsewhere (``--host 0.0.0.0``) every request must carry
the token printed in the address, ``?token=…`` (the first page then keeps it in a
same-site cookie for its websocket), and a request without it is refused (403).
BokehJS and every other script the page runs are served from the installed
``bokeh`` package: nothing is fetched from the internet.

:class:`Beside` starts ``reachlab watch`` as a separate process beside a job
(``reachlab train --watch``): the job's process never runs any of the page's code.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import logging
import re
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from reachlab.watch.arm import HEIGHT, PAGE_NICENESS, WIDTH, lower_priority

DEFAULT_PORT = 5006
TOKEN_COOKIE = "reachlab_watch_token"
URL_LINE = re.compile(r"(https?://\S+)")


class WatchError(RuntimeError):
    """The page cannot be served as asked (the message says why)."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def page_url(host: str, port: int, token: str | None) -> str:
    shown = host
    if host in ("0.0.0.0", "::", ""):
        shown = socket.gethostname()
    elif ":" in host:
        shown = f"[{host}]"
    suffix = f"?token={token}" if token else ""
    return f"http://{shown}:{port}/{suffix}"


def _token_auth(token: str) -> Any:
    from bokeh.server.auth_provider import AuthProvider
    from tornado.web import RequestHandler

    class Refused(RequestHandler):
        def get(self) -> None:
            self.set_status(403)
            self.set_header("Content-Type", "text/plain; charset=utf-8")
            self.finish(
                "403: this page needs its access token. Open the address reachlab watch "
                "printed, with ?token=... at its end.\n"
            )

    def get_user(handler: Any) -> str | None:
        given = handler.get_argument("token", default=None) or handler.get_cookie(TOKEN_COOKIE)
        if given is None or not hmac.compare_digest(str(given), token):
            return None
        if handler.get_cookie(TOKEN_COOKIE) != token:
            handler.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="Strict")
        return "watcher"

    class TokenAuth(AuthProvider):
        @property
        def get_user(self) -> Callable[[Any], str | None]:
            return get_user

        @property
        def login_url(self) -> str:
            return "/refused"

        @property
        def login_handler(self) -> type[RequestHandler]:
            return Refused

    return TokenAuth()


class WatchServer:
    """The Bokeh server with the hub and the frame service (see the module docstring).

    ``port`` 0 picks a free one (:attr:`port` says which once constructed).
    """

    def __init__(
        self,
        paths: Sequence[str | Path],
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        fps: float = 4.0,
        token: str | None = None,
        announce: Callable[[str], None] | None = None,
        arm_size: tuple[int, int] = (WIDTH, HEIGHT),
        render_backend: str | None = None,
    ) -> None:
        from bokeh.application import Application
        from bokeh.application.handlers.function import FunctionHandler
        from bokeh.server.server import BaseServer
        from bokeh.server.tornado import BokehTornado
        from bokeh.server.util import bind_sockets
        from tornado.httpserver import HTTPServer
        from tornado.ioloop import IOLoop

        from reachlab.watch.arm import FrameService
        from reachlab.watch.hub import Hub
        from reachlab.watch.page import WatchPage

        if not 0 <= port <= 65535:
            raise WatchError(f"the port must be 0 to 65535, got {port}")
        if not 0.2 <= fps <= 30:
            raise WatchError(f"the arm view's frame rate must be 0.2 to 30 per second, got {fps}")
        if not paths:
            raise WatchError("give at least one run, study or folder of them to watch")
        self.host = host
        # A token given is always asked for; beyond loopback one always is.
        self.token = token or (None if is_loopback(host) else secrets.token_urlsafe(18))
        try:
            sockets, self.port = bind_sockets(host, port)
        except OSError as error:
            taken = "is taken" if error.errno in (98, 48, 10048) else "cannot be used"
            raise WatchError(
                f"{host}:{port} {taken} ({error.strerror or error}); "
                "choose another port with --port (0: any free one)"
            ) from None
        if is_loopback(host):
            origins = [f"{name}:{self.port}" for name in ("127.0.0.1", "localhost", "[::1]")]
        else:
            # Reached under names this process cannot know; the token guards it instead
            # (a page of another site has no token, and the cookie is same-site only).
            origins = ["*"]
            logging.getLogger("bokeh.server.util").setLevel(logging.ERROR)
        self.hub = Hub(paths, announce=announce).start()
        self.frames = FrameService(*arm_size, backend=render_backend)

        def make_document(doc: Any) -> None:
            WatchPage(doc, self.hub, self.frames, fps)

        options: dict[str, Any] = {"extra_websocket_origins": origins}
        if self.token is not None:
            options["auth_provider"] = _token_auth(self.token)
        self.io_loop = IOLoop.current()
        application = BokehTornado({"/": Application(FunctionHandler(make_document))}, **options)
        http_server = HTTPServer(application)
        http_server.add_sockets(sockets)
        self._server = BaseServer(self.io_loop, application, http_server)
        self.url = page_url(host, self.port, self.token)

    def start(self) -> None:
        self._server.start()

    def stop(self) -> None:
        with contextlib.suppress(Exception):
            self._server.stop(wait=False)
        with contextlib.suppress(Exception):
            self._server.unlisten()
        self.hub.stop()
        self.frames.close()

    def run(self) -> None:
        """Serve until :meth:`stop_soon`, Ctrl-C or SIGTERM."""
        self.start()
        try:
            self.io_loop.start()
        finally:
            self.stop()

    def stop_soon(self) -> None:
        """Stop :meth:`run` (from any thread)."""
        self.io_loop.add_callback(self.io_loop.stop)


def serve(
    paths: Sequence[str | Path],
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    *,
    fps: float = 4.0,
    token: str | None = None,
    nice: int = PAGE_NICENESS,
    say: Callable[[str], None] = print,
    warn: Callable[[str], None] | None = None,
    until_stdin_closes: bool = False,
) -> None:
    """``reachlab watch``: serve the page of ``paths`` until Ctrl-C (module docstring)."""
    for name in ("tornado.access", "bokeh.server.tornado", "bokeh.server.views.ws"):
        logging.getLogger(name).setLevel(logging.WARNING)
    logging.basicConfig(level=logging.WARNING, format="reachlab watch: %(name)s: %(message)s")
    lower_priority(nice)
    warn = warn or (lambda message: print(f"reachlab watch: {message}", file=sys.stderr,
                                          flush=True))  # fmt: skip
    server = WatchServer(paths, host, port, fps=fps, token=token, announce=warn)
    # SIGTERM (a service manager, or the job that started this page) stops it as Ctrl-C does.
    signal.signal(signal.SIGTERM, lambda *_: server.stop_soon())
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # Started in the background by a script (whose jobs inherit an ignored SIGINT, so
        # Python installs no Ctrl-C handler): the page stops on SIGINT all the same.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    say(f"reachlab watch: the page is at {server.url}")
    if server.token is not None:
        say("  (the address carries the page's access token; a request without it is refused)")
    say("  Ctrl-C to stop")
    if until_stdin_closes:
        # Beside a job: the job holds this pipe; when it ends, however it ends, so does the page.
        def wait_for_end_of_input() -> None:
            with contextlib.suppress(OSError, ValueError):
                sys.stdin.buffer.read()
            server.stop_soon()

        threading.Thread(target=wait_for_end_of_input, daemon=True).start()
    with contextlib.suppress(KeyboardInterrupt):
        server.run()


class Beside:
    """``reachlab watch`` in a process of its own, beside a job (``--watch``).

    Starts it, waits for its address (:attr:`url`) and keeps its output in ``log``.
    A page that cannot start raises :class:`WatchError` with its words.
    """

    def __init__(
        self,
        paths: Sequence[str | Path],
        host: str,
        port: int,
        log: Path,
        timeout_s: float = 60.0,
    ) -> None:
        log.parent.mkdir(parents=True, exist_ok=True)
        self.log = log
        command = [sys.executable, "-m", "reachlab", "watch", *map(str, paths),
                   "--host", host, "--port", str(port), "--until-stdin-closes"]  # fmt: skip
        self._log_file = log.open("a", encoding="utf-8")
        self.process = subprocess.Popen(
            # Its stdin is a pipe from this process: when this one ends, the page does.
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1,
            # Not in the job's process group: Ctrl-C stops the job, and the job the page.
            # But in its session: where Linux groups the CPU by session (autogroups), the
            # page is then part of the job's group, where its nice 10 lets the run's
            # threads go first; a session of its own would weigh as much as the whole
            # job (docs/watch.md, "Measured").
            process_group=0,
        )  # fmt: skip
        assert self.process.stdout is not None
        self.url: str | None = None
        lines: list[str] = []
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line:
                break
            self._log_file.write(line)
            self._log_file.flush()
            lines.append(line.rstrip())
            found = URL_LINE.search(line)
            if found and "the page is at" in line:
                self.url = found.group(1)
                break
        if self.url is None:
            self.stop()
            said = "; ".join(line for line in lines if line) or "no output"
            raise WatchError(f"the page did not start: {said}")
        self._drain = threading.Thread(target=self._copy_output, daemon=True)
        self._drain.start()

    def _copy_output(self) -> None:
        assert self.process.stdout is not None
        with contextlib.suppress(ValueError, OSError):
            for line in self.process.stdout:
                self._log_file.write(line)
                self._log_file.flush()

    def stop(self) -> None:
        if self.process.stdin is not None:
            with contextlib.suppress(OSError):
                self.process.stdin.close()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        with contextlib.suppress(OSError):
            self._log_file.close()


__all__ = ["DEFAULT_PORT", "Beside", "WatchError", "WatchServer", "is_loopback", "serve"]
