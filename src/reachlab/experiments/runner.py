"""Running a study: every setup × trial, on a local process pool or a Ray cluster, resumable.

Trial *i* of every setup uses trial seed *i* (so the same initial networks and the same
target sequence in every setup, docs/study.md "The protocol") and runs in its own folder,
``OUT/<setup>/trial-<i>/``, a training run of :mod:`reachlab.agents.training`. A
trial with a ``summary.json`` is finished and skipped when the study runs again; an
unfinished one resumes from its last checkpoint (in simulated time, to exactly the
result it would have had). So a study interrupted at any point resumes by running
the same command again.

Backends: ``local`` runs trials in a pool of spawned processes (no Ray needed);
``ray`` runs each trial as a Ray task, on a local Ray instance or, with ``address``,
on an existing cluster, declaring one CPU per trial in simulated time and two in real
time. A Ray task sends its results back (the trial's files, a few hundred kB), so
they land in ``OUT`` whichever machine ran it. In simulated time both backends give
identical results.

A trial that fails does not stop the others: each runs to its end, the failed one's
traceback is written to ``OUT/<setup>/trial-<i>/failure.txt``, and the study then
raises :class:`TrialsFailed` naming every failed trial. Running the same command again
runs (or resumes) the failed ones; the finished ones are kept.

Reuse: in simulated time a trial is a pure function of its configuration (seed
included), so ``reuse`` names earlier study folders whose finished trials of the same
configuration are copied instead of run again (the baseline recurs in most studies).
A copied trial carries ``reused.json`` naming where it came from. Real time never
reuses: there a trial is one draw of the wall clock.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from reachlab.agents.training import TrainConfig, train
from reachlab.experiments.setups import Study, StudySetup
from reachlab.files import exclusive, write_bytes
from reachlab.lifetime import exit_with_parent

BACKENDS = ("local", "ray")
RESULT_FILES = ("config.json", "episodes.csv", "summary.json", "learning-curve.png")
FAILURE_FILE = "failure.txt"
"""A failed trial's traceback, in its folder (removed when the trial later finishes)."""


class TrialsFailed(RuntimeError):
    """Some trials of a study failed; every other trial ran to its end."""

    def __init__(self, failures: Sequence[tuple[Path, BaseException]]) -> None:
        self.failures = list(failures)
        lines = [
            f"{run_dir}: {type(error).__name__}: {_first_line(error)} "
            f"(traceback in {run_dir / FAILURE_FILE})"
            for run_dir, error in self.failures
        ]
        super().__init__(
            f"{len(lines)} trial{'s' if len(lines) != 1 else ''} failed:\n  "
            + "\n  ".join(lines)
            + "\nthe other trials are kept; run the same command again to run the failed ones"
        )


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return " ".join(text.split()) if text else "(no message)"


@dataclass(frozen=True)
class Trial:
    """One trial of one setup: where it runs and what it runs."""

    setup: StudySetup
    seed: int
    config: TrainConfig
    run_dir: Path

    @property
    def finished(self) -> bool:
        return (self.run_dir / "summary.json").exists()


@dataclass(frozen=True)
class StudyPlan:
    """A study with its scale: how many trials, which clock, how long each trial is."""

    study: Study
    out_dir: Path
    trials: int = 5
    clock: str | None = None
    host: str | None = None
    realtime_priority: int | None = None
    """Real time: ``SCHED_FIFO`` priority for each trial's 8 ms path (see
    :class:`~reachlab.setup.RuntimeSetup`)."""
    minutes: float | None = None
    """Agent-experience minutes per trial instead of the study's own (reduced scale)."""
    steps: int | None = None
    """Agent steps per trial instead of minutes (a tiny study, e.g. in CI)."""
    batch_episodes: int | None = None
    """Episodes per on-policy batch instead of 20 (a tiny study)."""

    def __post_init__(self) -> None:
        if isinstance(self.trials, bool) or not isinstance(self.trials, int) or self.trials < 1:
            raise ValueError(f"trials must be a positive integer, got {self.trials!r}")

    def trial_list(self) -> list[Trial]:
        minutes = self.minutes if self.minutes is not None else self.study.minutes
        trials = []
        for seed in range(self.trials):
            for setup in self.study.setups:
                config = setup.train_config(
                    seed, minutes, clock=self.clock, host=self.host, steps=self.steps,
                    batch_episodes=self.batch_episodes, realtime_priority=self.realtime_priority,
                )  # fmt: skip
                trials.append(
                    Trial(setup, seed, config, self.out_dir / setup.slug / f"trial-{seed}")
                )
        return trials

    def describe(self) -> dict[str, Any]:
        return {
            "study": self.study.name, "version": self.study.version,
            "source": self.study.source, "trials": self.trials, "clock": self.clock,
            "host": self.host, "minutes": self.minutes, "steps": self.steps,
            "batch_episodes": self.batch_episodes,
            "setups": [s.label for s in self.study.setups],
            # (only when set: study folders from before the option resume unchanged)
            **({} if (p := self.realtime_priority) is None else {"realtime_priority": p}),
        }  # fmt: skip


