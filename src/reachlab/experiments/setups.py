"""Studies as data: named, versioned setup files, loaded and checked before anything runs.

A study is a TOML file: a name, a version, a description, the agent-experience budget
per trial in minutes, and a list of setups, each a label and the setup elements it
changes from the baseline (UR5 Reacher 2D, 40 ms, velocity control, concurrent
runtime, no delays, wired link, TRPO):

.. code-block:: toml

    name = "cycle-time"
    version = 1
    description = "Action cycle time at equal agent-experience time"
    minutes = 100

    [[setup]]
    label = "8 ms"
    cycle_s = 0.008

Each setup but the first is compared with the first in the study's summary (paired by
seed); ``compare_to = "LABEL"`` names another setup of the study to compare it with
instead (the actuation-delay study compares its ``t 16 ms`` setups with ``no delay, t
16 ms``). It changes no trial.

The study's own files ship in ``reachlab/experiments/studies/`` (:data:`BUILT_IN`
names them); a user's file is loaded the same way by its path. Every field is
checked when the file is loaded, and a bad one is an error naming the file, the
setup and the field, with the allowed keys or values.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from reachlab.agents.training import Budget, TrainConfig

STUDY_KEYS = ("name", "version", "description", "minutes", "overlay_trials", "setup")
SETUP_KEYS = (
    "label", "dims", "cycle_s", "control", "reward", "runtime", "action_delay",
    "actuation_delay", "link", "episode_s", "speedj_t_s", "program_timing",
    "agent_latency", "update_latency", "learner", "std", "hidden", "batch_episodes",
    "collection", "compare_to",
)  # fmt: skip
"""What a setup may change: the setup elements of the study (docs/study.md) and the
learner. The names are the flat options of :mod:`reachlab.setup`."""


class StudyError(ValueError):
    """A study file that cannot be used, with where and why."""


@dataclass(frozen=True)
class StudySetup:
    """One setup of a study: a label, and what it changes from the baseline, parsed (a
    :class:`~reachlab.agents.training.TrainConfig` of trial seed 0 and a default budget;
    :meth:`train_config` gives each trial's)."""

    label: str
    config: TrainConfig = field(default_factory=TrainConfig)
    compare_to: str | None = None
    """The label of the setup this one is compared with (None: the study's first)."""

    @property
    def slug(self) -> str:
        """The setup's folder name: the label in lower case, runs of other characters
        as one dash (``"velocity, 8 ms"`` → ``velocity-8-ms``)."""
        return re.sub(r"[^a-z0-9]+", "-", self.label.lower()).strip("-")

    def train_config(
        self,
        seed: int,
        minutes: float,
        *,
        clock: str | None = None,
        host: str | None = None,
        steps: int | None = None,
        batch_episodes: int | None = None,
        realtime_priority: int | None = None,
    ) -> TrainConfig:
        """Trial ``seed`` of this setup: ``minutes`` of agent experience (or ``steps``),
        on ``clock`` or the robot at ``host``, with ``batch_episodes`` instead of the
        setup's own (a tiny study)."""
        setup = self.config.setup
        changes: dict[str, Any] = {} if clock is None else {"clock": clock}
        if host is not None:
            changes.update(robot="host", host=host)
        if realtime_priority is not None:
            changes["realtime_priority"] = realtime_priority
        if changes:
            setup = setup.replace(**changes)
        learner = self.config.learner
        if batch_episodes is not None:
            learner = dataclasses.replace(learner, batch_episodes=batch_episodes)
        if steps is None:
            steps = max(1, round(minutes * 60.0 / setup.timing.action_cycle_s))
        # Checkpoints at every batch: an interrupted study loses at most one batch.
        budget = Budget(steps=steps, checkpoint_episodes=learner.batch_episodes)
        return TrainConfig(setup, learner, budget, seed)


@dataclass(frozen=True)
class Study:
    """A named, versioned set of setups, each run for several trials."""

    name: str
    version: int
    description: str
    minutes: float
    setups: tuple[StudySetup, ...]
    overlay_trials: bool = False
    source: str = ""

    def setup(self, label: str) -> StudySetup:
        for setup in self.setups:
            if setup.label == label:
                return setup
        raise KeyError(f"study {self.name!r} has no setup {label!r}")

    def reference(self, setup: StudySetup) -> StudySetup | None:
        """The setup ``setup`` is compared with in the summary (None for the first)."""
        if setup.compare_to is not None:
            return self.setup(setup.compare_to)
        return None if setup is self.setups[0] else self.setups[0]


def built_in_studies() -> tuple[str, ...]:
    """Names of the studies that ship with reachlab."""
    folder = resources.files("reachlab.experiments") / "studies"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_study(name_or_path: str | Path) -> Study:
    """A built-in study by name (``"cycle-time"``) or a study file by path."""
    text_name = str(name_or_path)
    if text_name in built_in_studies():
        resource = resources.files("reachlab.experiments") / "studies" / f"{text_name}.toml"
        return parse_study(resource.read_text(encoding="utf-8"), f"built-in study {text_name}")
    path = Path(name_or_path)
    if not path.is_file():
        raise StudyError(
            f"no study {text_name!r}: not a built-in study ({', '.join(built_in_studies())}) "
            "and not a file"
        )
    return parse_study(path.read_text(encoding="utf-8"), str(path))


def parse_study(text: str, source: str = "<text>") -> Study:
    """Parse and check a study file's text (``source`` names it in errors)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise StudyError(f"{source}: not valid TOML: {error}") from None
    unknown = sorted(set(data) - set(STUDY_KEYS))
    if unknown:
        raise StudyError(f"{source}: unknown keys {unknown}; allowed: {list(STUDY_KEYS)}")
    for key in ("name", "version", "minutes", "setup"):
        if key not in data:
            raise StudyError(f"{source}: missing {key!r}")
    name, version, minutes = data["name"], data["version"], data["minutes"]
    if not isinstance(name, str) or not re.fullmatch(r"[a-z0-9][a-z0-9-]*", name):
        raise StudyError(f"{source}: name must be lower-case letters, digits and '-', got {name!r}")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise StudyError(f"{source}: version must be a positive integer, got {version!r}")
    if isinstance(minutes, bool) or not isinstance(minutes, int | float) or not minutes > 0:
        raise StudyError(f"{source}: minutes must be a positive number, got {minutes!r}")
    raw_setups = data["setup"]
    if not isinstance(raw_setups, list) or not raw_setups:
        raise StudyError(f"{source}: needs at least one [[setup]]")
    setups = tuple(_parse_setup(raw, i, source) for i, raw in enumerate(raw_setups))
    slugs = [s.slug for s in setups]
    if len(set(slugs)) != len(slugs):
        raise StudyError(f"{source}: setup labels must differ (as folder names: {slugs})")
    labels = [s.label for s in setups]
    for setup in setups:
        if setup.compare_to is not None and (
            setup.compare_to not in labels or setup.compare_to == setup.label
        ):
            raise StudyError(
                f"{source}, setup {setup.label!r}: compare_to must name another setup of "
                f"the study ({labels}), got {setup.compare_to!r}"
            )
    overlay = data.get("overlay_trials", False)
    if not isinstance(overlay, bool):
        raise StudyError(f"{source}: overlay_trials must be true or false, got {overlay!r}")
    return Study(
        name, version, str(data.get("description", "")), float(minutes), setups, overlay, source
    )


def _parse_setup(raw: Any, index: int, source: str) -> StudySetup:
    where = f"{source}, setup {index + 1}"
    if not isinstance(raw, dict):
        raise StudyError(f"{where}: a setup is a table of settings")
    label = raw.get("label")
    if not isinstance(label, str) or not label.strip():
        raise StudyError(f"{where}: needs a non-empty label")
    where = f"{source}, setup {label!r}"
    unknown = sorted(set(raw) - set(SETUP_KEYS))
    if unknown:
        raise StudyError(f"{where}: unknown keys {unknown}; allowed: {list(SETUP_KEYS)}")
    options = {k: v for k, v in raw.items() if k not in ("label", "compare_to")}
    compare_to = raw.get("compare_to")
    if compare_to is not None and not isinstance(compare_to, str):
        raise StudyError(f"{where}: compare_to must be a setup's label, got {compare_to!r}")
    try:
        # Parsed here, once: what the environment would refuse is refused now,
        # before any trial starts.
        config = TrainConfig.from_options(**options)
    except (TypeError, ValueError) as error:
        raise StudyError(f"{where}: {error}") from None
    return StudySetup(label.strip(), config, compare_to.strip() if compare_to else None)


__all__ = [
    "SETUP_KEYS",
    "STUDY_KEYS",
    "Study",
    "StudyError",
    "StudySetup",
    "built_in_studies",
    "load_study",
    "parse_study",
]
