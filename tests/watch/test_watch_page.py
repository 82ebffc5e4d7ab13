"""The live page in a real headless Chromium: a finished study, a run while it trains (and
that watching it changes nothing), the arm, bad input, the access token."""

from __future__ import annotations

import base64
import csv
import io
import re
import shutil
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from watch_helpers import LIVE_STEPS, TINY_TRAIN, Browser, Page, Watcher, reachlab

from reachlab.agents.steplog import load_step_log
from reachlab.analysis.curves import learning_curve, read_episodes

WALL_CLOCK_COLUMNS = ("wall_s", "update_before_s")


def episode_rows(run: Path) -> list[dict[str, str]]:
    with (run / "episodes.csv").open() as file:
        rows = list(csv.DictReader(file))
    return [{k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS} for row in rows]


def shown_episodes(page: Page) -> int:
    found = re.search(r"data-episodes='(\d+)'", page.text("run-status"))
    return int(found.group(1)) if found else 0


def coloured_pixels(page: Page, rgb: tuple[int, int, int]) -> int:
    """Pixels of the page's screenshot within a small distance of a colour."""
    image = np.asarray(Image.open(io.BytesIO(page.page.screenshot(full_page=True))).convert("RGB"))
    return int((np.abs(image.astype(int) - rgb).sum(axis=2) < 40).sum())


def test_a_finished_study_shows_its_curves(tiny_study: Path, browser: Browser, watch) -> None:
    watcher = watch(str(tiny_study))
    assert watcher.url.startswith("http://127.0.0.1:")  # loopback by default, no token
    page = browser.open(watcher.url)
    name = "means-return-experience_min"
    labels = page.wait_for(f"doc.get_model_by_name('{name}').data.label.length == 2 && "
                           f"doc.get_model_by_name('{name}').data.label")  # fmt: skip
    for index, setup in enumerate(("wired", "wireless")):
        assert f": {setup} (mean ± s.e., n = 2)" in labels[index]
        shown = page.bokeh(f"Array.from(doc.get_model_by_name('{name}').data.ys[arg])", index)
        tables = [read_episodes(p / "episodes.csv")
                  for p in sorted((tiny_study / setup).glob("trial-*"))]  # fmt: skip
        np.testing.assert_allclose(shown, learning_curve(tables, x="experience_s").mean)
    trials = page.bokeh("doc.get_model_by_name('trials-return-steps').data.label")
    assert sorted(trials) == sorted(
        f"link / {s} / trial {i}" for s in ("wired", "wireless") for i in (0, 1)
    )
    progress = page.text("progress")
    assert "100 %" in progress and "2,400 of 2,400 steps" in progress and "4 finished" in progress
    # Drawn, not just sent: the setups' colours are on the screen.
    assert coloured_pixels(page, (0x1F, 0x77, 0xB4)) > 500
    assert coloured_pixels(page, (0xFF, 0x7F, 0x0E)) > 500
    assert page.errors == []


def test_a_live_run_updates_the_page_and_watching_it_changes_nothing(
    reference_run: Path, browser: Browser, tmp_path: Path
) -> None:
    out = tmp_path / "live"
    job = Watcher(
        reachlab("train", "--steps", LIVE_STEPS, *TINY_TRAIN, "--out", str(out), "--watch",
                 "--watch-port", "0"),
        "live page:",
    )  # fmt: skip
    try:
        page = browser.open(job.url)
        samples: list[tuple[float, int, int]] = []  # (time, episodes on the page, in the CSV)
        deadline = time.monotonic() + 300
        while "stays at" not in job.output:
            assert time.monotonic() < deadline, job.output
            assert job.process.poll() is None, job.output
            rows = max(0, len((out / "episodes.csv").read_text().splitlines()) - 1) if (
                out / "episodes.csv").exists() else 0  # fmt: skip
            samples.append((time.monotonic(), shown_episodes(page), rows))
            time.sleep(0.25)
        final = len(read_episodes(out / "episodes.csv"))
        page.wait_for("doc.get_model_by_name('run-status').text.includes(arg)",
                      f"data-episodes='{final}'")  # fmt: skip
        # The page followed the run: it showed episodes while they were being written,
        # and every episode in the CSV reached the page within a few seconds (typically
        # one or two; the bound is generous for a loaded shared machine).
        during = {shown for _, shown, _ in samples if 0 < shown < final}
        assert len(during) >= 3, samples
        lags = []
        for at, _, rows in samples:
            caught_up = [t for t, shown, _ in samples if t >= at and shown >= rows]
            if caught_up:
                lags.append(caught_up[0] - at)
        assert lags and max(lags) < 10.0, (sorted(lags)[-5:], samples)
        # The arm shows the newest packet's pose: the last pose the run logged.
        newest = load_step_log(out / "steplog").poses[-1]
        caption = page.wait_for(
            "doc.get_model_by_name('arm-caption').text.includes(arg) && "
            "doc.get_model_by_name('arm-caption').text", f"packet #{newest['packet_seq']} ·",
        )  # fmt: skip
        q = ", ".join(f"{v:+.3f}" for v in newest["q"].astype(np.float64))
        assert f"q = [{q}]" in caption and f"episode {newest['episode']}" in caption
        url = page.bokeh("doc.get_model_by_name('arm-image').data.url[0]")
        assert url.startswith("data:image/jpeg;base64,")
        image = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
        assert image.shape == (360, 480, 3) and np.unique(image).size > 50  # a picture
        # ... which the browser decoded into the arm view's glyph (what it draws).
        drawn = page.bokeh(
            "Bokeh.index.find_one(doc.get_model_by_name('arm-figure').renderers[0])"
            ".glyph.image[0]?.naturalWidth"
        )  # fmt: skip
        assert drawn == 480
        assert page.errors == []
    finally:
        job.stop()
    # Watched or not, the simulated-time run is the same, bit for bit.
    assert episode_rows(out) == episode_rows(reference_run)
    for name in ("steps.bin", "poses.bin"):
        assert (out / "steplog" / name).read_bytes() == (
            reference_run / "steplog" / name).read_bytes()  # fmt: skip
    from sb3_contrib import TRPO

    watched = TRPO.load(out / "model.zip").policy.state_dict()
    alone = TRPO.load(reference_run / "model.zip").policy.state_dict()
    assert all(torch.equal(watched[k], alone[k]) for k in alone)


