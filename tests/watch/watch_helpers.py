"""Helpers of the live page's tests: the page's server as a process, and a real headless
Chromium (Debian's, installed here when it is missing).

Chromium comes from the system's packages, as a user's machine would have it: when
``/usr/bin/chromium`` is missing, the first browser test installs it with apt-get
(the suite's own command stays all a fresh machine needs). If that cannot be done,
the tests fail saying why; they never skip.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
"""As the machine's notes say: without the networking flags Chromium keeps trying
Google's hosts, which this machine's closed network refuses."""

TINY_TRAIN = ["--batch-episodes", "2", "--checkpoint-episodes", "2", "--std", "parameter"]


def reachlab(*args: str) -> list[str]:
    return [sys.executable, "-m", "reachlab", *args]


def ensure_chromium() -> Path:
    """Debian's Chromium, installed with apt-get if it is not there (fails loudly)."""
    if CHROMIUM.exists():
        return CHROMIUM
    if shutil.which("apt-get") is None:
        pytest.fail(f"{CHROMIUM} is missing and there is no apt-get to install Debian's chromium")
    prefix = [] if os.geteuid() == 0 else ["sudo", "-n"]
    environment = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    for command in (
        [*prefix, "apt-get", "update"],
        [*prefix, "apt-get", "install", "-y", "--no-install-recommends", "chromium"],
    ):
        done = subprocess.run(command, capture_output=True, text=True, env=environment,
                              timeout=900)  # fmt: skip
        if done.returncode != 0:
            said = (done.stderr or done.stdout).strip().splitlines()[-5:]
            pytest.fail(f"installing Chromium failed: {' '.join(command)}: " + " / ".join(said))
    if not CHROMIUM.exists():
        pytest.fail(f"apt-get installed chromium but {CHROMIUM} is not there")
    return CHROMIUM


@dataclass
class Page:
    """One open page, with every console error and uncaught exception it had."""

    page: Any
    errors: list[str] = field(default_factory=list)

    def bokeh(self, expression: str, *args: Any) -> Any:
        """Evaluate ``(doc, arg) => expression`` on the page's Bokeh document."""
        return self.page.evaluate(
            f"(arg) => {{ const doc = Bokeh.documents[0]; return ({expression}); }}",
            args[0] if args else None,
        )

    def text(self, name: str) -> str:
        return str(self.bokeh("doc.get_model_by_name(arg).text", name))

    def wait_for(self, expression: str, arg: Any = None, timeout_s: float = 20.0) -> Any:
        """Wait until ``expression`` (as :meth:`bokeh`) is truthy; its value, which
        should be plain data: a Bokeh model sent back brings its whole document with it
        (about 20 s of serialising on a loaded machine). The page polls it itself."""
        from playwright.sync_api import TimeoutError as PlaywrightTimeout

        polled = (
            "(arg) => { if (!window.Bokeh || !Bokeh.documents.length) return null;"
            f" const doc = Bokeh.documents[0]; try {{ return ({expression}); }}"
            " catch (error) { return null; } }"
        )
        try:
            found = self.page.wait_for_function(polled, arg=arg, polling=100,
                                                timeout=timeout_s * 1000)  # fmt: skip
        except PlaywrightTimeout:
            value = self.page.evaluate(polled, arg)
            raise AssertionError(
                f"waited {timeout_s} s for {expression!r}; last value {value!r}"
            ) from None
        return found.json_value()


@dataclass
class Browser:
    context: Any

    def open(self, url: str) -> Page:
        page = self.context.new_page()
        opened = Page(page)
        page.on("console", lambda m: m.type == "error" and opened.errors.append(m.text))
        page.on("pageerror", lambda error: opened.errors.append(f"page error: {error}"))
        page.goto(url)
        opened.wait_for("doc.get_model_by_name('run-select') !== null")
        return opened


class Watcher:
    """``reachlab watch`` (or a job with ``--watch``) as a process; its address and output."""

    def __init__(self, command: list[str], url_marker: str, timeout_s: float = 90.0) -> None:
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1,
        )  # fmt: skip
        self.lines: list[str] = []
        self.url: str | None = None
        found = threading.Event()

        def read() -> None:
            assert self.process.stdout is not None
            for line in self.process.stdout:
                self.lines.append(line.rstrip("\n"))
                match = re.search(r"(http://\S+)", line)
                if match and url_marker in line and self.url is None:
                    self.url = match.group(1)
                    found.set()
            found.set()

        threading.Thread(target=read, daemon=True).start()
        if not found.wait(timeout_s) or self.url is None:
            self.stop()
            raise AssertionError("no address printed: " + "\n".join(self.lines[-20:]))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self) -> int:
        """Ctrl-C (a process started in the background ignores it: then SIGTERM)."""
        for signal_number in (signal.SIGINT, signal.SIGTERM):
            if self.process.poll() is None:
                self.process.send_signal(signal_number)
                try:
                    self.process.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    continue
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        return self.process.returncode


LIVE_STEPS = "16000"
"""160 episodes, written two at a time (batched collection): long enough for the page's
once-a-second updates to show several of them while they are written, on a fast
machine too (with 8,000 steps, CI's machine wrote about five episodes a second and the
page, its updates delayed by the parallel tests, showed only two states in between)."""
