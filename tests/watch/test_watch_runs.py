"""What the live page reads: finding runs and studies, files read as they grow, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from reachlab.agents.steplog import POSE_RECORD, STEP_RECORD, load_step_log
from reachlab.agents.training import TrainConfig
from reachlab.analysis.curves import learning_curve, read_episodes
from reachlab.driver.timing import PACKET_RECORD, TimingLogWriter, summarize_arrays
from reachlab.watch import views
from reachlab.watch.hub import Hub
from reachlab.watch.runs import EpisodeFile, RecordTail, Run, discover

# --- finding runs -----------------------------------------------------------------------


def test_runs_studies_and_folders_of_them_are_found(tiny_study: Path, reference_run: Path):
    groups, problems = discover([tiny_study, reference_run, reference_run.parent])
    assert problems == []
    study, run, parent = groups
    assert study.kind == "study" and study.name == "link"
    assert sorted((r.setup, r.trial) for r in study.runs) == [
        ("wired", 0), ("wired", 1), ("wireless", 0), ("wireless", 1),
    ]  # fmt: skip
    assert all(r.planned_steps == 600 for r in study.runs)
    assert run.kind == "run" and run.runs[0].path == reference_run
    assert parent.runs[0].path == reference_run  # found as a sub-folder


def test_a_folder_without_runs_and_a_missing_one_are_problems_in_words(tmp_path: Path):
    empty = tmp_path / "empty"
    (empty / "notes").mkdir(parents=True)
    (tmp_path / "file.txt").write_text("x")
    groups, problems = discover([empty, tmp_path / "missing", tmp_path / "file.txt"])
    assert groups == []
    assert "holds no training run or study" in problems[0] and str(empty) in problems[0]
    assert "does not exist" in problems[1]
    assert "is not a folder" in problems[2]


# --- files read as they grow -------------------------------------------------------------


def test_records_are_read_as_appended_whole_and_again_when_rewritten(tmp_path: Path):
    path = tmp_path / "steps.bin"
    tail = RecordTail(path, STEP_RECORD)
    assert not tail.poll() and len(tail) == 0  # no file yet: no records
    records = np.zeros(5, STEP_RECORD)
    records["steps"] = np.arange(1, 6)
    path.write_bytes(records[:3].tobytes() + records[3].tobytes()[:20])  # a partial record
    assert tail.poll() and list(tail.records["steps"]) == [1, 2, 3]
    with path.open("ab") as file:
        file.write(records[3].tobytes()[20:] + records[4].tobytes())
    assert tail.poll() and list(tail.records["steps"]) == [1, 2, 3, 4, 5]
    assert not tail.poll()  # nothing new
    (tmp_path / "new.bin").write_bytes(records[:2].tobytes())
    (tmp_path / "new.bin").replace(path)  # rewritten, as a resumed run does
    assert tail.poll() and list(tail.records["steps"]) == [1, 2]
    path.unlink()
    assert tail.poll() and len(tail) == 0


def test_a_half_written_or_malformed_episode_file_is_said_not_raised(tmp_path: Path):
    path = tmp_path / "episodes.csv"
    header = "episode,steps,experience_s,return,length,final_distance_m,wall_s\n"
    path.write_text(header + "0,100,4.0,-90.5,100,0.2,1.5\n1,200,8.0,-80")  # cut mid-row
    episodes = EpisodeFile(path)
    assert episodes.poll() and episodes.error is None
    assert list(episodes.table.return_) == [-90.5] and list(episodes.timing["wall_s"]) == [1.5]
    path.write_text(header + "0,100,4.0,lots,100,0.2,1.5\n1,200,8.0,-80,100,0.2,2.5\n")
    assert episodes.poll()
    assert "line 2" in episodes.error and "'return'" in episodes.error
    assert list(episodes.table.return_) == [-90.5]  # what was read stays


def test_a_deleted_run_keeps_its_data_and_says_so(tmp_path: Path, reference_run: Path):
    copy = tmp_path / "run"
    shutil.copytree(reference_run, copy)
    run = Run(str(copy), copy, "run", "run")
    assert run.poll() and run.problem is None and run.status() == "finished"
    episodes = len(run.episodes.table)
    shutil.rmtree(copy)
    assert run.poll()
    assert "was deleted while watched" in run.problem and run.status() == "deleted"
    assert len(run.episodes.table) == episodes
    assert not run.poll()  # said once; nothing else changes


def test_the_hub_keeps_going_when_a_watched_run_is_deleted(tmp_path: Path, reference_run: Path):
    copy = tmp_path / "run"
    shutil.copytree(reference_run, copy)
    said: list[str] = []
    hub = Hub([copy, tmp_path / "nothing"], announce=said.append, discover_s=0)
    hub.refresh()
    (key, _), = hub.snapshot().runs
    assert any("does not exist" in p for p in hub.snapshot().problems)
    shutil.rmtree(copy)
    hub.refresh()
    hub.refresh()
    snapshot = hub.snapshot()
    assert snapshot.runs == ((key, "run"),)  # still shown
    deleted = [p for p in snapshot.problems if "was deleted while watched" in p]
    assert len(deleted) == 1 and sum("was deleted" in s for s in said) == 1
    assert hub.detail(key) is None  # asked for: made at the next refresh
    hub.refresh()
    assert hub.detail(key)["episodes"]["episode"].size == episodes_of(reference_run)


def episodes_of(run: Path) -> int:
    return len(read_episodes(run / "episodes.csv"))


# --- the figures' data ----------------------------------------------------------------


def test_the_study_curves_are_the_analysis_codes(tiny_study: Path):
    groups, _ = discover([tiny_study])
    for run in groups[0].runs:
        run.poll()
    curves = views.curves(groups, "return", "experience_min")
    assert len(curves["trials"]["key"]) == 4
    labels = curves["means"]["label"]
    assert [label.split(": ")[1].split(" (")[0] for label in labels] == ["wired", "wireless"]
    for label, ys, xs in zip(labels, curves["means"]["ys"], curves["means"]["xs"], strict=True):
        setup = label.split(": ")[1].split(" (")[0]
        tables = [read_episodes(p / "episodes.csv")
                  for p in sorted((tiny_study / setup).glob("trial-*"))]  # fmt: skip
        expected = learning_curve(tables, x="experience_s")
        np.testing.assert_array_equal(ys, expected.mean)
        np.testing.assert_array_equal(xs, expected.x / 60)
    progress = views.group_progress(groups[0])
    assert progress["done"] == progress["total"] == 4 * 600
    assert progress["counts"] == {"finished": 4}


def test_a_runs_detail_counts_steps_resets_and_packets(tmp_path: Path, reference_run: Path):
    run = Run(str(reference_run), reference_run, "run", "run")
    run.poll()
    detail = views.run_detail(run)
    log = load_step_log(reference_run / "steplog")
    # With batched collection the step log follows arm 0 (docs/training.md): its share
    # of the steps and episodes.
    arms = TrainConfig.from_json((reference_run / "config.json").read_text()).arms
    episodes = episodes_of(reference_run) // arms
    assert detail["steps"]["count"] == log.steps.size == int(run.config["steps"]) // arms
    # The histogram holds every step but the first of each episode (its cycle is nominal).
    assert int(detail["steps"]["hist_count"].sum()) == log.steps.size - episodes
    assert detail["counts"]["reset"] == episodes
    assert detail["poses"] == log.poses.size
    assert detail["boxes"] == [] and detail["packet_counts"] == {}  # simulated time: no log
    # A timing log as the driver writes one: 8 ms packets, two dropped, one late.
    arrival = np.cumsum(np.full(2000, 8_000_000)).astype(np.int64)
    arrival[1500] += 30_000_000
    with TimingLogWriter(tmp_path / "with-log" / "timing" / "robot") as writer:
        for seq, at in enumerate(arrival):
            writer.add_packet(seq, int(at), seq * 0.008, 2 if seq == 700 else 0,
                              (1 if seq == 700 else 0) | (2 if seq == 1500 else 0))
    shutil.copytree(reference_run, tmp_path / "with-log", dirs_exist_ok=True)
    other = Run("x", tmp_path / "with-log", "with log", "with log")
    other.poll()
    detail = views.run_detail(other)
    packets = np.fromfile(other.path / "timing/robot/packets.bin", PACKET_RECORD)
    expected = summarize_arrays(packets["arrival_ns"], flags=packets["flags"]).inter_arrival_ms
    box = detail["boxes"][0]
    assert box["label"] == "this run" and box["p50"] == expected.p50 and box["max"] == expected.max
    assert detail["packet_counts"]["dropped"] == 2 and detail["packet_counts"]["late"] == 1
    assert detail["counts"]["late packet"] == 1
    strip = detail["strip"]
    assert strip["t_s"].min() >= -views.STRIP_S and strip["late"].sum() == 1


def test_pose_records_fit_their_header(reference_run: Path):
    header = json.loads((reference_run / "steplog" / "steplog.json").read_text())
    assert header["poses"]["itemsize"] == POSE_RECORD.itemsize
    assert header["steps"]["itemsize"] == STEP_RECORD.itemsize


def test_the_page_stops_on_ctrl_c_even_when_started_in_the_background(tmp_path: Path):
    """A script's background job inherits an ignored SIGINT (and Python then installs no
    Ctrl-C handler); ``reachlab watch`` still stops on it, as it says it does."""
    import signal
    import subprocess
    import sys
    import time

    process = subprocess.Popen(
        [sys.executable, "-m", "reachlab", "watch", "--port", "0", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )  # fmt: skip
    try:
        assert process.stdout is not None
        for line in process.stdout:
            if "the page is at" in line:
                break
        started = time.monotonic()
        process.send_signal(signal.SIGINT)
        # 0 once serving; 130 (the CLI's Ctrl-C exit) if it came before the serving loop
        assert process.wait(timeout=30) in (0, 130)
        assert time.monotonic() - started < 30
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