@dataclass
class StudyOutcome:
    plan: StudyPlan
    ran: list[Trial] = field(default_factory=list)
    skipped: list[Trial] = field(default_factory=list)
    reused: list[Trial] = field(default_factory=list)
    wall_s: float = 0.0


# --- one trial, in a worker -------------------------------------------------------------


def run_trial(config_json: str, run_dir: str, trust: bool = False) -> dict[str, bytes]:
    """Run (or resume) one trial into ``run_dir`` and return its result files.

    A top-level function so that process pools and Ray can ship it to a worker.
    """
    config = TrainConfig.from_json(config_json)
    directory = Path(run_dir)
    resume = (directory / "config.json").exists()
    train(config, directory, resume=resume, trust=trust)
    # (A trial of a single episode has no learning curve.)
    return {
        name: (directory / name).read_bytes()
        for name in RESULT_FILES
        if (directory / name).exists()
    }


def _store_results(run_dir: Path, files: dict[str, bytes]) -> None:
    """Write a trial's result files (from a worker, maybe another machine), atomically;
    ``summary.json`` last, since it marks the trial finished."""
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in sorted(files, key=lambda n: n == "summary.json"):
        target = run_dir / name
        if target.exists() and target.read_bytes() == files[name]:
            continue
        write_bytes(target, files[name])
    (run_dir / FAILURE_FILE).unlink(missing_ok=True)


def _record_failure(run_dir: Path, error: BaseException) -> None:
    """Keep a failed trial's traceback (a worker's own, where it has one) in its folder;
    a folder that cannot take it (the very reason the trial failed, perhaps) must not
    stop the other trials."""
    with contextlib.suppress(OSError):
        run_dir.mkdir(parents=True, exist_ok=True)
        write_bytes(run_dir / FAILURE_FILE, "".join(traceback.format_exception(error)).encode())


# --- the study --------------------------------------------------------------------------


