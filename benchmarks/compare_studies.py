"""Compare two runs of the same study seed by seed: what a change of the model did to it.

For every setup folder both study folders have (``BEFORE/<setup>/trial-<i>/`` and
``AFTER/<setup>/trial-<i>/``, finished trials: those with a ``summary.json``), over the
seeds both have finished: the whole run's and the last 20 episodes' average return in
each, their paired difference (after − before, mean ± standard error, two-sided paired
t-test's p) and the median over episodes of each episode's median observation age.
Prints a Markdown table (the one in docs/results.md, "What the update-pause change did").

    .venv/bin/python benchmarks/compare_studies.py BEFORE AFTER [--last 20]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from reachlab.analysis.curves import finite_mean, mean_and_stderr, read_episodes
from reachlab.experiments.results import episode_timing, p_text, paired_difference
from reachlab.experiments.setups import StudySetup


def trials(setup: Path) -> dict[int, Path]:
    return {
        int(t.name.split("-")[1]): t for t in setup.glob("trial-*") if (t / "summary.json").exists()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--last", type=int, default=20)
    args = parser.parse_args()
    print(
        f"| setup | seeds | whole run, before → after | difference | p | last {args.last}, "
        "before → after | difference | p | observation age, median (ms), before → after |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for label in json.loads((args.after / "study.json").read_text())["setups"]:
        setup = args.after / StudySetup(label=label).slug
        before, after = trials(args.before / setup.name), trials(setup)
        seeds = sorted(set(before) & set(after))
        if not seeds:
            continue
        tables = {
            side: {s: read_episodes(found[s] / "episodes.csv") for s in seeds}
            for side, found in (("before", before), ("after", after))
        }
        whole = {
            side: {s: finite_mean(t.return_) for s, t in v.items()} for side, v in tables.items()
        }
        last = {
            side: {s: finite_mean(t.return_[-args.last :]) for s, t in v.items()}
            for side, v in tables.items()
        }
        ages = {  # the median over every episode of each episode's median
            side: timing["age_p50_ms"]
            if (timing := episode_timing([found[s] for s in seeds]))
            else float("nan")
            for side, found in (("before", before), ("after", after))
        }

        def level(values: dict[int, float]) -> str:
            mean, se, _ = mean_and_stderr(np.array(list(values.values())))
            return f"{mean:.1f} ± {se:.1f}"

        row = [label, str(len(seeds))]
        for measure in (whole, last):
            d = paired_difference(measure["after"], measure["before"])
            row += [
                f"{level(measure['before'])} → {level(measure['after'])}",
                f"{d['mean']:+.1f} ± {d['se']:.1f}",
                p_text(d["p"]),
            ]
        row.append(f"{ages['before']:.2f} → {ages['after']:.2f}")
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
