"""The setup of a UR5 Reacher run: frozen, nested, typed, and parsed once where it enters.

A :class:`Setup` is everything that decides what a run is, apart from the learner and
its budget: the task, the timing (the agent's action cycle, the controller's cycle),
the action space, the delays and the link (as parsed spec objects), the runtime and
the robot (which one, where, over which interface). It enters reachlab at an *edge*
and is parsed there, once, into typed values: command-line options, a study file's
``[[setup]]`` tables and the environment's keyword arguments all speak the same flat
vocabulary (:data:`OPTIONS`, e.g. ``cycle_s``, ``action_delay``, ``link``) through
:meth:`Setup.from_options`; a run folder's ``config.json`` holds the nested form
(:meth:`Setup.to_dict`, :meth:`Setup.from_dict`). Past the edge nothing parses again:
the runtime factory (:mod:`reachlab.runtime.factory`) hands the spec objects and
enums on as they are.

Every refusal is a :class:`SetupError` naming the option in that flat vocabulary,
``"cycle_s: must be a positive number of seconds, got -1"``, whichever edge it came
through. Closed vocabularies are ``StrEnum``\\ s: their members are their text, so
they print, compare and serialise as the words users type.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from reachlab import pacing
from reachlab.delays.actuation import ActuationDelaySpec
from reachlab.delays.link import LinkSpec
from reachlab.delays.models import DelaySpec
from reachlab.driver.modes import Actuation, Transport
from reachlab.sim.timing import ProgramTiming
from reachlab.task.reacher import DEFAULT_SPEEDJ_T_S, DIMS, Control, ReacherConfig, Reward
from reachlab.ur import protocol

REAL_TIME_MAX_OBSERVATION_AGE_S = 0.1
"""In real time with the wired link, a step whose newest packet is older ends the
episode: a dozen CB3 cycles, well above a loaded machine's jitter, a tenth of the
driver's one-second packet timeout."""
LINK_MAX_OBSERVATION_AGE_S = 1.0
"""The same bound with a link model: the driver's packet timeout (a modelled link's
gaps are the network being studied)."""


class SetupError(ValueError):
    """A setup that cannot be run: ``option`` names what was wrong, in the options'
    flat vocabulary (:data:`OPTIONS`), ``reason`` says why."""

    def __init__(self, option: str, reason: str) -> None:
        super().__init__(f"{option}: {reason}")
        self.option = option
        self.reason = reason

    def __reduce__(self) -> tuple[type[SetupError], tuple[str, str]]:
        return type(self), (self.option, self.reason)


class Robot(StrEnum):
    SIM = "sim"
    """reachlab's simulated UR5 (embedded in simulated time, its own process in real time)."""
    HOST = "host"
    """A controller at an address (a real UR5, or ``reachlab sim`` elsewhere)."""


class Clock(StrEnum):
    SIM = "sim"
    """Simulated time: a deterministic discrete-event clock, no sockets (docs/simulated-time.md)."""
    REAL = "real"
    """Real time: the wall clock, TCP, the driver process."""


class RuntimeKind(StrEnum):
    CONCURRENT = "concurrent"
    """An environment thread wakes on every packet and sends the latest action's command."""
    SEQUENTIAL = "sequential"
    """No environment thread: each step reads the latest packet and sends one command."""


class StepAlignment(StrEnum):
    FREE = "free"
    """Each step returns at its deadline with the newest packet."""
    PACKET = "packet"
    """Each step returns right after the packet nearest its deadline (docs/task.md)."""


class ResetMotion(StrEnum):
    MOVEJ = "movej"
    """Resets move the arm to the start pose with the real ``movej``."""
    PLACE = "place"
    """Put it there at once (a simulated robot in simulated time; saves ~3 s per reset)."""


# --- the parts ------------------------------------------------------------------------


