"""A study's figures and tables, from the finished trials in its folder.

:func:`make_figures` reads every finished trial (``OUT/<setup>/trial-<i>/episodes.csv``)
and writes into ``OUT``:

- ``learning-curves.png`` — average return (trailing 20 episodes) against
  agent-experience minutes, per setup the mean across trials with a ±1 standard-error
  band; with the study's ``overlay_trials`` (repeatability) every trial's curve too;
- ``learning-curves-steps.png`` — the same against agent steps;
- ``summary.md`` and ``summary.csv`` — per setup: trials, the average return of the
  whole run, of the last 20 episodes and of the first 20 (mean ± standard error across
  trials), the final distance of the last 20 episodes in cm, and the trials' total
  wall time; then each setup against the one it is compared with (the study's first,
  or its ``compare_to``): the difference per seed (the same initial networks and
  targets in both) of the whole run's and the last 20 episodes' average return, mean ±
  standard error, with a two-sided paired t-test over the seeds both have finished;
  then the timing of every episode of every trial (achieved action cycle, overruns,
  episodes that did not end at the time limit, observation age): in real time what
  says whether the wall clock kept the setup, in simulated time the modelled ages
  (the cycle is kept by construction), to compare the two clocks.

Each file is written whole (a temporary file, then renamed). ``reachlab plot OUT``
runs this on its own, e.g. while a study is still running.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from reachlab.analysis.curves import (
    EpisodeTable,
    finite_mean,
    learning_curve,
    mean_and_stderr,
    plot_learning_curves,
    read_episodes,
    summary_row,
)
from reachlab.experiments.setups import Study
from reachlab.files import write_text

SUMMARY_COLUMNS = (
    "setup", "trials", "last_20_return_mean", "last_20_return_se", "first_20_return_mean",
    "first_20_return_se", "final_distance_cm_mean", "final_distance_cm_se", "wall_s",
    "all_return_mean", "all_return_se", "compared_to", "paired_seeds",
    "all_return_diff", "all_return_diff_se", "all_return_p",
    "last_20_return_diff", "last_20_return_diff_se", "last_20_return_p",
)  # fmt: skip
"""``summary.csv``'s columns (the comparison columns are empty for the first setup)."""


def _seed(trial: Path) -> int:
    return int(trial.name.split("-")[1])


def _per_seed(
    tables: list[EpisodeTable], paths: list[Path], last: int
) -> dict[int, tuple[float, float]]:
    """Per seed: (the whole run's average return, its last ``last`` episodes')."""
    return {
        _seed(path): (finite_mean(t.return_), finite_mean(t.return_[-last:]))
        for t, path in zip(tables, paths, strict=True)
    }


TIMING_COLUMNS = (
    "achieved_cycle_ms_mean", "achieved_cycle_ms_max", "observation_age_ms_p50", "overruns",
    "end_reason",
)  # fmt: skip


def episode_timing(paths: list[Path]) -> dict[str, Any] | None:
    """The timing of every episode of ``paths``' trials, and their clock (None where an
    ``episodes.csv`` lacks the timing columns, as a hand-made one may)."""
    clocks = {
        json.loads((p / "config.json").read_text())["setup"]["runtime"]["clock"]
        for p in paths
        if (p / "config.json").exists()
    }
    cycle_mean: list[float] = []
    cycle_max: list[float] = []
    age: list[float] = []
    overruns = early = 0
    for path in paths:
        with (path / "episodes.csv").open(encoding="utf-8-sig", newline="") as file:
            reader = csv.DictReader(file)
            if not set(TIMING_COLUMNS) <= set(reader.fieldnames or ()):
                return None
            for row in reader:
                cycle_mean.append(float(row["achieved_cycle_ms_mean"]))
                cycle_max.append(float(row["achieved_cycle_ms_max"]))
                age.append(float(row["observation_age_ms_p50"]))
                overruns += int(float(row["overruns"]))
                early += row["end_reason"] != "time_limit"
    return {
        "clock": " and ".join(sorted(clocks)),
        "episodes": len(cycle_mean),
        "cycle_mean_ms": float(np.mean(cycle_mean)),
        "cycle_max_p99_ms": float(np.quantile(cycle_max, 0.99)),
        "cycle_max_ms": float(np.max(cycle_max)),
        "overruns": overruns,
        "early_ends": early,
        "age_p50_ms": float(np.median(age)),
    }


