"""Learning curves: per-episode CSVs of training runs, averaged over trials, and their plots.

A training run writes ``episodes.csv``, one row per finished episode. It needs
these columns, in any order (other columns are ignored):

* ``episode``: 0, 1, 2, ... (a whole number);
* ``steps``: agent steps taken by the end of this episode, over the whole run (whole);
* ``experience_s``: agent experience by the end of this episode, over the whole run,
  in seconds (steps × action cycle);
* ``return``: the episode's return;
* ``length``: steps in this episode (whole);
* ``final_distance_m``: fingertip-to-target distance at the episode's end, in metres.

A run killed while writing can leave a partial last line; :func:`read_episodes`
drops a last row that has fewer cells than the header and rejects anything else
that is malformed, with the file and line in the message.

Definitions used throughout:

* **Trailing average** (:func:`moving_average`) of episode ``i`` with window ``w``:
  the mean return of episodes ``max(0, i − w + 1) ... i``, so the first ``w − 1``
  averages are over fewer episodes. This is the "average return" of a learning curve.
* **Common grid** (:func:`learning_curve`): trials end their episodes at different
  steps, so each trial's trailing average is put on the same ``bins`` equal bins
  from 0 to the end of the shortest trial (in agent experience or in steps): a bin's
  value is the mean trailing average of the episodes that ended in it
  (:func:`binned_curve`), or, if none did, the trailing average linearly
  interpolated at the bin centre between the episodes around it. Before a trial's
  first episode ended it has no value there (NaN).
* **Mean and standard error across trials**: at each point, over the trials with a
  value there (NaN-safe), the mean and ``std(ddof=1) / sqrt(n)``; the standard error
  is 0 for a single trial and NaN where no trial has a value.

Figures are drawn on matplotlib's Agg canvas directly (no display, pyplot's global
state untouched) and written atomically: a temporary file in the target's
directory, then ``os.replace``.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import ArrayLike

from reachlab.files import write_atomically

EPISODE_COLUMNS = ("episode", "steps", "experience_s", "return", "length", "final_distance_m")
"""The columns :func:`read_episodes` needs (in any order, among any others)."""

_INTEGER_COLUMNS = frozenset({"episode", "steps", "length"})

X_AXES = ("experience_s", "steps")
"""What a learning curve can be drawn against."""

DEFAULT_WINDOW = 20
"""Episodes in the trailing average of a learning curve (at 4 s per episode, 80 s
of agent experience)."""

DEFAULT_BINS = 100


# --- episode tables ------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class EpisodeTable:
    """One trial's episodes: one read-only array per column, one entry per episode.

    ``return_`` holds the ``return`` column (``return`` is a Python keyword);
    :meth:`column` takes the CSV names. ``columns`` is the header of the file read
    (all of it, including columns this table does not keep).
    """

    episode: np.ndarray
    steps: np.ndarray
    experience_s: np.ndarray
    return_: np.ndarray
    length: np.ndarray
    final_distance_m: np.ndarray
    columns: tuple[str, ...] = EPISODE_COLUMNS

    def __post_init__(self) -> None:
        size = None
        for name in EPISODE_COLUMNS:
            attribute = _attribute(name)
            dtype = np.int64 if name in _INTEGER_COLUMNS else np.float64
            array = np.array(getattr(self, attribute), dtype=dtype)
            if array.ndim != 1:
                raise ValueError(f"column {name!r} must be 1-D, got shape {array.shape}")
            if size is None:
                size = array.size
            elif array.size != size:
                raise ValueError(
                    f"all columns must have the same length: {name!r} has {array.size} "
                    f"entries, 'episode' has {size}"
                )
            array.setflags(write=False)
            object.__setattr__(self, attribute, array)
        object.__setattr__(self, "columns", tuple(self.columns))

    def __len__(self) -> int:
        return len(self.episode)

    def column(self, name: str) -> np.ndarray:
        """The array of a column by its CSV name (``"return"`` gives ``return_``)."""
        if name not in EPISODE_COLUMNS:
            raise KeyError(f"no column {name!r}; the table keeps {', '.join(EPISODE_COLUMNS)}")
        return getattr(self, _attribute(name))


def _attribute(column: str) -> str:
    return "return_" if column == "return" else column


def read_episodes(path: str | os.PathLike[str]) -> EpisodeTable:
    """Read a training run's ``episodes.csv`` (see the module docstring for the columns).

    A last row with fewer cells than the header (a run killed mid-write) is ignored.
    Raises ``ValueError`` naming the file (and the line, where there is one) for an
    empty file, a header without episodes, a missing or repeated column, a row with
    the wrong number of cells, and a cell that is not a number (or, in ``episode``,
    ``steps`` and ``length``, not a whole number).
    """
    try:
        with open(path, encoding="utf-8-sig", newline="") as file:
            reader = csv.reader(file)
            rows = [(reader.line_num, row) for row in reader if row]
    except (csv.Error, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not a readable UTF-8 CSV file: {error}") from None
    if not rows:
        raise ValueError(
            f"{path}: the file is empty (expected a header with the columns "
            f"{', '.join(EPISODE_COLUMNS)})"
        )
    header = tuple(cell.strip() for cell in rows[0][1])
    repeated = sorted({name for name in header if name and header.count(name) > 1})
    if repeated:
        raise ValueError(f"{path}: repeated column(s) in the header: {', '.join(repeated)}")
    missing = [name for name in EPISODE_COLUMNS if name not in header]
    if missing:
        raise ValueError(
            f"{path}: missing column(s) {', '.join(map(repr, missing))}; "
            f"the header has {', '.join(map(repr, header))}"
        )
    body = rows[1:]
    if body and len(body[-1][1]) < len(header):
        body = body[:-1]  # a partial last line: the run stopped while writing it
    if not body:
        raise ValueError(f"{path}: no episodes, only a header")
    index = {name: header.index(name) for name in EPISODE_COLUMNS}
    values: dict[str, list[float]] = {name: [] for name in EPISODE_COLUMNS}
    for line, row in body:
        if len(row) != len(header):
            raise ValueError(
                f"{path}: line {line} has {len(row)} cells, the header {len(header)}: {row}"
            )
        for name, position in index.items():
            values[name].append(_parse_cell(path, line, name, row[position]))
    return EpisodeTable(
        **{_attribute(name): np.array(column) for name, column in values.items()},
        columns=header,
    )


def _parse_cell(path: str | os.PathLike[str], line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise ValueError(
            f"{path}: line {line}: column {column!r} is not a number: {cell!r}"
        ) from None
    if column in _INTEGER_COLUMNS and not value.is_integer():
        raise ValueError(
            f"{path}: line {line}: column {column!r} must be a whole number, got {cell!r}"
        )
    return value


# --- curves --------------------------------------------------------------------------


def moving_average(values: ArrayLike, window: int) -> np.ndarray:
    """Trailing mean: entry ``i`` is the mean of ``values[max(0, i - window + 1) : i + 1]``.

    The first ``window - 1`` entries average over fewer values. Non-finite values are
    left out of the windows they fall in (an entry whose window has no finite value
    is NaN).
    """
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window must be a whole number of episodes >= 1, got {window!r}")
    data = np.asarray(values, dtype=np.float64)
    if data.ndim != 1:
        raise ValueError(f"moving_average needs a 1-D series, got shape {data.shape}")
    finite = np.isfinite(data)
    sums = np.concatenate(([0.0], np.cumsum(np.where(finite, data, 0.0))))
    counts = np.concatenate(([0], np.cumsum(finite)))
    end = np.arange(1, data.size + 1)
    start = np.maximum(end - int(window), 0)
    window_sums = sums[end] - sums[start]
    window_counts = counts[end] - counts[start]
    result = np.full(data.size, np.nan)
    np.divide(window_sums, window_counts, out=result, where=window_counts > 0)
    return result


def binned_curve(x: ArrayLike, y: ArrayLike, edges: ArrayLike) -> np.ndarray:
    """The mean of ``y`` over the points whose ``x`` falls in each bin; NaN for empty bins.

    Bins are ``(edges[i], edges[i + 1]]``, the first one also closed on the left:
    an episode that ends at exactly ``edges[i + 1]`` counts towards the experience up
    to that point. Points outside all bins, and pairs with a non-finite ``x`` or
    ``y``, are left out. Returns ``len(edges) - 1`` values.
    """
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    bounds = np.asarray(edges, dtype=np.float64)
    if xs.ndim != 1 or xs.shape != ys.shape:
        raise ValueError(
            f"x and y must be 1-D and of equal length, got shapes {xs.shape} and {ys.shape}"
        )
    if bounds.ndim != 1 or bounds.size < 2:
        raise ValueError(f"edges must be 1-D with at least 2 entries, got shape {bounds.shape}")
    if not np.all(np.isfinite(bounds)) or np.any(np.diff(bounds) <= 0):
        raise ValueError("edges must be finite and strictly increasing")
    keep = np.isfinite(xs) & np.isfinite(ys) & (xs >= bounds[0]) & (xs <= bounds[-1])
    xs, ys = xs[keep], ys[keep]
    bins = bounds.size - 1
    index = np.clip(np.searchsorted(bounds, xs, side="left") - 1, 0, bins - 1)
    sums = np.bincount(index, weights=ys, minlength=bins)
    counts = np.bincount(index, minlength=bins)
    result = np.full(bins, np.nan)
    np.divide(sums, counts, out=result, where=counts > 0)
    return result


def mean_and_stderr(values: ArrayLike, axis: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard error and count of the finite values along ``axis`` (trials).

    Standard error is ``std(ddof=1) / sqrt(n)`` over the ``n`` finite values: 0 when
    ``n == 1``; mean and standard error are NaN when ``n == 0``.
    """
    data = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(data)
    count = finite.sum(axis=axis)
    total = np.where(finite, data, 0.0).sum(axis=axis)
    mean = np.full(np.shape(count), np.nan)
    np.divide(total, count, out=mean, where=count > 0)
    deviation = np.where(finite, data - np.expand_dims(mean, axis), 0.0)
    squares = (deviation**2).sum(axis=axis)
    variance = np.zeros(np.shape(count))
    np.divide(squares, count - 1, out=variance, where=count > 1)
    stderr = np.full(np.shape(count), np.nan)
    np.sqrt(variance / np.maximum(count, 1), out=stderr, where=count > 0)
    return mean, stderr, count


