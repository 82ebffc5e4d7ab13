"""The command line as a user meets it: refusals that name what was wrong and leave no
folder behind, --resume that keeps a run's settings, honest help, and output that
reads well in a log."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reachlab.agents.training import TrainConfig, train
from reachlab.cli import app

TINY = ["--steps", "200", "--batch-episodes", "2", "--checkpoint-episodes", "2"]


def invoke(*arguments: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(arguments))
    return result.exit_code, result.output


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("cli") / "run"
    train(TrainConfig.from_options(steps=200, batch_episodes=2, checkpoint_episodes=2), run)
    return run


# --- experiment --list, and a study that is refused ------------------------------------------


def test_experiment_list_needs_no_study_name() -> None:
    code, output = invoke("experiment", "--list")
    assert code == 0, output
    assert "baseline" in output and "cycle-time" in output
    code, output = invoke("experiment")
    assert code == 2 and "name a study" in output


def test_a_refused_experiment_leaves_no_folder(tmp_path: Path) -> None:
    out = tmp_path / "study"
    code, output = invoke(
        "experiment", "baseline", "--clock", "real", "--reuse", str(tmp_path), "--out", str(out)
    )
    assert code == 2 and "reuse needs simulated time" in output
    assert not out.exists()  # so the corrected command starts afresh
    code, output = invoke("experiment", "baseline", "--reuse", str(tmp_path / "nowhere"),
                          "--out", str(out))  # fmt: skip
    assert code == 2 and "reuse folder" in output and not out.exists()


def test_a_failed_trial_leaves_the_others_running_and_reruns_alone(tmp_path: Path) -> None:
    """One trial of a study fails: the rest run to their end, the study names the failed
    one (its traceback kept in its folder) and exits 1; the same command then runs it."""
    out = tmp_path / "study"
    command = ("experiment", "baseline", "--trials", "3", "--steps", "100", "--batch-episodes",
               "1", "--workers", "2", "--out", str(out))  # fmt: skip
    broken = out / "baseline" / "trial-1"
    broken.mkdir(parents=True)
    (broken / "steplog").write_text("in the way")  # the trial cannot make its step log
    code, output = invoke(*command)
    assert code == 1, output
    assert "1 trial failed" in output and str(broken) in output and "steplog" in output
    assert "run the same command again" in output
    assert "Traceback" in (broken / "failure.txt").read_text()
    finished = sorted(str(p.parent.relative_to(out)) for p in out.rglob("summary.json"))
    assert finished == ["baseline/trial-0", "baseline/trial-2"]
    stamp = (out / "baseline" / "trial-0" / "summary.json").stat().st_mtime_ns
    (broken / "steplog").unlink()
    code, output = invoke(*command)
    assert code == 0, output
    assert "1 trials run, 2 already finished" in output
    assert (broken / "summary.json").exists() and not (broken / "failure.txt").exists()
    assert (out / "baseline" / "trial-0" / "summary.json").stat().st_mtime_ns == stamp


# --- train: refusals name the flag and leave no folder ----------------------------------------


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--cycle", "0"], "--cycle: must be a positive number, got 0.0"),
        (["--link", "carrier-pigeon"], "--link: bad link spec 'carrier-pigeon'"),
        (["--learner", "dqn"], "--learner: must be one of trpo, ppo, sac; got 'dqn'"),
        (["--episode", "4.01"], "--episode: must be a whole number"),
        (["--action-delay", "soon"], "--action-delay: bad delay spec 'soon'"),
        (["--runtime", "sequential", "--action-delay", "exponential:0.08"],
         "--action-delay: needs the concurrent runtime"),
        (["--realtime-priority", "0"], "--realtime-priority: must be an integer in [1, 99], got 0"),
    ],
)  # fmt: skip
def test_a_refused_train_names_the_flag_and_leaves_no_folder(
    tmp_path: Path, arguments: list[str], message: str
) -> None:
    out = tmp_path / "run"
    code, output = invoke("train", *arguments, "--out", str(out))
    assert code == 2 and message in output, output
    assert output.startswith("reachlab train: ") and "Traceback" not in output
    assert not out.exists()


def test_a_run_that_cannot_reach_its_robot_leaves_no_folder(tmp_path: Path) -> None:
    out = tmp_path / "run"
    config = TrainConfig.from_options(
        robot="host", host="127.0.0.1", realtime_port=free_port(), dashboard_port=free_port(),
        steps=200, batch_episodes=2,
    )  # fmt: skip
    with pytest.raises(RuntimeError, match="no packet"):
        train(config, out)
    assert not out.exists()


def test_cycle_help_says_what_validation_accepts() -> None:
    code, output = invoke("train", "--help")
    assert code == 0
    text = " ".join(output.replace("│", " ").split())  # the help's box, unwrapped
    assert "Action cycle time in seconds, > 0" in text
    assert "0.008 to 0.16" not in output


# --- train: file errors are sentences ---------------------------------------------------------


def test_file_problems_are_sentences_naming_the_path(tmp_path: Path) -> None:
    afile = tmp_path / "a-file"
    afile.write_text("x")
    checks = [
        (("train", "--out", str(afile)), f"--out {afile} is a file"),
        (("train", "--resume", "--out", str(tmp_path / "none")), "is not a run folder"),
        (("train", "--resume", "--out", str(tmp_path)), "holds no training run"),
        (("plot", str(tmp_path / "none")), "holds no study (no study.json)"),
        (("experiment", "baseline", "--out", str(afile)), f"--out {afile} is a file"),
        (("evaluate", str(tmp_path / "none")), "holds no training run"),
        (("train", "--link", f"trace:{tmp_path / 'missing.csv'}", *TINY,
          "--out", str(tmp_path / "r")), "does not exist"),
    ]  # fmt: skip
    for arguments, message in checks:
        code, output = invoke(*arguments)
        assert code == 2 and message in output, (arguments, output)
        assert "[Errno" not in output and "Traceback" not in output, output


# --- train: resume ----------------------------------------------------------------------------


def test_resume_refuses_options_that_differ_from_the_runs(finished: Path) -> None:
    code, output = invoke("train", "--resume", "--out", str(finished), "--cycle", "0.08",
                          "--learner", "ppo")  # fmt: skip
    assert code == 2, output
    flat = " ".join(output.split())
    assert "--cycle (the run has 0.04, given 0.08)" in flat
    assert "--learner (the run has 'trpo', given 'ppo')" in flat


def test_resume_of_a_finished_run_says_so_and_runs_nothing(finished: Path) -> None:
    before = (finished / "episodes.csv").read_text()
    # An option equal to the run's own is no difference.
    code, output = invoke("train", "--resume", "--out", str(finished), "--seed", "0")
    assert code == 0, output
    assert "is finished (2 episodes, 200 steps); nothing to resume" in " ".join(output.split())
    assert (finished / "episodes.csv").read_text() == before


def test_a_new_run_in_a_run_folder_is_refused(finished: Path) -> None:
    code, output = invoke("train", "--out", str(finished))
    assert code == 2 and "already holds a training run; continue it with --resume" in output


# --- train: budget, progress in a log, what was written -----------------------------------------


def test_steps_are_rounded_to_whole_batches_and_say_so_and_a_log_gets_lines(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    code, output = invoke("train", "--steps", "150", "--batch-episodes", "2",
                          "--checkpoint-episodes", "2", "--out", str(out))  # fmt: skip
    assert code == 0, output
    flat = " ".join(output.split())
    assert "200 steps, not 150: TRPO learns from whole batches of 2 episodes (200 steps)" in flat
    # Not a terminal: plain lines (one a batch), not a bar; the total is what runs.
    assert "TRPO 2D: 200/200 steps" in flat and "━" not in output
    assert "2 episodes, 200 steps" in flat
    assert json.loads((out / "config.json").read_text())["budget"]["steps"] == 200
    # The "wrote" line names every output the run folder holds.
    wrote = " ".join(output.split("wrote ", 1)[1].split())
    for path in out.iterdir():
        if not path.name.startswith("."):
            assert path.name + ("/" if path.is_dir() else "") in wrote, (path.name, wrote)
    for name in ("config.json", "episodes.csv", "summary.json", "model.zip", "steplog/"):
        assert name in wrote