def test_bad_input_is_said_on_the_page_and_in_the_terminal(
    tiny_study: Path, browser: Browser, watch, tmp_path: Path
) -> None:
    empty, copy = tmp_path / "empty", tmp_path / "copy"
    empty.mkdir()
    shutil.copytree(tiny_study / "wired" / "trial-0", copy)  # a finished run of 600 steps
    watcher = watch(str(empty), str(tmp_path / "missing"), str(copy))
    page = browser.open(watcher.url)
    problems = page.wait_for("doc.get_model_by_name('problems').text.includes('does not exist')"
                             " && doc.get_model_by_name('problems').text")  # fmt: skip
    assert f"{empty} holds no training run or study" in problems
    assert f"{empty} holds no training run or study" in watcher.output
    assert f"{tmp_path / 'missing'} does not exist" in watcher.output
    page.wait_for("doc.get_model_by_name('run-status').text.includes(arg)", "finished")
    shutil.rmtree(copy)  # deleted while watched
    page.wait_for("doc.get_model_by_name('problems').text.includes(arg)",
                  f"{copy} was deleted while watched")  # fmt: skip
    assert watcher.process.poll() is None  # still serving
    again = browser.open(watcher.url)  # and a new visitor gets the page
    assert "was deleted while watched" in again.text("problems")
    assert f"{copy} was deleted while watched" in watcher.output
    assert page.errors == [] and again.errors == []


def test_a_page_with_a_token_refuses_requests_without_it(
    tiny_study: Path, browser: Browser, watch
) -> None:
    watcher = watch(str(tiny_study), "--token", "the-printed-token")
    assert watcher.url.endswith("/?token=the-printed-token")
    bare = watcher.url.split("?")[0]
    for url in (bare, bare + "?token=a-guess"):
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(url, timeout=10)
        assert refused.value.code == 403
        assert "access token" in refused.value.read().decode()
    page = browser.open(watcher.url)  # the token's page, and its websocket, work
    page.wait_for("doc.get_model_by_name('means-return-steps').data.label.length == 2")
    assert page.errors == []


def test_a_taken_port_is_a_clear_error(tiny_study: Path, watch) -> None:
    watcher = watch(str(tiny_study))
    port = watcher.url.split(":")[2].split("/")[0]
    done = subprocess.run(reachlab("watch", str(tiny_study), "--port", port),
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2
    assert f"127.0.0.1:{port} is taken" in done.stderr and "--port" in done.stderr


@pytest.mark.realtime
def test_a_real_time_run_shows_its_packet_timing(browser: Browser, tmp_path: Path) -> None:
    out = tmp_path / "real"
    job = Watcher(
        reachlab("train", "--clock", "real", "--steps", "300", "--batch-episodes", "3",
                 "--out", str(out), "--watch", "--watch-port", "0"),
        "live page:",
    )  # fmt: skip
    try:
        page = browser.open(job.url)
        # While it runs: packets arrive in the live strip, and the arm moves.
        seqs, strip = set(), 0
        deadline = time.monotonic() + 180
        while "stays at" not in job.output:
            assert time.monotonic() < deadline and job.process.poll() is None, job.output
            found = re.search(r"packet #(\d+)", page.text("arm-caption"))
            if found:
                seqs.add(int(found.group(1)))
            strip = max(strip, page.bokeh(
                "doc.get_model_by_name('interarrival-strip').data.t_s.length"))  # fmt: skip
            time.sleep(0.2)
        assert len(seqs) >= 3, f"the arm view did not follow the run: {sorted(seqs)}"
        assert strip > 500  # 10 s of packets at 125 Hz, less any the run had not yet
        boxes = page.bokeh("doc.get_model_by_name('interarrival-boxes').data")
        assert boxes["label"][:2] == ["this run", "last 10 s"]
        assert 6.0 < boxes["p50"][0] < 10.0  # packets every 8 ms
        page.wait_for("doc.get_model_by_name('run-status').text.includes('finished')")
        counters = page.text("counters")
        assert "inter-arrival p99 (ms)" in counters and "dropped" in counters
        events = page.bokeh("doc.get_model_by_name('events').data.kind")
        # One reset per episode: three of 100 steps, more if a loaded machine ended some
        # early as stale (docs/reliability.md); then the step budget may end the run in
        # an episode just begun, which episodes.csv does not hold.
        finished = len(episode_rows(out))
        assert finished >= 3 and finished <= events.count("reset") <= finished + 1
        assert page.errors == []
    finally:
        job.stop()
    assert (out / "timing" / "robot" / "packets.bin").stat().st_size > 32 * 1000