@dataclass(frozen=True, eq=False)
class Curve:
    """A learning curve of one or more trials on a common grid (read-only arrays)."""

    x: np.ndarray
    """Grid: the centres of ``bins`` equal bins from 0 to the shortest trial's end."""
    edges: np.ndarray
    """The bins' edges (``len(x) + 1``; ``edges[0] == 0``)."""
    mean: np.ndarray
    """Mean across trials of the trailing-average return at each grid point."""
    stderr: np.ndarray
    """Standard error across trials (0 for one trial)."""
    count: np.ndarray
    """Trials with a value at each grid point (fewer before every trial's first episode)."""
    trials: np.ndarray
    """Per-trial curves, shape ``(trials, len(x))``."""
    x_name: str
    """``"experience_s"`` or ``"steps"``."""
    window: int
    """Episodes in the trailing average."""

    def __post_init__(self) -> None:
        for name in ("x", "edges", "mean", "stderr", "count", "trials"):
            array = np.array(getattr(self, name))
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def n_trials(self) -> int:
        return int(self.trials.shape[0])


def learning_curve(
    tables: EpisodeTable | Sequence[EpisodeTable],
    x: str = "experience_s",
    bins: int = DEFAULT_BINS,
    window: int = DEFAULT_WINDOW,
) -> Curve:
    """Trailing-average return of each trial on a common grid, with mean and s.e. across trials.

    ``x`` is ``"experience_s"`` or ``"steps"``; the grid is ``bins`` equal bins from 0
    to the smallest last ``x`` of the trials (episodes after it are not binned, but
    help interpolate up to it). See the module docstring for how a bin gets its value.
    """
    trials = [tables] if isinstance(tables, EpisodeTable) else list(tables)
    if not trials:
        raise ValueError("learning_curve needs at least one trial")
    if x not in X_AXES:
        raise ValueError(f"x must be one of {', '.join(X_AXES)}, got {x!r}")
    if isinstance(bins, bool) or not isinstance(bins, int | np.integer) or bins < 1:
        raise ValueError(f"bins must be a whole number >= 1, got {bins!r}")
    series = []
    for number, table in enumerate(trials):
        xs = table.column(x).astype(np.float64)
        if xs.size == 0:
            raise ValueError(f"trial {number} has no episodes")
        if not np.all(np.isfinite(xs)) or np.any(np.diff(xs) < 0):
            raise ValueError(f"trial {number}: {x} must be finite and never decrease")
        series.append((xs, moving_average(table.return_, window)))
    end = min(float(xs[-1]) for xs, _ in series)
    if not end > 0:
        raise ValueError(f"the shortest trial ends at {x} = {end:g}; a curve needs it > 0")
    edges = np.linspace(0.0, end, bins + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    curves = np.empty((len(series), bins))
    for row, (xs, average) in enumerate(series):
        curve = binned_curve(xs, average, edges)
        gaps = np.isnan(curve) & (centres >= xs[0])
        curve[gaps] = np.interp(centres[gaps], xs, average)
        curves[row] = curve
    mean, stderr, count = mean_and_stderr(curves, axis=0)
    return Curve(centres, edges, mean, stderr, count, curves, x, int(window))


# --- summaries -----------------------------------------------------------------------


def summary_row(tables: EpisodeTable | Sequence[EpisodeTable], last: int = 20) -> dict[str, Any]:
    """Mean and standard error across trials of the early and late performance.

    Per trial: the mean return of its first ``last`` episodes and of its last
    ``last`` episodes, and the mean final distance (cm) of its last ``last`` episodes
    (a trial with fewer episodes uses all of them). Across trials: mean and standard
    error as in the module docstring. Keys: ``trials``, ``last``, ``episodes_min``
    (the fewest episodes of any trial), and ``return_first_mean``,
    ``return_first_se``, ``return_last_mean``, ``return_last_se``,
    ``final_distance_cm_mean``, ``final_distance_cm_se``; numbers are Python floats.
    """
    trials = [tables] if isinstance(tables, EpisodeTable) else list(tables)
    if not trials:
        raise ValueError("summary_row needs at least one trial")
    if isinstance(last, bool) or not isinstance(last, int | np.integer) or last < 1:
        raise ValueError(f"last must be a whole number of episodes >= 1, got {last!r}")
    for number, table in enumerate(trials):
        if len(table) == 0:
            raise ValueError(f"trial {number} has no episodes")
    per_trial = {
        "return_first": [finite_mean(t.return_[:last]) for t in trials],
        "return_last": [finite_mean(t.return_[-last:]) for t in trials],
        "final_distance_cm": [finite_mean(t.final_distance_m[-last:]) * 100 for t in trials],
    }
    row: dict[str, Any] = {
        "trials": len(trials),
        "last": int(last),
        "episodes_min": min(len(t) for t in trials),
    }
    for name, values in per_trial.items():
        mean, stderr, _ = mean_and_stderr(values)
        row[f"{name}_mean"] = float(mean)
        row[f"{name}_se"] = float(stderr)
    return row


def finite_mean(values: np.ndarray) -> float:
    """The mean of the finite entries (NaN when there are none)."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


# --- figures -------------------------------------------------------------------------


def plot_learning_curves(
    series: Mapping[str, Curve],
    path: str | os.PathLike[str],
    *,
    title: str = "Learning curves",
    x_label: str | None = None,
    y_label: str | None = None,
    overlay_trials: bool = False,
) -> Path:
    """Draw each named curve's mean with a shaded ±1 standard-error band; save a PNG.

    With ``overlay_trials`` each trial's curve is drawn too, thin and translucent in
    its series' colour (repeated same-seed runs show how repeatable learning is).
    Curves against ``experience_s`` are drawn in minutes, labelled "agent experience
    (minutes)"; against ``steps``, "agent steps". ``x_label`` and ``y_label``
    replace the default labels. All curves must share their x axis. The PNG is
    written atomically and its parent directories are created; returns its path.
    """
    if not series:
        raise ValueError("plot_learning_curves needs at least one curve")
    x_names = {curve.x_name for curve in series.values()}
    if len(x_names) != 1:
        raise ValueError(f"all curves must share their x axis, got {', '.join(sorted(x_names))}")
    (x_name,) = x_names
    if x_name not in X_AXES:
        raise ValueError(f"unknown x axis {x_name!r}; expected one of {', '.join(X_AXES)}")
    from matplotlib import rcParams
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    in_minutes = x_name == "experience_s"
    scale = 1 / 60 if in_minutes else 1.0
    if x_label is None:
        x_label = "agent experience (minutes)" if in_minutes else "agent steps"
    if y_label is None:
        windows = {curve.window for curve in series.values()}
        y_label = (
            f"average return (last {windows.pop()} episodes)"
            if len(windows) == 1
            else "average return"
        )

    figure = Figure(figsize=(7.0, 4.5), dpi=120, layout="tight")
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    colors = rcParams["axes.prop_cycle"].by_key().get("color", ["C0"])
    for number, (name, curve) in enumerate(series.items()):
        color = colors[number % len(colors)]
        xs = curve.x * scale
        if overlay_trials:
            for trial in curve.trials:
                axes.plot(xs, trial, color=color, linewidth=0.7, alpha=0.35)
        label = f"{name} (n = {curve.n_trials})"
        axes.plot(xs, curve.mean, color=color, linewidth=2.0, label=label)
        axes.fill_between(
            xs,
            curve.mean - curve.stderr,
            curve.mean + curve.stderr,
            color=color,
            alpha=0.2,
            linewidth=0,
        )
    axes.set_title(title)
    axes.set_xlabel(x_label)
    axes.set_ylabel(y_label)
    axes.set_xlim(left=0)
    axes.grid(alpha=0.4)
    axes.legend(fontsize="small", loc="best", title="mean ± 1 s.e.", title_fontsize="small")

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)

    def write(file: IO[bytes]) -> None:
        figure.savefig(file, format="png")

    return write_atomically(target, write, binary=True)
