"""Episode CSVs, trailing averages, binned curves, learning curves, summaries and plots."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from reachlab.analysis.curves import (
    EPISODE_COLUMNS,
    Curve,
    EpisodeTable,
    binned_curve,
    learning_curve,
    mean_and_stderr,
    moving_average,
    plot_learning_curves,
    read_episodes,
    summary_row,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def make_table(
    returns: Sequence[float],
    length: int = 100,
    cycle_s: float = 0.04,
    distances_m: Sequence[float] | None = None,
) -> EpisodeTable:
    """Episodes of ``length`` steps each at ``cycle_s`` per step."""
    count = len(returns)
    steps = length * np.arange(1, count + 1)
    return EpisodeTable(
        episode=np.arange(count),
        steps=steps,
        experience_s=steps * cycle_s,
        return_=np.asarray(returns, dtype=float),
        length=np.full(count, length),
        final_distance_m=np.full(count, 0.1) if distances_m is None else distances_m,
    )


def write_rows(path: Path, header: Sequence[str], rows: Sequence[Sequence[object]]) -> Path:
    with open(path, "w", encoding="utf-8", newline="") as file:
        writer = csv.writer(file, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
    return path


def episode_rows(count: int) -> list[list[object]]:
    return [
        [i, 100 * (i + 1), repr(4.0 * (i + 1)), repr(-50.0 + 2.5 * i), 100, repr(0.3 / (i + 1))]
        for i in range(count)
    ]


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.rglob("*") if p.name.endswith(".tmp"))


# --- reading -------------------------------------------------------------------------


def test_csv_round_trip(tmp_path: Path) -> None:
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, episode_rows(5))
    table = read_episodes(path)
    assert len(table) == 5
    assert table.columns == EPISODE_COLUMNS
    assert table.episode.tolist() == [0, 1, 2, 3, 4]
    assert table.episode.dtype == np.int64 and table.steps.dtype == np.int64
    assert table.steps.tolist() == [100, 200, 300, 400, 500]
    assert table.experience_s.tolist() == [4.0, 8.0, 12.0, 16.0, 20.0]
    assert table.return_.tolist() == [-50.0, -47.5, -45.0, -42.5, -40.0]
    assert table.length.tolist() == [100] * 5
    assert table.final_distance_m.tolist() == [0.3 / (i + 1) for i in range(5)]
    assert table.column("return") is table.return_
    with pytest.raises(ValueError):
        table.return_[0] = 0.0  # read-only


def test_extra_columns_in_any_order_are_ignored(tmp_path: Path) -> None:
    header = ["wall_s", "return", "final_distance_m", "episode", "length", "steps", "experience_s"]
    rows = [
        ["12.5", "-3", "0.02", "0", "100", "100", "4"],
        ["30", "-2", "0.01", "1", "100", "200", "8"],
    ]
    table = read_episodes(write_rows(tmp_path / "episodes.csv", header, rows))
    assert table.columns == tuple(header)
    assert table.return_.tolist() == [-3.0, -2.0]
    assert table.steps.tolist() == [100, 200]
    assert table.experience_s.tolist() == [4.0, 8.0]
    with pytest.raises(KeyError, match="wall_s"):
        table.column("wall_s")


def test_a_partial_last_line_is_ignored(tmp_path: Path) -> None:
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, episode_rows(4))
    with open(path, "a", encoding="utf-8") as file:
        file.write("4,500,20.0,-4")  # killed mid-write: no newline, too few cells
    table = read_episodes(path)
    assert len(table) == 4
    assert table.episode.tolist() == [0, 1, 2, 3]


def test_a_short_row_before_the_last_is_an_error(tmp_path: Path) -> None:
    rows = episode_rows(4)
    rows[1] = rows[1][:3]
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, rows)
    with pytest.raises(ValueError, match=r"episodes\.csv: line 3 has 3 cells, the header 6"):
        read_episodes(path)


def test_a_long_last_row_is_an_error(tmp_path: Path) -> None:
    rows = episode_rows(3)
    rows[-1] = [*rows[-1], "surplus"]
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, rows)
    with pytest.raises(ValueError, match="line 4 has 7 cells"):
        read_episodes(path)


def test_missing_column(tmp_path: Path) -> None:
    header = [c for c in EPISODE_COLUMNS if c != "final_distance_m"]
    path = write_rows(tmp_path / "episodes.csv", header, [row[:5] for row in episode_rows(2)])
    with pytest.raises(ValueError, match=r"episodes\.csv: missing column\(s\) 'final_distance_m'"):
        read_episodes(path)


def test_non_numeric_cell_names_file_line_and_column(tmp_path: Path) -> None:
    rows = episode_rows(4)
    rows[2][3] = "oops"
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, rows)
    with pytest.raises(ValueError, match=r"episodes\.csv: line 4: column 'return' is not a number"):
        read_episodes(path)


def test_empty_cell_is_not_a_number(tmp_path: Path) -> None:
    rows = episode_rows(3)
    rows[0][5] = ""
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, rows)
    with pytest.raises(ValueError, match="line 2: column 'final_distance_m' is not a number"):
        read_episodes(path)


def test_fractional_steps_are_an_error(tmp_path: Path) -> None:
    rows = episode_rows(2)
    rows[1][1] = "200.5"
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, rows)
    with pytest.raises(ValueError, match="line 3: column 'steps' must be a whole number"):
        read_episodes(path)


def test_whole_numbers_written_as_floats_are_accepted(tmp_path: Path) -> None:
    rows = episode_rows(2)
    rows[1][1] = "200.0"
    table = read_episodes(write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, rows))
    assert table.steps.tolist() == [100, 200]


def test_empty_file_and_header_only(tmp_path: Path) -> None:
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ValueError, match=r"empty\.csv: the file is empty"):
        read_episodes(empty)
    header_only = write_rows(tmp_path / "header.csv", EPISODE_COLUMNS, [])
    with pytest.raises(ValueError, match=r"header\.csv: no episodes"):
        read_episodes(header_only)
    with open(header_only, "a", encoding="utf-8") as file:
        file.write("0,100,4.0")  # only a partial row
    with pytest.raises(ValueError, match="no episodes"):
        read_episodes(header_only)


def test_repeated_column(tmp_path: Path) -> None:
    header = [*EPISODE_COLUMNS, "return"]
    path = write_rows(tmp_path / "episodes.csv", header, [[*r, "1"] for r in episode_rows(2)])
    with pytest.raises(ValueError, match=r"repeated column.*return"):
        read_episodes(path)


def test_table_columns_must_have_equal_length() -> None:
    with pytest.raises(ValueError, match="same length"):
        EpisodeTable(
            episode=[0, 1],
            steps=[100, 200],
            experience_s=[4.0, 8.0],
            return_=[1.0],
            length=[100, 100],
            final_distance_m=[0.1, 0.1],
        )


# --- moving average and bins -----------------------------------------------------------


def test_moving_average_by_hand() -> None:
    values = [1.0, 2.0, 3.0, 4.0, 10.0]
    assert moving_average(values, 1).tolist() == values
    assert moving_average(values, 2) == pytest.approx([1.0, 1.5, 2.5, 3.5, 7.0])
    assert moving_average(values, 3) == pytest.approx([1.0, 1.5, 2.0, 3.0, 17 / 3])
    assert moving_average(values, 10) == pytest.approx([1.0, 1.5, 2.0, 2.5, 4.0])
    assert moving_average([], 3).size == 0


def test_moving_average_skips_nan() -> None:
    result = moving_average([1.0, math.nan, 3.0, math.nan, math.nan], 2)
    assert result[:4] == pytest.approx([1.0, 1.0, 3.0, 3.0])
    assert math.isnan(result[4])


@pytest.mark.parametrize("window", [0, -1, 2.5, True])
def test_moving_average_rejects_bad_windows(window: object) -> None:
    with pytest.raises(ValueError, match="window"):
        moving_average([1.0, 2.0], window)  # type: ignore[arg-type]


def test_binned_curve_by_hand() -> None:
    x = [0.0, 1.0, 1.5, 2.5, 4.0, 9.0, -1.0]
    y = [1.0, 2.0, 4.0, 5.0, 7.0, 100.0, 100.0]
    result = binned_curve(x, y, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    # [0, 1]: (1 + 2) / 2; (1, 2]: 4; (2, 3]: 5; (3, 4]: 7; (4, 5]: empty; 9 and -1 outside
    assert result[:4] == pytest.approx([1.5, 4.0, 5.0, 7.0])
    assert math.isnan(result[4])
    assert result.size == 5


def test_binned_curve_skips_non_finite_pairs() -> None:
    result = binned_curve([0.5, 0.6, math.nan], [2.0, math.nan, 9.0], [0.0, 1.0])
    assert result.tolist() == [2.0]


def test_binned_curve_validates() -> None:
    with pytest.raises(ValueError, match="equal length"):
        binned_curve([1.0, 2.0], [1.0], [0.0, 3.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        binned_curve([1.0], [1.0], [0.0, 2.0, 2.0])
    with pytest.raises(ValueError, match="at least 2"):
        binned_curve([1.0], [1.0], [0.0])


def test_mean_and_stderr() -> None:
    mean, stderr, count = mean_and_stderr([[1.0, 5.0, math.nan], [3.0, math.nan, math.nan]])
    assert mean[:2] == pytest.approx([2.0, 5.0])
    assert stderr[:2] == pytest.approx([1.0, 0.0])  # std([1, 3], ddof=1) / sqrt(2) = 1
    assert count.tolist() == [2, 1, 0]
    assert math.isnan(mean[2]) and math.isnan(stderr[2])


# --- learning curves -------------------------------------------------------------------


def test_two_trials_known_mean_and_stderr() -> None:
    low, high = make_table([-20.0] * 30), make_table([-10.0] * 30)
    curve = learning_curve([low, high], bins=10, window=5)
    assert isinstance(curve, Curve)
    assert curve.x_name == "experience_s" and curve.window == 5 and curve.n_trials == 2
    assert curve.edges[0] == 0.0 and curve.edges[-1] == pytest.approx(30 * 4.0)
    assert curve.x == pytest.approx(np.arange(10) * 12.0 + 6.0)
    assert curve.trials.shape == (2, 10)
    assert curve.mean == pytest.approx(np.full(10, -15.0))
    # std([-20, -10], ddof=1) / sqrt(2) = 7.0711 / 1.4142 = 5
    assert curve.stderr == pytest.approx(np.full(10, 5.0))
    assert curve.count.tolist() == [2] * 10


def test_three_trials_stderr_matches_numpy() -> None:
    rng = np.random.default_rng(1)
    tables = [make_table(rng.normal(-30, 5, 50)) for _ in range(3)]
    curve = learning_curve(tables, x="steps", bins=25, window=3)
    expected_se = np.std(curve.trials, axis=0, ddof=1) / np.sqrt(3)
    assert curve.mean == pytest.approx(curve.trials.mean(axis=0))
    assert curve.stderr == pytest.approx(expected_se)
    assert curve.edges[-1] == 5000.0


def test_single_trial_has_zero_stderr() -> None:
    curve = learning_curve(make_table(np.linspace(-50, -5, 40)), bins=20, window=4)
    assert curve.n_trials == 1
    assert np.all(curve.stderr == 0.0)
    assert curve.mean == pytest.approx(curve.trials[0])


def test_empty_bins_are_interpolated_and_nan_before_the_first_episode() -> None:
    # episodes end at steps 100, 200, 300, 400 with returns 0, 10, 20, 30; bins 50 wide
    curve = learning_curve(make_table([0.0, 10.0, 20.0, 30.0]), x="steps", bins=8, window=1)
    values = curve.trials[0]
    assert np.isnan(values[0])  # centre 25: no episode has ended yet
    # (50, 100]: 0; (100, 150] empty: 2.5 at 125; (150, 200]: 10; ... (350, 400]: 30
    assert values[1:] == pytest.approx([0.0, 2.5, 10.0, 12.5, 20.0, 22.5, 30.0])
    assert curve.count.tolist() == [0, 1, 1, 1, 1, 1, 1, 1]
    assert np.isnan(curve.mean[0]) and np.isnan(curve.stderr[0])


def test_grid_ends_at_the_shortest_trial() -> None:
    short = make_table([-10.0] * 10)  # ends at 1000 steps
    long = make_table([-30.0] * 10 + [1000.0] * 10, length=100)  # later returns past the end
    curve = learning_curve([short, long], x="steps", bins=5, window=1)
    assert curve.edges[-1] == 1000.0
    assert curve.trials[1] == pytest.approx(np.full(5, -30.0))
    assert curve.mean == pytest.approx(np.full(5, -20.0))


def test_trials_with_different_episode_boundaries_share_the_grid() -> None:
    # the same learning progress (return = experience in minutes) at two episode lengths
    fine = make_table([(i + 1) * 50 * 0.04 / 60 for i in range(120)], length=50)
    coarse = make_table([(i + 1) * 200 * 0.04 / 60 for i in range(30)], length=200)
    curve = learning_curve([fine, coarse], bins=12, window=1)
    assert curve.trials.shape == (2, 12)
    assert np.isfinite(curve.trials).all()
    # both trials lie on the same line, so they agree to within half an episode's slope
    assert np.abs(curve.trials[0] - curve.trials[1]).max() < 200 * 0.04 / 60


def test_learning_curve_errors() -> None:
    with pytest.raises(ValueError, match="at least one trial"):
        learning_curve([])
    with pytest.raises(ValueError, match="x must be one of"):
        learning_curve(make_table([1.0]), x="wall_s")
    with pytest.raises(ValueError, match="bins"):
        learning_curve(make_table([1.0]), bins=0)
    backwards = EpisodeTable(
        episode=[0, 1],
        steps=[200, 100],
        experience_s=[8.0, 4.0],
        return_=[1.0, 2.0],
        length=[100, 100],
        final_distance_m=[0.1, 0.1],
    )
    with pytest.raises(ValueError, match="trial 1: steps must be finite and never decrease"):
        learning_curve([make_table([1.0, 2.0]), backwards], x="steps")


def test_learning_curve_from_csv(tmp_path: Path) -> None:
    path = write_rows(tmp_path / "episodes.csv", EPISODE_COLUMNS, episode_rows(20))
    curve = learning_curve([read_episodes(path)], bins=4, window=1)
    # episodes end every 4 s; each bin (0, 20], (20, 40], ... holds 5 of returns -50 + 2.5 i
    assert curve.mean == pytest.approx([-45.0, -32.5, -20.0, -7.5])


# --- summaries ---------------------------------------------------------------------------


def test_summary_row_by_hand() -> None:
    one = make_table([1.0, 2.0, 3.0, 4.0], distances_m=[0.5, 0.4, 0.1, 0.05])
    two = make_table([3.0, 4.0, 5.0, 8.0], distances_m=[0.5, 0.3, 0.02, 0.03])
    row = summary_row([one, two], last=2)
    assert row["trials"] == 2 and row["last"] == 2 and row["episodes_min"] == 4
    # first two: 1.5 and 3.5; last two: 3.5 and 6.5; final distance: 7.5 and 2.5 cm
    assert row["return_first_mean"] == pytest.approx(2.5)
    assert row["return_first_se"] == pytest.approx(1.0)
    assert row["return_last_mean"] == pytest.approx(5.0)
    assert row["return_last_se"] == pytest.approx(1.5)
    assert row["final_distance_cm_mean"] == pytest.approx(5.0)
    assert row["final_distance_cm_se"] == pytest.approx(2.5)
    assert all(isinstance(row[key], float) for key in row if key.endswith(("_mean", "_se")))


def test_summary_row_single_trial_and_short_trials() -> None:
    row = summary_row(make_table([1.0, 3.0], distances_m=[0.2, 0.1]), last=20)
    assert row["trials"] == 1 and row["episodes_min"] == 2
    assert row["return_first_mean"] == pytest.approx(2.0)
    assert row["return_last_mean"] == pytest.approx(2.0)
    assert row["final_distance_cm_mean"] == pytest.approx(15.0)
    assert row["return_first_se"] == 0.0 and row["final_distance_cm_se"] == 0.0
    with pytest.raises(ValueError, match="at least one trial"):
        summary_row([])
    with pytest.raises(ValueError, match="last"):
        summary_row(make_table([1.0]), last=0)


# --- plots ---------------------------------------------------------------------------------


@pytest.fixture
def two_series() -> dict[str, Curve]:
    rng = np.random.default_rng(0)
    series = {}
    for name, offset in (("40 ms", 0.0), ("8 ms", -10.0)):
        tables = [make_table(np.linspace(-60, -10, 60) + offset + rng.normal(0, 3, 60))]
        tables.append(make_table(np.linspace(-60, -10, 60) + offset + rng.normal(0, 3, 60)))
        series[name] = learning_curve(tables, bins=30, window=5)
    return series


@pytest.mark.parametrize("overlay", [False, True])
def test_plot_writes_a_png(tmp_path: Path, two_series: dict[str, Curve], overlay: bool) -> None:
    target = tmp_path / "figures" / "nested" / "curves.png"
    written = plot_learning_curves(
        two_series, target, title="Reacher", x_label=None, overlay_trials=overlay
    )
    assert written == target
    data = target.read_bytes()
    assert data.startswith(PNG_SIGNATURE) and len(data) > 1000
    assert leftovers(tmp_path) == []


def test_plot_against_steps_and_overwrite(tmp_path: Path) -> None:
    curve = learning_curve([make_table([-5.0, -4.0, -3.0])], x="steps", bins=3, window=1)
    target = tmp_path / "curves.png"
    target.write_bytes(b"old")
    plot_learning_curves({"one trial": curve}, target, title="steps", x_label="steps taken")
    assert target.read_bytes().startswith(PNG_SIGNATURE)
    assert leftovers(tmp_path) == []


def test_plot_failure_leaves_the_old_file_and_no_temp(
    tmp_path: Path, two_series: dict[str, Curve], monkeypatch: pytest.MonkeyPatch
) -> None:
    from matplotlib.figure import Figure

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken)
    target = tmp_path / "curves.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk full"):
        plot_learning_curves(two_series, target, title="x")
    assert target.read_bytes() == b"old"
    assert leftovers(tmp_path) == []


def test_plot_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="at least one curve"):
        plot_learning_curves({}, tmp_path / "a.png", title="x")
    by_time = learning_curve(make_table([1.0, 2.0]), bins=2, window=1)
    by_steps = learning_curve(make_table([1.0, 2.0]), x="steps", bins=2, window=1)
    with pytest.raises(ValueError, match="share their x axis"):
        plot_learning_curves({"a": by_time, "b": by_steps}, tmp_path / "a.png", title="x")
    assert not (tmp_path / "a.png").exists()
    assert leftovers(tmp_path) == []