def paired_difference(a: dict[int, float], b: dict[int, float]) -> dict[str, float]:
    """``a − b`` over the seeds both have: mean, standard error, count, and the two-sided
    paired t-test's p (NaN with fewer than two seeds; 1.0 when every difference is 0,
    as for identical runs)."""
    from scipy import stats  # only where a summary is made

    seeds = sorted(set(a) & set(b))
    differences = np.array([a[s] - b[s] for s in seeds], dtype=np.float64)
    mean, stderr, count = mean_and_stderr(differences)
    if len(seeds) < 2:
        p = math.nan
    elif np.all(differences == 0.0):
        p = 1.0
    else:
        p = float(stats.ttest_rel([a[s] for s in seeds], [b[s] for s in seeds]).pvalue)
    return {"mean": float(mean), "se": float(stderr), "n": int(count), "p": p}


def finished_trials(out_dir: Path, study: Study) -> dict[str, list[Path]]:
    """Per setup label, the folders of its finished trials, by seed."""
    found: dict[str, list[Path]] = {}
    for setup in study.setups:
        folder = out_dir / setup.slug
        trials = sorted(
            (p for p in folder.glob("trial-*") if (p / "summary.json").exists()),
            key=_seed,
        )
        if trials:
            found[setup.label] = trials
    return found


FIGURE_FILES = ("learning-curves.png", "learning-curves-steps.png", "summary.md", "summary.csv")
"""What :func:`make_figures` writes into a study folder."""


def make_figures(out_dir: str | Path, study: Study) -> dict[str, Any]:
    """Write the study's figures and tables (see the module docstring); returns the
    summary rows by setup."""
    out_dir = Path(out_dir)
    trials = finished_trials(out_dir, study)
    if not trials:
        raise ValueError(f"{out_dir} holds no finished trial of study {study.name!r} yet")
    tables = {
        label: [read_episodes(p / "episodes.csv") for p in paths] for label, paths in trials.items()
    }
    rows: dict[str, dict[str, Any]] = {}
    per_seed = {label: _per_seed(tables[label], paths, 20) for label, paths in trials.items()}
    for label, paths in trials.items():
        figures = summary_row(tables[label], last=20)
        wall = sum(json.loads((p / "summary.json").read_text())["wall_s"] for p in paths)
        whole_run, whole_run_se, _ = mean_and_stderr([v[0] for v in per_seed[label].values()])
        reference = study.reference(study.setup(label))
        comparison: dict[str, Any] = {"compared_to": "", "paired_seeds": ""}
        # Compared only over seeds both have finished (none yet: no comparison).
        if reference is not None and set(per_seed[label]) & set(per_seed.get(reference.label, {})):
            mine, theirs = per_seed[label], per_seed[reference.label]
            comparison = {"compared_to": reference.label}
            for index, name in ((0, "all_return"), (1, "last_20_return")):
                diff = paired_difference(
                    {s: v[index] for s, v in mine.items()}, {s: v[index] for s, v in theirs.items()}
                )
                comparison.update({
                    "paired_seeds": diff["n"], f"{name}_diff": diff["mean"],
                    f"{name}_diff_se": diff["se"], f"{name}_p": diff["p"],
                })  # fmt: skip
        rows[label] = {
            "setup": label,
            "trials": len(paths),
            "last_20_return_mean": figures["return_last_mean"],
            "last_20_return_se": figures["return_last_se"],
            "first_20_return_mean": figures["return_first_mean"],
            "first_20_return_se": figures["return_first_se"],
            "final_distance_cm_mean": figures["final_distance_cm_mean"],
            "final_distance_cm_se": figures["final_distance_cm_se"],
            "wall_s": wall,
            "all_return_mean": float(whole_run),
            "all_return_se": float(whole_run_se),
            **comparison,
        }
    title = f"{study.name} (v{study.version}): {study.description}"
    for x, name in (
        ("experience_s", "learning-curves.png"),
        ("steps", "learning-curves-steps.png"),
    ):
        series = {label: learning_curve(tables[label], x=x) for label in tables}
        plot_learning_curves(
            series, out_dir / name, title=_wrap(title), overlay_trials=study.overlay_trials
        )
    timing = {
        label: t for label, paths in trials.items() if (t := episode_timing(paths)) is not None
    }
    write_text(out_dir / "summary.csv", _summary_csv(rows))
    write_text(out_dir / "summary.md", _summary_markdown(study, rows, timing))
    return rows


