"""Studies as data, trials and resumption, both backends, and the figures."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from reachlab.experiments.results import make_figures, paired_difference
from reachlab.experiments.runner import StudyPlan, run_study
from reachlab.experiments.setups import (
    StudyError,
    built_in_studies,
    load_study,
    parse_study,
)
from reachlab.sim.timing import ProgramTiming

STUDIES = (
    "6d", "action-space", "action-update-delay", "actuation-delay", "baseline",
    "cycle-time", "link", "repeatability", "runtime",
)  # fmt: skip
TINY = {"trials": 2, "minutes": 0.2, "batch_episodes": 1}
"""Two trials of 12 s of agent experience each, an update after every episode."""


def rows(path: Path) -> list[dict[str, str]]:
    with path.open() as file:
        return [
            {k: v for k, v in row.items() if k not in ("wall_s", "update_before_s")}
            for row in csv.DictReader(file)
        ]


# --- setups as data ---------------------------------------------------------------------


def test_the_example_study_files_load() -> None:
    folder = Path(__file__).parents[2] / "examples" / "studies"
    files = sorted(folder.glob("*.toml"))
    assert files, folder
    for path in files:
        study = load_study(path)
        assert study.name == path.stem
    wireless = load_study(folder / "link-speedj-t16.toml").setup("wireless, t 16 ms")
    assert wireless.config.setup.action.speedj_t_s == 0.016


def test_every_study_of_the_spec_ships_and_loads() -> None:
    assert built_in_studies() == STUDIES
    cycle = load_study("cycle-time")
    cycles = [s.config.setup.timing.action_cycle_s for s in cycle.setups]
    assert cycles == [0.008, 0.04, 0.08, 0.16]
    assert [s.slug for s in load_study("action-space").setups] == [
        "velocity-8-ms", "position-8-ms", "velocity-40-ms", "position-40-ms",
    ]  # fmt: skip
    assert load_study("6d").minutes == 200
    config = load_study("action-update-delay").setups[1].train_config(3, 100)
    assert str(config.setup.delays.action_update) == "exponential:0.08" and config.seed == 3
    assert config.budget.steps == 150_000


BAD_STUDIES = [
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\ncolour = 1\n', "colour"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\ncontrol = "torque"\n',
     "control"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\naction_delay = "soon"\n',
     "soon"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\n[[setup]]\nlabel = "A"\n',
     "labels must differ"),
    ('name = "x"\nversion = 1\n[[setup]]\nlabel = "a"\n', "missing 'minutes'"),
    ('name = "x"\nversion = 0\nminutes = 1\n[[setup]]\nlabel = "a"\n', "version"),
    ('name = "x"\nversion = 1\nminutes = 1\nsetup = []\n', "at least one"),
    ('name = "X Y"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\n', "name must be"),
    ("name = [\n", "not valid TOML"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\nlink = "pigeon"\n',
     "pigeon"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\n[[setup]]\nlabel = "b"\n'
     'compare_to = "c"\n', "compare_to must name another setup"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\ncompare_to = "a"\n',
     "compare_to must name another setup"),
    ('name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\ncompare_to = 3\n',
     "compare_to must be a setup's label"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "message"), BAD_STUDIES)
def test_a_bad_field_is_a_clear_error_naming_it(text: str, message: str) -> None:
    with pytest.raises(StudyError, match=message) as caught:
        parse_study(text, "my-study.toml")
    assert "my-study.toml" in str(caught.value)


def test_a_users_study_file_loads_like_the_built_in_ones(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        'name = "mine"\nversion = 2\nminutes = 5\n[[setup]]\nlabel = "fast"\ncycle_s = 0.02\n'
    )
    study = load_study(path)
    assert study.name == "mine" and study.version == 2 and study.setups[0].slug == "fast"
    with pytest.raises(StudyError, match="not a built-in study"):
        load_study(tmp_path / "missing.toml")


def test_each_setup_is_compared_with_the_first_or_its_compare_to() -> None:
    study = load_study("actuation-delay")
    pairs = {s.label: (r.label if (r := study.reference(s)) else None) for s in study.setups}
    assert pairs == {
        "no delay": None,
        "sleep, exponential 2 ms": "no delay",
        "queue, exponential 2 ms": "no delay",
        "no delay, t 16 ms": "no delay",
        "sleep, exponential 2 ms, t 16 ms": "no delay, t 16 ms",
        "queue, exponential 2 ms, t 16 ms": "no delay, t 16 ms",
    }


def test_the_paired_difference_is_seed_by_seed_with_a_paired_t_test() -> None:
    from scipy import stats

    a = {0: -50.0, 1: -60.0, 2: -55.0, 3: -40.0}
    b = {0: -45.0, 1: -52.0, 2: -51.0, 4: -10.0}  # seed 3 and 4 unpaired: left out
    diff = paired_difference(a, b)
    assert diff["n"] == 3 and diff["mean"] == pytest.approx(-17.0 / 3)
    assert diff["se"] == pytest.approx(np.std([-5.0, -8.0, -4.0], ddof=1) / np.sqrt(3))
    assert diff["p"] == pytest.approx(stats.ttest_rel([-50, -60, -55], [-45, -52, -51]).pvalue)
    assert paired_difference(a, dict(a))["p"] == 1.0  # identical runs
    assert np.isnan(paired_difference({0: 1.0}, {0: 2.0})["p"])  # one seed: no test


# --- running studies --------------------------------------------------------------------


@pytest.mark.parametrize("name", STUDIES)
def test_each_study_runs_end_to_end_at_reduced_scale(name: str, tmp_path: Path) -> None:
    study = load_study(name)
    # One trial per setup runs every setup end to end; repeatability needs two seeds.
    trials = 2 if name == "repeatability" else 1
    plan = StudyPlan(study, tmp_path / name, **{**TINY, "trials": trials})
    outcome = run_study(plan, workers=2)
    assert len(outcome.ran) == trials * len(study.setups)
    summary = make_figures(plan.out_dir, study)
    assert all(row["trials"] == trials for row in summary.values())
    for figure in ("learning-curves.png", "learning-curves-steps.png", "summary.md", "summary.csv"):
        assert (plan.out_dir / figure).stat().st_size > 0
    if name == "repeatability":  # same seeds, same clock: identical runs
        for seed in (0, 1):
            a = rows(plan.out_dir / "run-a" / f"trial-{seed}" / "episodes.csv")
            b = rows(plan.out_dir / "run-b" / f"trial-{seed}" / "episodes.csv")
            assert a == b
        # ... which the summary's paired comparison shows as no difference at all.
        table = (plan.out_dir / "summary.md").read_text()
        assert "| run B | run A | 2 | +0.0 ± 0.0 | 1.000 | +0.0 ± 0.0 | 1.000 |" in table
    for label, row in summary.items():
        reference = study.reference(study.setup(label))
        assert row["compared_to"] == (reference.label if reference else "")


def test_an_interrupted_study_reruns_only_what_is_unfinished(tmp_path: Path) -> None:
    study = load_study("link")
    plan = StudyPlan(study, tmp_path / "link", **TINY)
    run_study(plan, workers=2)
    finished = plan.out_dir / "wired" / "trial-0" / "episodes.csv"
    stamp = finished.stat().st_mtime_ns
    before = rows(plan.out_dir / "wireless" / "trial-1" / "episodes.csv")
    # An interruption: one trial never finished, another never started.
    (plan.out_dir / "wireless" / "trial-1" / "summary.json").unlink()
    for path in sorted((plan.out_dir / "wired" / "trial-1").rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    (plan.out_dir / "wired" / "trial-1").rmdir()
    outcome = run_study(plan, workers=2)
    assert sorted((t.setup.label, t.seed) for t in outcome.ran) == [("wired", 1), ("wireless", 1)]
    assert len(outcome.skipped) == 2
    assert finished.stat().st_mtime_ns == stamp
    assert rows(plan.out_dir / "wireless" / "trial-1" / "episodes.csv") == before
    summary = make_figures(plan.out_dir, study)
    assert [row["trials"] for row in summary.values()] == [2, 2]


def test_a_studys_summary_shows_the_timing_of_every_episode_and_its_clock(tmp_path: Path) -> None:
    study = load_study("baseline")
    plan = StudyPlan(study, tmp_path / "b", trials=1, steps=300, batch_episodes=1)
    run_study(plan)
    trial = plan.out_dir / "baseline" / "trial-0"
    make_figures(plan.out_dir, study)
    # Simulated time keeps every cycle by construction.
    assert "| baseline | sim | " in (plan.out_dir / "summary.md").read_text()
    # The same trial as if the wall clock had run it, with known timings.
    config = json.loads((trial / "config.json").read_text())
    config["setup"]["runtime"]["clock"] = "real"
    (trial / "config.json").write_text(json.dumps(config))
    table = rows(trial / "episodes.csv")
    for number, row in enumerate(table):
        row.update(achieved_cycle_ms_mean=str(40.0 + number),
                   achieved_cycle_ms_max=str(41.0 + number),
                   observation_age_ms_p50=str(float(number)), overruns=str(number % 2))  # fmt: skip
    table[-1]["end_reason"] = "stale_observation"
    with (trial / "episodes.csv").open("w", newline="") as file:
        writer = csv.DictWriter(file, list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    make_figures(plan.out_dir, study)
    n = len(table)
    longest_p99 = np.quantile(41.0 + np.arange(n), 0.99)
    expected = (
        f"| baseline | real | {n} | {40.0 + (n - 1) / 2:.3f} | {longest_p99:.2f} "
        f"| {41.0 + n - 1:.2f} | {n // 2} | 1 | {np.median(np.arange(n)):.2f} |"
    )
    assert expected in (plan.out_dir / "summary.md").read_text()
    # An episodes.csv without the timing columns (a hand-made one) gives no timing row.
    with (trial / "episodes.csv").open("w", newline="") as file:
        kept = [k for k in table[0] if k not in ("achieved_cycle_ms_mean", "overruns")]
        writer = csv.DictWriter(file, kept, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(table)
    make_figures(plan.out_dir, study)
    assert "| baseline | real |" not in (plan.out_dir / "summary.md").read_text()


def test_a_study_folder_refuses_other_settings(tmp_path: Path) -> None:
    study = load_study("baseline")
    run_study(StudyPlan(study, tmp_path / "b", trials=1, steps=100, batch_episodes=1))
    with pytest.raises(ValueError, match="other settings"):
        run_study(StudyPlan(study, tmp_path / "b", trials=1, steps=200, batch_episodes=1))
    with pytest.raises(ValueError, match="backend must be one of"):
        run_study(StudyPlan(study, tmp_path / "c", trials=1), backend="slurm")
    with pytest.raises(ValueError, match="one robot runs one trial"):
        run_study(StudyPlan(study, tmp_path / "d", host="10.0.0.2"), workers=2)


def test_the_ray_backend_gives_the_same_results_as_the_local_one(tmp_path: Path) -> None:
    study = load_study("action-update-delay")
    local = StudyPlan(study, tmp_path / "local", **TINY)
    on_ray = StudyPlan(study, tmp_path / "ray", **TINY)
    run_study(local, workers=2)
    run_study(on_ray, backend="ray", workers=2)
    files = sorted(p.relative_to(local.out_dir) for p in local.out_dir.rglob("episodes.csv"))
    assert len(files) == 4
    for relative in files:
        assert rows(local.out_dir / relative) == rows(on_ray.out_dir / relative)
    described = json.loads((on_ray.out_dir / "study.json").read_text())
    assert described["study"] == "action-update-delay" and described["trials"] == 2


def test_trials_of_identical_settings_are_reused_from_another_study(tmp_path: Path) -> None:
    link = StudyPlan(load_study("link"), tmp_path / "link", **TINY)
    run_study(link, workers=2)
    plan = StudyPlan(load_study("action-update-delay"), tmp_path / "delay", **TINY)
    outcome = run_study(plan, workers=2, reuse=[tmp_path / "link"])
    # "no delay" is the wired baseline: copied; the delayed setup has no match: run.
    assert sorted((t.setup.label, t.seed) for t in outcome.reused) == [
        ("no delay", 0), ("no delay", 1)
    ]  # fmt: skip
    assert sorted(t.setup.label for t in outcome.ran) == ["exponential, mean 80 ms"] * 2
    for seed in (0, 1):
        copied = plan.out_dir / "no-delay" / f"trial-{seed}"
        source = link.out_dir / "wired" / f"trial-{seed}"
        assert rows(copied / "episodes.csv") == rows(source / "episodes.csv")
        assert json.loads((copied / "reused.json").read_text())["from"] == str(source.resolve())
    assert not list(plan.out_dir.rglob(".trial-*"))  # no staging folder left behind
    # Running again finds everything finished; real time never reuses.
    again = run_study(plan, workers=2, reuse=[tmp_path / "link"])
    assert not again.ran and not again.reused and len(again.skipped) == 4
    with pytest.raises(ValueError, match="reuse needs simulated time"):
        real_time = StudyPlan(load_study("link"), tmp_path / "rt", clock="real")
        run_study(real_time, reuse=[link.out_dir])
    with pytest.raises(FileNotFoundError, match="does not exist"):
        run_study(StudyPlan(load_study("link"), tmp_path / "x", **TINY), reuse=[tmp_path / "none"])


def test_the_fidelity_settings_are_setup_elements_of_a_study() -> None:
    delay = load_study("actuation-delay")
    kinds = {(str(s.config.setup.delays.actuation), s.config.setup.action.speedj_t_s)
             for s in delay.setups}  # fmt: skip
    assert kinds == {
        (d, t)
        for d in ("none", "sleep:exponential:0.002", "queue:exponential:0.002")
        for t in (0.008, 0.016)
    }
    six = load_study("6d")
    assert [s.train_config(0, 200).learner.hidden for s in six.setups] == [(64, 64), (128, 128)]
    study = parse_study(
        'name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\n'
        'program_timing = { compile_time_s = 0.002, same_cycle = "queue" }\n'
    )
    config = study.setups[0].train_config(0, 1)
    timing = config.setup.robot.program_timing
    assert timing == ProgramTiming(compile_time_s=0.002, same_cycle="queue")
    with pytest.raises(StudyError, match="must say how it is applied"):
        parse_study(
            'name = "x"\nversion = 1\nminutes = 1\n[[setup]]\nlabel = "a"\n'
            'actuation_delay = "exponential:0.002"\n'
        )