def run_study(
    plan: StudyPlan,
    *,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    reuse: Sequence[Path] = (),
    progress: Callable[[int, int, int, int], None] | None = None,
    trust: bool = False,
) -> StudyOutcome:
    """Run every unfinished trial of ``plan``; ``progress(trials_done, trials_total,
    steps_done, steps_total)`` is called as trials finish and about once a second.
    Trials not yet started are first looked up among the finished trials under the
    ``reuse`` folders (simulated time only). The study holds its folder while it runs
    (a second study on it is refused, naming this one's PID); ``trust`` lets trials
    resume from checkpoints that can run code (:mod:`reachlab.agents.storage`)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    real_time = plan.clock == "real" or plan.host is not None
    if workers is None:
        workers = 1 if real_time else max(1, os.cpu_count() or 1)
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if plan.host is not None and workers > 1:
        raise ValueError("one robot runs one trial at a time: use --workers 1 with --host")
    if address is not None and backend != "ray":
        raise ValueError("--address joins a Ray cluster: it needs --backend ray")
    if reuse and real_time:
        raise ValueError(
            "reuse needs simulated time: in real time a trial is not a pure function "
            "of its configuration"
        )
    for folder in reuse:
        if not Path(folder).is_dir():
            raise FileNotFoundError(f"reuse folder {folder} does not exist")
    # Everything refusable is refused above, before the folder is made; a study that
    # still fails before any trial logged an episode leaves no folder behind.
    created = not plan.out_dir.exists()
    try:
        with exclusive(plan.out_dir, "reachlab experiment"):
            return _run_study(plan, backend, workers, address, real_time, reuse, progress, trust)
    except TrialsFailed:
        raise  # the folder keeps the failures' tracebacks and any finished trial
    except BaseException:
        if created and not any(plan.out_dir.glob("*/trial-*/episodes.csv")):
            shutil.rmtree(plan.out_dir, ignore_errors=True)
        raise


def _run_study(
    plan: StudyPlan, backend: str, workers: int, address: str | None, real_time: bool,
    reuse: Sequence[Path], progress: Callable[[int, int, int, int], None] | None, trust: bool,
) -> StudyOutcome:  # fmt: skip
    _check_plan(plan)
    trials = plan.trial_list()
    for trial in trials:
        _check_trial(trial)
    outcome = StudyOutcome(plan, skipped=[t for t in trials if t.finished])
    if reuse:
        outcome.reused = _reuse_trials(trials, reuse)
    pending = [t for t in trials if not t.finished]
    total_steps = sum(t.config.budget.steps for t in trials)
    started = time.perf_counter()

    def report() -> None:
        if progress is not None:
            done = len(trials) - len([t for t in pending if not t.finished])
            steps = sum(_steps_done(t) for t in trials)
            progress(done, len(trials), steps, total_steps)

    report()
    failures: list[tuple[Path, BaseException]] = []
    if pending:
        runner = _run_local if backend == "local" else _run_ray
        failures = runner(pending, workers, address, real_time, report, trust)
    outcome.ran = pending
    outcome.wall_s = time.perf_counter() - started
    report()
    if failures:
        raise TrialsFailed(failures)
    return outcome


def _check_plan(plan: StudyPlan) -> None:
    """A study folder holds one study at one scale: refuse to mix."""
    path = plan.out_dir / "study.json"
    described = plan.describe()
    if path.exists():
        previous = json.loads(path.read_text())
        if previous != described:
            changed = sorted(k for k in described if previous.get(k) != described[k])
            raise ValueError(
                f"{plan.out_dir} holds a study run with other settings ({', '.join(changed)}); "
                "run it with the same options or choose another --out"
            )
        return
    path.write_text(json.dumps(described, indent=2) + "\n")


def _check_trial(trial: Trial) -> None:
    path = trial.run_dir / "config.json"
    if path.exists() and TrainConfig.from_json(path.read_text()) != trial.config:
        raise ValueError(
            f"{trial.run_dir} was started with other settings than the study now gives"
        )


def _reuse_trials(trials: list[Trial], folders: Sequence[Path]) -> list[Trial]:
    """Copy finished trials of identical configuration from ``folders`` into the trials
    not yet started; return the trials so filled."""
    finished: dict[TrainConfig, Path] = {}
    for folder in folders:
        if not folder.is_dir():
            raise FileNotFoundError(f"reuse folder {folder} does not exist")
        for summary in sorted(folder.rglob("summary.json")):
            config_path = summary.parent / "config.json"
            if config_path.exists():
                config = TrainConfig.from_json(config_path.read_text())
                finished.setdefault(config, summary.parent)
    reused = []
    for trial in trials:
        source = finished.get(trial.config)
        if trial.run_dir.exists() or source is None:
            continue  # started (or finished) here already, or nothing to reuse
        _copy_trial(source, trial.run_dir)
        reused.append(trial)
    return reused


def _copy_trial(source: Path, run_dir: Path) -> None:
    """Copy a finished trial's folder whole, then rename it into place, so that an
    interruption leaves either no trial or a complete one."""
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{run_dir.name}.", dir=run_dir.parent))
    try:
        copy = staging / run_dir.name
        shutil.copytree(source, copy)
        (copy / "reused.json").write_text(json.dumps({"from": str(source.resolve())}) + "\n")
        copy.rename(run_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _steps_done(trial: Trial) -> int:
    if trial.finished:
        return trial.config.budget.steps
    episodes = trial.run_dir / "episodes.csv"
    if not episodes.exists():
        return 0
    with episodes.open("rb") as file:
        rows = max(0, file.read().count(b"\n") - 1)
    return min(trial.config.budget.steps, rows * trial.config.episode_steps)


def _finish(trial: Trial, result: Callable[[], dict[str, bytes]],
            failures: list[tuple[Path, BaseException]]) -> None:  # fmt: skip
    """Store a trial's results, or record its failure (and go on with the others)."""
    try:
        files = result()
    except Exception as error:
        _record_failure(trial.run_dir, error)
        failures.append((trial.run_dir, error))
    else:
        _store_results(trial.run_dir, files)


def _run_local(
    pending: list[Trial], workers: int, address: str | None, real_time: bool,
    report: Callable[[], None], trust: bool,
) -> list[tuple[Path, BaseException]]:  # fmt: skip
    # Workers end with this process, however it ends: a killed study leaves no worker
    # behind (its trials resume when the study runs again).
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=get_context("spawn"),
        initializer=exit_with_parent, initargs=(os.getpid(),),
    ) as pool:  # fmt: skip
        futures = {
            pool.submit(run_trial, t.config.to_json(), str(t.run_dir), trust): t for t in pending
        }
        failures: list[tuple[Path, BaseException]] = []
        waiting = set(futures)
        while waiting:
            finished, waiting = wait(waiting, timeout=1.0, return_when=FIRST_COMPLETED)
            for future in finished:
                _finish(futures[future], future.result, failures)
            report()
    return failures


def _run_ray(
    pending: list[Trial], workers: int, address: str | None, real_time: bool,
    report: Callable[[], None], trust: bool,
) -> list[tuple[Path, BaseException]]:  # fmt: skip
    import ray

    started_here = not ray.is_initialized()
    if started_here:
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=2 if real_time else 1)(run_trial)
        refs = {remote.remote(t.config.to_json(), str(t.run_dir), trust): t for t in pending}
        failures: list[tuple[Path, BaseException]] = []
        waiting = list(refs)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1, timeout=1.0)
            for ref in done:
                _finish(refs[ref], lambda ref=ref: ray.get(ref), failures)
            report()
        return failures
    finally:
        if started_here:
            ray.shutdown()


__all__ = [
    "BACKENDS",
    "StudyOutcome",
    "StudyPlan",
    "Trial",
    "TrialsFailed",
    "run_study",
    "run_trial",
]