def _wrap(title: str, width: int = 70) -> str:
    if len(title) <= width:
        return title
    cut = title.rfind(" ", 0, width)
    return title[:cut] + "\n" + title[cut + 1 :]


def _summary_csv(rows: dict[str, dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows.values():
        writer.writerow({k: row.get(k, "") for k in SUMMARY_COLUMNS})
    return buffer.getvalue()


def p_text(p: float) -> str:
    if math.isnan(p):
        return "—"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _summary_markdown(
    study: Study, rows: dict[str, dict[str, Any]], timing: dict[str, dict[str, Any]]
) -> str:
    lines = [
        f"# {study.name} (version {study.version})",
        "",
        study.description,
        "",
        "| setup | trials | average return, whole run | last 20 episodes | first 20 episodes "
        "| final distance, last 20 (cm) | wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows.values():
        lines.append(
            f"| {row['setup']} | {row['trials']} "
            f"| {row['all_return_mean']:.1f} ± {row['all_return_se']:.1f} "
            f"| {row['last_20_return_mean']:.1f} ± {row['last_20_return_se']:.1f} "
            f"| {row['first_20_return_mean']:.1f} ± {row['first_20_return_se']:.1f} "
            f"| {row['final_distance_cm_mean']:.2f} ± {row['final_distance_cm_se']:.2f} "
            f"| {row['wall_s'] / 60:.1f} min |"
        )
    lines += ["", "Mean ± standard error across trials (trial i of every setup uses seed i)."]
    compared = [row for row in rows.values() if row.get("compared_to")]
    if compared:
        lines += [
            "",
            "| setup | compared with | seeds | whole run: difference in average return | p "
            "| last 20 episodes: difference | p |",
            "|---|---|---|---|---|---|---|",
        ]
        for row in compared:
            lines.append(
                f"| {row['setup']} | {row['compared_to']} | {row['paired_seeds']} "
                f"| {row['all_return_diff']:+.1f} ± {row['all_return_diff_se']:.1f} "
                f"| {p_text(row['all_return_p'])} "
                f"| {row['last_20_return_diff']:+.1f} ± {row['last_20_return_diff_se']:.1f} "
                f"| {p_text(row['last_20_return_p'])} |"
            )
        lines += [
            "",
            "Differences are the setup's minus the compared one's, seed by seed (the same "
            "initial networks and targets), mean ± standard error; p: two-sided paired "
            "t-test over those seeds.",
        ]
    if timing:
        lines += [
            "",
            "| setup | clock | episodes | achieved cycle, mean (ms) | longest cycle of an "
            "episode: p99 (ms) | longest cycle (ms) | overruns | episodes ended early "
            "| observation age, median (ms) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for label, t in timing.items():
            lines.append(
                f"| {label} | {t['clock']} | {t['episodes']} | {t['cycle_mean_ms']:.3f} "
                f"| {t['cycle_max_p99_ms']:.2f} | {t['cycle_max_ms']:.2f} | {t['overruns']} "
                f"| {t['early_ends']} | {t['age_p50_ms']:.2f} |"
            )
        lines += [
            "",
            "Every episode of every trial; the observation age is the median over the "
            "episodes of each episode's median. An overrun is a step whose action came "
            "after its cycle's deadline; an episode ends early on a protective stop or a "
            "stale observation (docs/training.md). In simulated time the clock keeps "
            "every cycle by construction and the ages are the modelled ones.",
        ]
    return "\n".join(lines) + "\n"


__all__ = [
    "FIGURE_FILES",
    "SUMMARY_COLUMNS",
    "finished_trials",
    "make_figures",
    "paired_difference",
]
