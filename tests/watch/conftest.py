"""Fixtures of the live page's tests: a finished study and a run to watch, the page's
server (``reachlab watch``, started and stopped per test), and a headless Chromium."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from filelock import FileLock
from watch_helpers import (
    CHROMIUM_FLAGS,
    LIVE_STEPS,
    TINY_TRAIN,
    Browser,
    Watcher,
    ensure_chromium,
    reachlab,
)


@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    executable = ensure_chromium()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="reachlab-chromium-") as profile, \
            sync_playwright() as playwright:  # fmt: skip
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=str(executable), args=CHROMIUM_FLAGS, headless=True,
            viewport={"width": 1600, "height": 1100},
        )  # fmt: skip
        try:
            yield Browser(context)
        finally:
            context.close()


@pytest.fixture
def watch() -> Iterator[Any]:
    """Start ``reachlab watch ARGS`` (port 0); stopped after the test."""
    started: list[Watcher] = []

    def start(*args: str) -> Watcher:
        watcher = Watcher(reachlab("watch", "--port", "0", *args), "the page is at")
        started.append(watcher)
        return watcher

    yield start
    for watcher in started:
        watcher.stop()


def built_once(factory: pytest.TempPathFactory, name: str, command: list[str]) -> Path:
    """``command``'s output folder ``name``, made once for every pytest-xdist worker of the
    run (the workers share the parent of their temporary folders; a file lock makes the
    others wait for the first)."""
    root = factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    # The folder alone in a parent of its own (tests look at its parent as a folder of
    # runs); the lock and the mark that it is whole beside that parent.
    out, made = root / f"shared-{name}" / name, root / f"shared-{name}.made"
    with FileLock(root / f"shared-{name}.lock"):
        if not made.exists():
            shutil.rmtree(out, ignore_errors=True)  # a worker that died while making it
            subprocess.run([*command, "--out", str(out)], check=True, capture_output=True,
                           timeout=600)  # fmt: skip
            made.touch()
    return out


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished study: link (wired, wireless), two trials each, 600 steps a trial."""
    return built_once(tmp_path_factory, "link", reachlab(
        "experiment", "link", "--trials", "2", "--steps", "600", "--batch-episodes", "1",
        "--workers", "2"))  # fmt: skip


@pytest.fixture(scope="session")
def reference_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run in simulated time with nobody watching (the live test's twin)."""
    return built_once(tmp_path_factory, "reference-run",
                      reachlab("train", "--steps", LIVE_STEPS, *TINY_TRAIN))  # fmt: skip