def _number(option: str, value: object, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SetupError(option, f"must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or (positive and number <= 0):
        raise SetupError(option, f"must be a positive number, got {value!r}")
    return number


def choice(option: str, value: object, vocabulary: type[StrEnum]) -> Any:
    """``value`` as a member of ``vocabulary``, or :class:`SetupError` naming the option
    and the allowed words."""
    try:
        return vocabulary(value)
    except ValueError:
        allowed = ", ".join(member.value for member in vocabulary)
        raise SetupError(option, f"must be one of {allowed}; got {value!r}") from None


def _spec(option: str, value: object, kind: type) -> Any:
    if not isinstance(value, kind):
        raise SetupError(
            option, f"must be a {kind.__name__} (parse text with {kind.__name__}.parse), "
            f"got {value!r}",
        )  # fmt: skip
    return value


def _set(instance: object, name: str, value: object) -> None:
    object.__setattr__(instance, name, value)


@dataclass(frozen=True)
class TaskSetup:
    """Which reaching task: UR5 Reacher 2D or 6D, its reward and episode length."""

    dims: int = 2
    """2 (shoulder lift and elbow) or 6 (all six joints)."""
    reward: Reward = Reward.LINEAR
    episode_s: float = 4.0
    """Episode length in agent time [s]: a whole number of action cycles."""

    def __post_init__(self) -> None:
        if isinstance(self.dims, bool) or self.dims not in DIMS:
            raise SetupError("dims", f"must be 2 or 6, got {self.dims!r}")
        _set(self, "dims", int(self.dims))
        _set(self, "reward", choice("reward", self.reward, Reward))
        _set(self, "episode_s", _number("episode_s", self.episode_s))


@dataclass(frozen=True)
class Timing:
    """The two clocks of a run: the agent's action cycle and the controller's cycle."""

    action_cycle_s: float = 0.04
    """The agent's time step [s] (the study's: 0.008, 0.04, 0.08, 0.16)."""
    controller_cycle_s: float | None = None
    """The controller's cycle [s]: 0.008 (CB3) or 0.002 (e-Series). Resolved from the
    simulated UR5's software version; for a robot at a host, None means the driver
    learns it from the stream."""
    step_alignment: StepAlignment = StepAlignment.FREE

    def __post_init__(self) -> None:
        _set(self, "action_cycle_s", _number("cycle_s", self.action_cycle_s))
        if self.controller_cycle_s is not None and (
            self.controller_cycle_s not in protocol.CONTROLLER_CYCLES_S
        ):
            raise SetupError(
                "controller_cycle_s",
                f"must be one of {protocol.CONTROLLER_CYCLES_S} s, got {self.controller_cycle_s!r}",
            )
        _set(self, "step_alignment", choice("step_alignment", self.step_alignment, StepAlignment))


@dataclass(frozen=True)
class ActionSetup:
    """The action space and the URScript command it is carried out with."""

    control: Control = Control.VELOCITY
    speedj_t_s: float = DEFAULT_SPEEDJ_T_S
    """``speedj``'s ``t`` [s]: 0.008 (the study authors', one cycle) or 0.016 (rides over
    a late repeat); docs/task.md."""

    def __post_init__(self) -> None:
        _set(self, "control", choice("control", self.control, Control))
        _set(self, "speedj_t_s", _number("speedj_t_s", self.speedj_t_s))


@dataclass(frozen=True)
class Delays:
    """The two delays of the study (docs/study.md), as parsed spec objects."""

    action_update: DelaySpec = field(default_factory=lambda: DelaySpec("none"))
    """Between the agent computing an action and the environment thread using it."""
    actuation: ActuationDelaySpec = field(default_factory=lambda: ActuationDelaySpec("none"))
    """In the sending of actuation commands (``sleep:…`` or the authors' ``queue:…``)."""

    def __post_init__(self) -> None:
        _spec("action_delay", self.action_update, DelaySpec)
        _spec("actuation_delay", self.actuation, ActuationDelaySpec)


@dataclass(frozen=True)
class RuntimeSetup:
    """How the RL process drives the robot, and on which clock."""

    kind: RuntimeKind = RuntimeKind.CONCURRENT
    actuation: Actuation | None = None
    """When the driver (or its simulated-time twin) sends: ``packet`` (on every packet,
    the motion command repeated), ``immediate`` (also as soon as a command is written)
    or ``once`` (each command once). None: ``once`` for the sequential runtime,
    ``packet`` for the concurrent one (resolved by :class:`Setup`)."""
    clock: Clock | None = None
    """None: simulated time for the simulated UR5, real time for a host (resolved by
    :class:`Setup`)."""
    reset_motion: ResetMotion = ResetMotion.MOVEJ
    max_observation_age_s: float | None = None
    """A step whose newest packet is older is *stale* and ends the episode. None: in real
    time 0.1 s with the wired link, 1 s with a link model (resolved by :class:`Setup`);
    no bound in simulated time."""
    realtime_priority: int | None = None
    """Real time: run the 8 ms path (the simulated UR5, the driver's threads, the
    environment thread, the agent's thread while it steps) with ``SCHED_FIFO`` at this
    priority (1-99) where the OS permits; None: the normal scheduler. It changes when
    threads run, never what they compute: simulated time ignores it
    (docs/task.md, "Real-time priority")."""

    def __post_init__(self) -> None:
        _set(self, "kind", choice("runtime", self.kind, RuntimeKind))
        if self.realtime_priority is not None and (
            problem := pacing.priority_problem(self.realtime_priority)
        ):
            raise SetupError("realtime_priority", problem)
        if self.actuation is not None:
            _set(self, "actuation", choice("actuation", self.actuation, Actuation))
        if self.clock is not None:
            _set(self, "clock", choice("clock", self.clock, Clock))
        _set(self, "reset_motion", choice("reset_motion", self.reset_motion, ResetMotion))
        if self.max_observation_age_s is not None:
            _number("max_observation_age_s", self.max_observation_age_s)


@dataclass(frozen=True)
class Ports:
    """A controller's TCP ports (a simulated UR5 in real time picks free ones itself)."""

    realtime: int = 30003
    dashboard: int = 29999
    rtde: int = 30004
    script: int = 30002
    """Where URScript goes with the RTDE transport (the secondary interface)."""

    def __post_init__(self) -> None:
        for name in ("realtime", "dashboard", "rtde", "script"):
            port = getattr(self, name)
            if isinstance(port, bool) or not isinstance(port, int) or not 0 < port <= 65535:
                raise SetupError(f"{name}_port", f"must be a TCP port in 1..65535, got {port!r}")


@dataclass(frozen=True)
class RobotSetup:
    """Which robot, where, and over which interface."""

    kind: Robot = Robot.SIM
    host: str = "127.0.0.1"
    transport: Transport = Transport.REALTIME
    ports: Ports = field(default_factory=Ports)
    software_version: str | None = None
    """The simulated UR5's controller software (None: 3.3, CB3; 5.x: e-Series timing)."""
    program_timing: ProgramTiming = field(default_factory=ProgramTiming)
    """The simulated controller's program timing (docs/simulated-ur5.md)."""

    def __post_init__(self) -> None:
        _set(self, "kind", choice("robot", self.kind, Robot))
        if not isinstance(self.host, str) or not self.host.strip():
            raise SetupError("host", f"must be an address, got {self.host!r}")
        _set(self, "transport", choice("transport", self.transport, Transport))
        _spec("program_timing", self.program_timing, ProgramTiming)
        if self.software_version is not None:
            try:
                protocol.layout_for_version(self.software_version)
            except (TypeError, ValueError) as error:
                raise SetupError("software_version", str(error)) from None


@dataclass(frozen=True)
class Latencies:
    """Simulated time: how long the driver's and the RL process's work takes, as delay
    models (docs/simulated-time.md). Real time takes what it takes."""

    packet_visible: DelaySpec = field(default_factory=lambda: DelaySpec("constant", 0.00015))
    """Driver receives a packet → the RL process sees it (shared-memory ring, wake-up)."""
    environment: DelaySpec = field(default_factory=lambda: DelaySpec("exponential", 0.000125))
    """Environment thread woken → its command written (boundary check, transform).
    Exponential, so that it races the actuator as in real time: a new command misses
    the packet it answers (and leaves on the next) in exp(−0.15/0.125) ≈ 30 % of cases."""
    actuator: DelaySpec = field(default_factory=lambda: DelaySpec("constant", 0.0003))
    """Driver receives a packet → the actuator's command on the wire."""
    command: DelaySpec = field(default_factory=lambda: DelaySpec("constant", 0.00029))
    """RL process writes a command → on the wire (``immediate``/``once`` actuation)."""
    agent: DelaySpec = field(default_factory=lambda: DelaySpec("measured", path="trpo-agent-step"))
    """A step returns → the agent's next step hands over its action (observation,
    wrappers, Stable-Baselines3's rollout loop, policy inference): drawn from the
    per-step times of real-time TRPO runs on the simulated UR5 (``reachlab measure
    agent-latency``; ``delays/recordings/index.json``)."""
    update: DelaySpec = field(default_factory=lambda: DelaySpec("measured", path="trpo-update"))
    """How long each learning update holds the agent between episodes (the arm held at
    the start pose), drawn from the same real-time runs."""
    unlock_s: float = 0.005
    """A protective-stop unlock asked → it reaches the controller (dashboard)."""

    NAMES = ("packet_visible", "environment", "actuator", "command", "agent", "update")

    def __post_init__(self) -> None:
        for name in self.NAMES:
            _spec(f"{name}_latency", getattr(self, name), DelaySpec)
        _number("unlock_latency_s", self.unlock_s, positive=False)
        if self.unlock_s < 0:
            raise SetupError("unlock_latency_s", f"must be >= 0 s, got {self.unlock_s!r}")


@dataclass(frozen=True)
class Setup:
    """One setup: task, timing, action space, delays, link, runtime, robot, and in
    simulated time the modelled latencies. Cross-checks run here; defaults that depend
    on other parts (the clock, the controller cycle, the observation-age bound) are
    resolved here, so a setup read back from a run folder is the one that ran."""

    task: TaskSetup = field(default_factory=TaskSetup)
    timing: Timing = field(default_factory=Timing)
    action: ActionSetup = field(default_factory=ActionSetup)
    delays: Delays = field(default_factory=Delays)
    link: LinkSpec = field(default_factory=lambda: LinkSpec("wired"))
    runtime: RuntimeSetup = field(default_factory=RuntimeSetup)
    robot: RobotSetup = field(default_factory=RobotSetup)
    latencies: Latencies = field(default_factory=Latencies)

    def __post_init__(self) -> None:
        for name, kind in (
            ("task", TaskSetup), ("timing", Timing), ("action", ActionSetup),
            ("delays", Delays), ("runtime", RuntimeSetup), ("robot", RobotSetup),
            ("latencies", Latencies),
        ):  # fmt: skip
            if not isinstance(getattr(self, name), kind):
                raise SetupError(name, f"must be a {kind.__name__}, got {getattr(self, name)!r}")
        _spec("link", self.link, LinkSpec)
        robot, runtime = self.robot, self.runtime
        simulated_robot = robot.kind is Robot.SIM
        clock = runtime.clock or (Clock.SIM if simulated_robot else Clock.REAL)
        if clock is Clock.SIM and not simulated_robot:
            raise SetupError(
                "clock", "'sim' needs the embedded simulated UR5 (robot='sim'); a robot at a "
                "host runs in real time",
            )  # fmt: skip
        real = clock is Clock.REAL
        wired = self.link.kind == "wired" and not self.link.latency_s
        age = runtime.max_observation_age_s
        if age is None and real:
            age = REAL_TIME_MAX_OBSERVATION_AGE_S if wired else LINK_MAX_OBSERVATION_AGE_S
        sequential = runtime.kind is RuntimeKind.SEQUENTIAL
        actuation = runtime.actuation or (Actuation.ONCE if sequential else Actuation.PACKET)
        if sequential and actuation is not Actuation.ONCE:
            raise SetupError(
                "actuation", f"the sequential runtime sends each command once: it needs "
                f"'once', got {actuation.value!r}",
            )  # fmt: skip
        if self.delays.actuation.queues and actuation is not Actuation.PACKET:
            raise SetupError(
                "actuation_delay", f"{str(self.delays.actuation)!r} queues commands per "
                f"packet; it needs actuation 'packet', got {actuation.value!r}",
            )  # fmt: skip
        if (clock, age, actuation) != (
            runtime.clock, runtime.max_observation_age_s, runtime.actuation
        ):
            _set(self, "runtime", dataclasses.replace(
                runtime, clock=clock, max_observation_age_s=age, actuation=actuation
            ))  # fmt: skip
        runtime = self.runtime
        self._check_timing(simulated_robot)
        if robot.transport is Transport.RTDE:
            if not real:
                raise SetupError(
                    "transport", "'rtde' is a real-time option (clock='real'): simulated time "
                    "models the real-time interface's packets",
                )  # fmt: skip
            if not wired:
                raise SetupError(
                    "link", f"{str(self.link)!r} is applied to the real-time interface; with "
                    "transport='rtde' use link='wired'",
                )  # fmt: skip
        if real and self.latencies != Latencies():
            raise SetupError(
                "agent_latency", "the latencies model the agent and the driver in simulated "
                "time; in real time they take what they take",
            )  # fmt: skip
        if not simulated_robot and robot.program_timing != ProgramTiming():
            raise SetupError(
                "program_timing", "configures the simulated UR5's controller; a real robot "
                "(robot='host') has its own",
            )  # fmt: skip
        if runtime.reset_motion is ResetMotion.PLACE and real:
            raise SetupError("reset_motion", "'place' needs simulated time (clock='sim')")
        if runtime.kind is RuntimeKind.SEQUENTIAL:
            if self.delays.action_update.kind != "none":
                raise SetupError(
                    "action_delay", "needs the concurrent runtime (the sequential runtime has "
                    "no environment thread)",
                )  # fmt: skip
            if self.delays.actuation.queues:
                raise SetupError(
                    "actuation_delay", f"{str(self.delays.actuation)!r} is the authors' "
                    "per-packet queue; it needs the concurrent runtime (the sequential "
                    "runtime sends each command once)",
                )  # fmt: skip
        try:
            self.reacher_config()
        except ValueError as error:
            option = _reacher_option(str(error))
            raise SetupError(option, str(error).replace(f"ReacherConfig.{option} ", "")) from None

    def _check_timing(self, simulated_robot: bool) -> None:
        timing, robot = self.timing, self.robot
        cycle = timing.controller_cycle_s
        if simulated_robot or robot.software_version is not None:
            version = robot.software_version or protocol.DEFAULT_SOFTWARE_VERSION
            derived = protocol.controller_cycle_s(version)
            if cycle is not None and cycle != derived:
                raise SetupError(
                    "controller_cycle_s",
                    f"software {version} runs at {derived} s, not {cycle} s",
                )
            cycle = derived
        if cycle != timing.controller_cycle_s:
            _set(self, "timing", dataclasses.replace(timing, controller_cycle_s=cycle))
        if timing.step_alignment is StepAlignment.PACKET and cycle is not None:
            packets = timing.action_cycle_s / cycle
            if abs(packets - round(packets)) > 1e-9 or round(packets) < 1:
                raise SetupError(
                    "step_alignment",
                    f"'packet' needs an action cycle that is a whole number of controller "
                    f"cycles ({cycle * 1e3:g} ms), got {timing.action_cycle_s * 1e3:g} ms",
                )

    # --- derived ------------------------------------------------------------------------

    @property
    def clock(self) -> Clock:
        """The resolved clock."""
        assert self.runtime.clock is not None
        return self.runtime.clock

    @property
    def simulated_time(self) -> bool:
        return self.runtime.clock is Clock.SIM

    @property
    def episode_steps(self) -> int:
        """Agent steps in one episode."""
        return max(1, round(self.task.episode_s / self.timing.action_cycle_s))

    def replace(self, **changes: Any) -> Setup:
        """This setup with some options changed (flat names, parsed as
        :meth:`from_options` parses them). What was resolved from other options is
        resolved again: the clock (when the robot changes), the controller's cycle, the
        actuation (unless set to another than the runtime's own), the observation-age
        bound (unless set to something else than its default); on the
        real clock the modelled latencies are dropped (there the work takes what it
        takes). A policy trained in simulated time evaluated in real time, say:
        ``setup.replace(clock="real")``."""
        options = self.to_options()
        if "robot" in changes and "clock" not in changes:
            options["clock"] = None
        options["controller_cycle_s"] = None
        derived = "once" if options["runtime"] == RuntimeKind.SEQUENTIAL else "packet"
        if options["actuation"] == derived:  # the runtime's own: derived again
            options["actuation"] = None
        if options["max_observation_age_s"] in (
            REAL_TIME_MAX_OBSERVATION_AGE_S, LINK_MAX_OBSERVATION_AGE_S
        ):
            options["max_observation_age_s"] = None
        options.update(changes)
        robot = choice("robot", options["robot"], Robot)
        clock = options["clock"] or (Clock.SIM if robot is Robot.SIM else Clock.REAL)
        if choice("clock", clock, Clock) is Clock.REAL:
            for name in (*(f"{n}_latency" for n in Latencies.NAMES), "unlock_latency_s"):
                if name not in changes:
                    del options[name]
        return Setup.from_options(**options)

    def reacher_config(self) -> ReacherConfig:
        """The task's own configuration (:class:`~reachlab.task.reacher.ReacherConfig`)."""
        return ReacherConfig(
            dims=self.task.dims, cycle_s=self.timing.action_cycle_s,
            control=self.action.control, reward=self.task.reward,
            episode_s=self.task.episode_s, speedj_t_s=self.action.speedj_t_s,
        )  # fmt: skip

    # --- the edges ----------------------------------------------------------------------

    @classmethod
    def from_options(cls, **options: Any) -> Setup:
        """A setup from the flat options (:data:`OPTIONS`): command-line options, a study
        file's setup table, the environment's keyword arguments. Text is parsed here
        (``action_delay="exponential:0.08"``); typed values (a ``DelaySpec``, an enum
        member) are taken as they are. Raises :class:`SetupError` naming the option."""
        unknown = sorted(set(options) - set(OPTIONS))
        if unknown:
            raise SetupError(
                unknown[0],
                f"not a setup option; the options are: {', '.join(OPTIONS)}",
            )
        parts: dict[str, dict[str, Any]] = {}
        for name, value in options.items():
            option = OPTIONS[name]
            if value is None and option.none_is_default:
                continue
            try:
                parsed = option.parse(value)
            except SetupError:
                raise
            except (TypeError, ValueError, KeyError) as error:
                raise SetupError(name, str(error)) from None
            *where, attribute = option.path
            parts.setdefault(".".join(where), {})[attribute] = parsed
        ports = Ports(**parts.pop("robot.ports", {}))
        robot = parts.pop("robot", {})
        robot = RobotSetup(ports=ports, **robot)
        top = parts.pop("", {})
        kinds = {"task": TaskSetup, "timing": Timing, "action": ActionSetup, "delays": Delays,
                 "runtime": RuntimeSetup, "latencies": Latencies}  # fmt: skip
        built = {key: kinds[key](**values) for key, values in parts.items()}
        return cls(robot=robot, **built, **top)

    def to_options(self) -> dict[str, Any]:
        """The flat options (every one), in the words users type: what
        :meth:`from_options` reads back to this setup."""
        return {name: option.show(_get(self, option.path)) for name, option in OPTIONS.items()}

    def to_dict(self) -> dict[str, Any]:
        """The nested form, for JSON (a run folder's ``config.json``): enums and spec
        objects as their text."""

        def plain(value: Any) -> Any:
            if isinstance(value, ProgramTiming):
                return dataclasses.asdict(value)
            if dataclasses.is_dataclass(value) and not isinstance(
                value, DelaySpec | ActuationDelaySpec | LinkSpec
            ):
                return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
            if isinstance(value, DelaySpec | ActuationDelaySpec | LinkSpec):
                return str(value)
            if isinstance(value, StrEnum):
                return value.value
            return value

        return plain(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Setup:
        """The setup :meth:`to_dict` wrote. Unknown or misplaced keys are refused,
        naming them by their path (``setup.task.colour``); a bad value names its option."""
        flat: dict[str, Any] = {}
        by_path = {option.path: name for name, option in OPTIONS.items()}

        def walk(table: Any, prefix: tuple[str, ...]) -> None:
            if not isinstance(table, Mapping):
                where = ".".join(("setup", *prefix))
                raise SetupError(where, f"must be a table, got {table!r}")
            for key, value in table.items():
                path = (*prefix, key)
                if path in by_path:
                    flat[by_path[path]] = value
                elif any(p[: len(path)] == path for p in by_path):
                    walk(value, path)
                else:
                    raise SetupError(".".join(("setup", *path)), "not a setup field")

        walk(data, ())
        return cls.from_options(**flat)


def _get(setup: Setup, path: tuple[str, ...]) -> Any:
    value: Any = setup
    for part in path:
        value = getattr(value, part)
    return value


def _reacher_option(message: str) -> str:
    """The option a :class:`ReacherConfig` error is about (it names its field)."""
    names = {"cycle_s": "cycle_s", "episode_s": "episode_s", "speedj_t_s": "speedj_t_s",
             "dims": "dims", "control": "control", "reward": "reward"}  # fmt: skip
    for field_name, option in names.items():
        if f"ReacherConfig.{field_name}" in message:
            return option
    return "task"


# --- the flat vocabulary ----------------------------------------------------------------


@dataclass(frozen=True)
class Option:
    """One flat option: where it lives in a :class:`Setup`, how text becomes its value
    and how its value is shown again."""

    path: tuple[str, ...]
    parse: Callable[[Any], Any] = lambda value: value
    show: Callable[[Any], Any] = lambda value: value
    none_is_default: bool = False
    """None given for this option means its default (``clock=None``: by the robot)."""


def _text_or(kind: type) -> Callable[[Any], Any]:
    def parse(value: Any) -> Any:
        if isinstance(value, kind):
            return value
        if isinstance(value, str):
            return kind.parse(value)  # type: ignore[attr-defined]
        raise TypeError(f"must be text such as {kind.FORMS}, got {value!r}")  # type: ignore[attr-defined]

    return parse


def _program_timing(value: Any) -> ProgramTiming:
    if isinstance(value, ProgramTiming):
        return value
    return ProgramTiming.from_dict(dict(value) if isinstance(value, Mapping) else value)


def _show_text(value: Any) -> Any:
    return None if value is None else str(value)


def _show_enum(value: Any) -> Any:
    return None if value is None else value.value


OPTIONS: dict[str, Option] = {
    "dims": Option(("task", "dims")),
    "reward": Option(("task", "reward"), show=_show_enum),
    "episode_s": Option(("task", "episode_s")),
    "cycle_s": Option(("timing", "action_cycle_s")),
    "controller_cycle_s": Option(("timing", "controller_cycle_s"), none_is_default=True),
    "step_alignment": Option(("timing", "step_alignment"), show=_show_enum),
    "control": Option(("action", "control"), show=_show_enum),
    "speedj_t_s": Option(("action", "speedj_t_s")),
    "action_delay": Option(("delays", "action_update"), _text_or(DelaySpec), _show_text),
    "actuation_delay": Option(("delays", "actuation"), _text_or(ActuationDelaySpec), _show_text),
    "link": Option(("link",), _text_or(LinkSpec), _show_text),
    "runtime": Option(("runtime", "kind"), show=_show_enum),
    "actuation": Option(("runtime", "actuation"), show=_show_enum, none_is_default=True),
    "clock": Option(("runtime", "clock"), show=_show_enum, none_is_default=True),
    "reset_motion": Option(("runtime", "reset_motion"), show=_show_enum),
    "max_observation_age_s": Option(("runtime", "max_observation_age_s"), none_is_default=True),
    "realtime_priority": Option(("runtime", "realtime_priority"), none_is_default=True),
    "robot": Option(("robot", "kind"), show=_show_enum),
    "host": Option(("robot", "host")),
    "transport": Option(("robot", "transport"), show=_show_enum),
    "realtime_port": Option(("robot", "ports", "realtime")),
    "dashboard_port": Option(("robot", "ports", "dashboard")),
    "rtde_port": Option(("robot", "ports", "rtde")),
    "script_port": Option(("robot", "ports", "script")),
    "software_version": Option(("robot", "software_version"), none_is_default=True),
    "program_timing": Option(("robot", "program_timing"), _program_timing, lambda t: t.overrides()),
    **{
        f"{name}_latency": Option(
            ("latencies", name), _text_or(DelaySpec), _show_text, none_is_default=True
        )
        for name in Latencies.NAMES
    },
    "unlock_latency_s": Option(("latencies", "unlock_s")),
}
"""The flat options, by name: the vocabulary of the command line, study files and the
environment's keyword arguments."""


__all__ = [
    "LINK_MAX_OBSERVATION_AGE_S",
    "OPTIONS",
    "REAL_TIME_MAX_OBSERVATION_AGE_S",
    "ActionSetup",
    "Clock",
    "Delays",
    "Latencies",
    "Option",
    "Ports",
    "ResetMotion",
    "Robot",
    "RobotSetup",
    "RuntimeKind",
    "RuntimeSetup",
    "Setup",
    "SetupError",
    "StepAlignment",
    "TaskSetup",
    "Timing",
    "choice",
]
