"""The ``reachlab`` command line: one entry point for every job."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import typer

from reachlab import __version__

app = typer.Typer(
    name="reachlab",
    help="Reinforcement-learning tasks on real and simulated UR5 robots.",
    no_args_is_help=True,
    add_completion=False,
)


# --- how every command refuses, and how it reports progress -----------------------------


def describe_error(error: BaseException, flags: dict[str, str] | None = None) -> str:
    """One sentence for a refusal: a setup option named by its command-line flag
    (``flags``: option name -> flag), a file error by its path and what to do."""
    from reachlab.setup import SetupError

    if isinstance(error, SetupError) and flags and error.option in flags:
        return f"{flags[error.option]}: {error.reason}"
    if isinstance(error, OSError) and error.filename is not None:
        path = error.filename
        if isinstance(error, FileNotFoundError):
            return f"{path} does not exist; check the path"
        if isinstance(error, FileExistsError):
            return f"{path} exists already; choose another path or remove it"
        if isinstance(error, NotADirectoryError):
            return f"{path}: a file stands where a folder is needed; choose another path"
        if isinstance(error, IsADirectoryError):
            return f"{path} is a folder, not a file"
        if isinstance(error, PermissionError):
            return f"{path}: permission denied; choose a path you can write to"
        return f"{path}: {error.strerror or error}"
    return str(error)


@contextlib.contextmanager
def refusals(
    command: str, *also: type[BaseException], flags: dict[str, str] | None = None
) -> Iterator[None]:
    """The one way a command refuses: bad input (``ValueError``), a file problem
    (``OSError``) or one of ``also`` becomes one line on stderr, ``reachlab COMMAND:
    what was wrong``, and exit code 2."""
    try:
        yield
    except (ValueError, OSError, *also) as error:
        typer.echo(f"reachlab {command}: {describe_error(error, flags)}", err=True)
        raise typer.Exit(code=2) from error


class Reporter:
    """Progress of a long job: a live bar on a terminal; piped or redirected, one plain
    line every ``every`` updates (and the last), so a log shows the job as it goes."""

    def __init__(self, console: Any, description: str, total: int, unit: str, every: int) -> None:
        self.console, self.description, self.total, self.unit = console, description, total, unit
        self.every = max(1, every)
        self.updates = 0
        self.bar: Any = None
        self.task: Any = None
        self.started = time.monotonic()

    def __enter__(self) -> Reporter:
        if self.console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )  # fmt: skip

            self.bar = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(bar_width=16),
                MofNCompleteColumn(), TextColumn(f"{self.unit} · {{task.fields[note]}}"),
                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                console=self.console,
            )  # fmt: skip
            self.bar.__enter__()
            self.task = self.bar.add_task(self.description, total=self.total, note="—")
        return self

    def update(self, done: int, note: str, total: int | None = None) -> None:
        self.updates += 1
        if total is not None:
            self.total = total
        if self.bar is not None:
            self.bar.update(self.task, completed=done, total=self.total, note=note)
        elif self.updates % self.every == 0 or done >= self.total:
            elapsed = time.monotonic() - self.started
            self.console.print(
                f"{self.description}: {done:,}/{self.total:,} {self.unit} · {note} · "
                f"{elapsed:.0f} s",
                markup=False, highlight=False,
            )  # fmt: skip

    def __exit__(self, *exc_info: object) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc_info)


def written(folder: Path, names: Sequence[str]) -> str:
    """``wrote FOLDER/a, b, c/``: the outputs that are there (a folder with a slash)."""
    present = [
        f"{name}/" if (folder / name).is_dir() else name
        for name in names
        if (folder / name).exists()
    ]
    return f"wrote {folder}/: {', '.join(present)}"


def _show_version(value: bool) -> None:
    if value:
        typer.echo(f"reachlab {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_show_version, is_eager=True, help="Show the version and exit."
    ),
) -> None:
    """Reinforcement-learning tasks on real and simulated UR5 robots."""


@app.command()
def sim(
    host: str = typer.Option("127.0.0.1", help="Address to listen on (all servers)."),
    arm: str = typer.Option(
        "ur5",
        help="Simulated arm: ur5 (CB3, 8 ms cycle; with 5.x software, e-Series "
        "timing) or ur5e (e-Series, 2 ms).",
    ),
    software_version: str = typer.Option(
        None,
        "--software-version",
        help="Controller software; picks the packet layout. Default 3.3 (ur5), 5.9 (ur5e).",
    ),
    primary_port: int = typer.Option(
        30001, help="Primary interface (state, robot messages, URScript)."
    ),
    secondary_port: int = typer.Option(30002, help="Secondary interface (state, URScript)."),
    realtime_port: int = typer.Option(
        30003, help="Real-time interface (a packet every cycle, URScript)."
    ),
    readonly_port: int = typer.Option(30013, help="Read-only copy of the real-time interface."),
    dashboard_port: int = typer.Option(29999, help="Dashboard server."),
    rtde_port: int = typer.Option(30004, help="RTDE interface (recipes, up to 125/500 Hz)."),
    compile_time: float = typer.Option(
        0.004,
        help="Start deadline: seconds from a program's arrival until it may start "
        "(program timing: docs/simulated-ur5.md).",
    ),
    end_deceleration: float = typer.Option(
        10.0, help="rad/s² the arm brakes at when a program ends with no successor."
    ),
    same_cycle: str = typer.Option(
        "newest", help="Programs due at one boundary: newest (only it runs) or queue."
    ),
    switch_transient: int = typer.Option(
        0, help="Cycles of braking between a running program and the one replacing it."
    ),
    starved_stop_speed: float = typer.Option(
        None,
        help="Protective stop when a program ends with no successor above this joint "
        "speed, rad/s (default: off).",
    ),
    seed: int = typer.Option(0, help="Seed of the simulated measurement noise."),
) -> None:
    """Run the simulated UR5 controller on its TCP ports until Ctrl-C."""
    import logging
    import signal
    import time

    from reachlab import pacing
    from reachlab.sim.controller import ControllerConfig
    from reachlab.sim.server import ServerConfig, SimulatedRobot
    from reachlab.sim.timing import ProgramTiming

    logging.basicConfig(
        level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    with refusals("sim"):
        timing = ProgramTiming(
            compile_time_s=compile_time,
            end_deceleration_rad_s2=end_deceleration,
            same_cycle=same_cycle,
            switch_transient_cycles=switch_transient,
            starved_stop_speed_rad_s=starved_stop_speed,
        )
        controller_config = ControllerConfig(
            arm=arm, software_version=software_version, timing=timing, seed=seed
        )
        server_config = ServerConfig(
            host=host,
            primary_port=primary_port,
            secondary_port=secondary_port,
            realtime_port=realtime_port,
            realtime_readonly_port=readonly_port,
            dashboard_port=dashboard_port,
            rtde_port=rtde_port,
        )
        robot = SimulatedRobot(controller_config, server_config)
        pacing.freeze_garbage()  # this process is the robot: keep collections short
        robot.start()
    controller = robot.controller
    typer.echo(
        f"simulated {controller.spec.name} (software {controller.software_version()}, "
        f"{controller.layout.size}-byte packets every {controller.cycle_s * 1000:g} ms)"
    )
    for service, port in robot.ports.items():
        typer.echo(f"  {service.value:24s} {host}:{port}")
    typer.echo("Ctrl-C to stop")
    # A service manager's SIGTERM stops the robot as cleanly as Ctrl-C does.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        robot.stop()
        stats = robot.stats
        typer.echo(
            f"stopped after {stats.cycles} cycles: {stats.packets_sent} packets sent, "
            f"{stats.scripts_received} scripts, {stats.script_errors} script errors, "
            f"{stats.late_cycles} late cycles"
        )


@app.command()
def probe(
    host: str = typer.Argument(..., help="Controller address (a real UR or `reachlab sim`)."),
    realtime_port: int = typer.Option(30003, help="Real-time port (30013: read-only copy)."),
    dashboard_port: int = typer.Option(29999, help="Dashboard port."),
    no_dashboard: bool = typer.Option(False, "--no-dashboard", help="Do not ask the dashboard."),
    duration: float = typer.Option(1.0, help="Seconds to listen."),
    timeout: float = typer.Option(3.0, help="Seconds to wait for a connection or a packet."),
    json_output: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Listen to a controller and report version, layout, modes, joints and packet rate.

    Never sends anything on the real-time port: probing cannot move a robot.
    """
    import json

    from rich.console import Console

    from reachlab.tools.probe import ProbeError
    from reachlab.tools.probe import probe as run_probe

    with refusals("probe", ProbeError):
        report = run_probe(
            host, realtime_port, None if no_dashboard else dashboard_port, duration, timeout
        )
    if json_output:
        typer.echo(json.dumps(report.as_dict(), indent=2))
    else:
        Console().print(report.to_table())


measure_app = typer.Typer(
    help="Measure a controller's streams, or how the two clocks agree.", no_args_is_help=True
)
app.add_typer(measure_app, name="measure")


@measure_app.command("interarrival")
def measure_interarrival(
    host: str = typer.Option(..., help="Controller address."),
    port: int = typer.Option(30003, help="Real-time port."),
    packets: int = typer.Option(10000, min=2, help="Packets to record."),
    out: Path = typer.Option(".", help="Directory for the CSV and the PNG."),
    label: str = typer.Option("wired", help="Series name (file names, box label)."),
    timeout: float = typer.Option(5.0, help="Seconds without a packet before giving up."),
    log_scale: bool = typer.Option(False, "--log/--linear", help="Log-scale y axis."),
    compare: list[Path] = typer.Option(
        [], "--compare", help="Earlier recordings (CSV) to draw beside this one."
    ),
) -> None:
    """Record packet inter-arrival times (never sends); write a CSV and a box plot PNG."""
    from rich.console import Console

    from reachlab.analysis.interarrival import (
        RealtimeStreamError,
        RecordingInterrupted,
        box_plot,
        describe,
        read_csv,
        record_interarrival,
        write_csv,
    )

    with refusals("measure interarrival", RealtimeStreamError):
        if out.exists() and not out.is_dir():
            raise ValueError(f"--out {out} is a file; give a folder for the recording")
        earlier = {path.stem.removeprefix("interarrival-"): read_csv(path) for path in compare}
        out.mkdir(parents=True, exist_ok=True)
        csv_path = out / f"interarrival-{label}.csv"
        png_path = out / f"interarrival-{label}.png"
        try:
            with Reporter(Console(), f"{host}:{port}", packets, "packets", every=1000) as bar:
                record = record_interarrival(
                    host, port, packets, timeout, progress=lambda n: bar.update(n, "recording")
                )
        except RecordingInterrupted as error:
            partial = out / f"interarrival-{label}-partial.csv"
            write_csv(error.record, partial)
            raise RealtimeStreamError(
                error.host, error.port, f"{error.reason}; the partial recording is in {partial}"
            ) from error
        write_csv(record, csv_path)
        series = {name: found.interarrival_ms for name, found in earlier.items()}
        series[label] = record.interarrival_ms
        box_plot(
            series, png_path,
            title=f"Packet inter-arrival, {host}:{port}", log_scale=log_scale,
        )  # fmt: skip
    typer.echo(describe(record))
    typer.echo(f"wrote {csv_path} and {png_path}")


TRAIN_FLAGS = {
    "dims": "--dims", "cycle_s": "--cycle", "control": "--control", "reward": "--reward",
    "runtime": "--runtime", "action_delay": "--action-delay",
    "actuation_delay": "--actuation-delay", "speedj_t_s": "--speedj-t",
    "program_timing": "--program-timing", "agent_latency": "--agent-latency",
    "update_latency": "--update-latency", "hidden": "--hidden",
    "step_alignment": "--step-alignment", "link": "--link", "clock": "--clock",
    "host": "--host", "robot": "--host", "transport": "--transport",
    "software_version": "--software-version", "learner": "--learner", "std": "--std",
    "seed": "--seed", "steps": "--steps", "minutes": "--minutes", "episode_s": "--episode",
    "batch_episodes": "--batch-episodes", "checkpoint_episodes": "--checkpoint-episodes",
    "collection": "--collection", "realtime_priority": "--realtime-priority",
}  # fmt: skip
"""The training options' flags by the setup's option names (errors name the flag)."""
_TRAIN_PARAMETERS = {
    "dims": "dims", "cycle": "cycle_s", "control": "control", "reward": "reward",
    "runtime": "runtime", "action_delay": "action_delay", "actuation_delay": "actuation_delay",
    "speedj_t": "speedj_t_s", "program_timing": "program_timing",
    "agent_latency": "agent_latency", "update_latency": "update_latency", "hidden": "hidden",
    "step_alignment": "step_alignment", "link": "link", "clock": "clock", "host": "host",
    "transport": "transport", "software_version": "software_version", "learner": "learner",
    "std": "std", "seed": "seed", "steps": "steps", "minutes": "steps",
    "episode": "episode_s", "batch_episodes": "batch_episodes",
    "checkpoint_episodes": "checkpoint_episodes", "collection": "collection",
    "realtime_priority": "realtime_priority",
}  # fmt: skip
"""Each setting parameter of ``reachlab train`` and the run option it sets."""


@app.command()
def train(
    ctx: typer.Context,
    dims: int = typer.Option(2, help="UR5 Reacher 2D or 6D."),
    cycle: float = typer.Option(
        0.04, help="Action cycle time in seconds, > 0 (the study's: 0.008, 0.04, 0.08, 0.16)."
    ),
    control: str = typer.Option("velocity", help="velocity, position or direct_position."),
    reward: str = typer.Option("linear", help="linear or precision."),
    runtime: str = typer.Option("concurrent", help="concurrent or sequential."),
    action_delay: str = typer.Option("none", help="Action-update delay, e.g. exponential:0.08."),
    actuation_delay: str = typer.Option(
        "none",
        help="Robot-actuation delay: sleep:exponential:0.002 (slept before each send) or "
        "queue:exponential:0.002 (the study authors' per-packet queue).",
    ),
    speedj_t: float = typer.Option(
        None,
        help="speedj's t in seconds, > 0 (default 0.008, the authors': one CB3 cycle; 0.016 "
        "rides over a late repeat).",
        show_default=False,
    ),
    program_timing: str = typer.Option(
        None,
        help="Simulated controller's program timing overrides, KEY=VALUE,... "
        "(e.g. compile_time_s=0.002,end_deceleration_rad_s2=5).",
    ),
    agent_latency: str = typer.Option(
        None, help="Simulated time: the agent's computation per step (default: measured)."
    ),
    update_latency: str = typer.Option(
        None, help="Simulated time: the pause of each learning update (default: measured)."
    ),
    hidden: str = typer.Option("64,64", help="Hidden layer sizes of the networks."),
    step_alignment: str = typer.Option(
        "free", help="free (steps at their deadlines) or packet (right after a packet)."
    ),
    link: str = typer.Option("wired", help="Link model: wired, wifi, trace:FILE."),
    clock: str = typer.Option(None, help="sim or real (default: sim for the simulated UR5)."),
    host: str = typer.Option(None, help="A real UR5's address (runs in real time)."),
    realtime_priority: int = typer.Option(
        None,
        help="Real time: SCHED_FIFO priority 1-99 for the 8 ms path (robot, driver, "
        "environment thread, the agent while it steps) where the OS permits.",
    ),
    transport: str = typer.Option(
        "realtime", help="Real time: state over the real-time interface or rtde."
    ),
    software_version: str = typer.Option(
        None, "--software-version", help="Simulated UR5's software (5.9: e-Series timing)."
    ),
    learner: str = typer.Option("trpo", help="trpo, ppo or sac."),
    std: str = typer.Option("network", help="Policy std: network (state-dependent) or parameter."),
    seed: int = typer.Option(0, min=0, help="Trial seed: networks, targets, exploration."),
    steps: int = typer.Option(
        150_000, min=1, help="Agent steps (on-policy learners: rounded up to whole batches)."
    ),
    minutes: float = typer.Option(None, help="Agent-experience minutes (instead of --steps)."),
    episode: float = typer.Option(
        4.0, help="Episode length in seconds: a whole number of action cycles."
    ),
    batch_episodes: int = typer.Option(20, min=1, help="Episodes per on-policy batch."),
    checkpoint_episodes: int = typer.Option(20, min=1, help="Episodes between checkpoints."),
    collection: str = typer.Option(
        "auto",
        help="On-policy batch: batched (one simulated arm per episode, side by side), "
        "sequential (one arm), auto (batched in simulated time).",
    ),
    out: Path = typer.Option(None, help="Run folder (default: runs/<learner>-<dims>d-seed<seed>)."),
    resume: bool = typer.Option(
        False, "--resume", help="Continue the run in --out, with its own settings."
    ),
    watch: bool = typer.Option(
        False, "--watch", help="Serve the live page beside the run (see `reachlab watch`)."
    ),
    watch_host: str = typer.Option("127.0.0.1", help="--watch: the page's address."),
    watch_port: int = typer.Option(5006, help="--watch: the page's port (0: any free one)."),
    trust: bool = typer.Option(
        False, "--trust", help="Load files that can run code (pickles; see docs/reliability.md)."
    ),
) -> None:
    """Train a learner on UR5 Reacher; write episodes, checkpoints, a summary and a curve."""
    from rich.console import Console

    from reachlab.agents.training import RUN_FILES, TrainConfig, finished_run
    from reachlab.agents.training import train as run_training
    from reachlab.driver.process import DriverError
    from reachlab.driver.timing import fresh_log_directory
    from reachlab.files import FolderInUse
    from reachlab.runtime.core import RobotUnavailable

    console = Console()
    with refusals("train", FolderInUse, DriverError, RobotUnavailable, flags=TRAIN_FLAGS):
        options = {
            "dims": dims, "cycle_s": cycle, "control": control, "reward": reward,
            "runtime": runtime, "action_delay": action_delay,
            "actuation_delay": actuation_delay, "link": link, "clock": clock,
            "step_alignment": step_alignment,
            "transport": transport, "software_version": software_version,
            "learner": learner, "std": std, "seed": seed, "episode_s": episode,
            "batch_episodes": batch_episodes, "checkpoint_episodes": checkpoint_episodes,
            "program_timing": _key_values(program_timing),
            "agent_latency": agent_latency, "update_latency": update_latency,
            "hidden": _layer_sizes(hidden), "collection": collection,
            "realtime_priority": realtime_priority,
        }  # fmt: skip
        if host is not None:
            options.update(robot="host", host=host)
        if speedj_t is not None:
            options["speedj_t_s"] = speedj_t
        config = (
            TrainConfig.from_minutes(minutes, **options)
            if minutes is not None
            else TrainConfig.from_options(steps=steps, **options)
        )
        if resume:
            if out is None:
                raise ValueError("--resume needs the run's --out folder")
            run_config = _resumable(out)
            given = [name for name in _TRAIN_PARAMETERS if _given(ctx, name)]
            _refuse_other_settings(out, config, run_config, given)
            finished = finished_run(out)
            if finished is not None:
                console.print(
                    f"{out} is finished ({finished}); nothing to resume. `reachlab evaluate "
                    f"{out}` runs its policy; a new --out starts another run.",
                    markup=False, highlight=False,
                )  # fmt: skip
                return
            config = run_config
        else:
            if out is None:
                out = fresh_log_directory(Path("runs"), f"{learner}-{dims}d-seed{seed}")
            _check_new_run_folder(out)
            asked = round(minutes * 60.0 / cycle) if minutes is not None else steps
            if config.budget.steps != asked:
                console.print(
                    f"{config.budget.steps:,} steps, not {asked:,}: {config.learner.name.upper()} "
                    f"learns from whole batches of {config.learner.batch_episodes} episodes "
                    f"({config.batch_steps:,} steps), so the run ends after whole batches.",
                    markup=False, highlight=False,
                )  # fmt: skip
        page = _watch_beside([out], watch_host, watch_port, out, console) if watch else None
        runtime_setup = config.setup.runtime
        if watch and runtime_setup.clock == "real" and runtime_setup.realtime_priority is None:
            console.print(
                "A page on this machine can delay a real-time run's steps by milliseconds "
                "(docs/watch.md); --realtime-priority 10 keeps the 8 ms path ahead of it.",
                markup=False, highlight=False,
            )  # fmt: skip
        description = f"{config.learner.name.upper()} {config.setup.task.dims}D"
        every = config.learner.batch_episodes
        try:
            with Reporter(console, description, config.budget.steps, "steps", every) as bar:

                def show(done: int, latest: float, average: float) -> None:
                    bar.update(done, f"return {latest:.1f} · average {average:.1f}")

                result = run_training(config, out, resume=resume, progress=show, trust=trust)
        except BaseException:
            if page is not None:
                page.stop()
            raise
    summary = result.summary
    console.print(
        f"{result.episodes} episodes, {result.steps} steps, {result.wall_s:.0f} s of wall time\n"
        f"average return: first 20 episodes {summary['first_20_average_return']:.2f}, "
        f"last 20 {summary['last_20_average_return']:.2f}; "
        f"final distance over the last 20: {summary['last_20_final_distance_cm']:.2f} cm\n"
        + written(out, RUN_FILES),
        markup=False, highlight=False,
    )  # fmt: skip
    if page is not None:
        _hold_page(page, console)


def _given(ctx: typer.Context, parameter: str) -> bool:
    """Whether the user typed ``parameter`` (not its default)."""
    source = ctx.get_parameter_source(parameter)
    return source is not None and source.name == "COMMANDLINE"


def _resumable(out: Path) -> Any:
    """The settings of the run in ``out``, or ValueError saying why it cannot resume."""
    from reachlab.agents.training import TrainConfig

    if not out.is_dir():
        raise ValueError(f"--resume: {out} is not a run folder (it does not exist)")
    path = out / "config.json"
    if not path.is_file():
        raise ValueError(f"--resume: {out} holds no training run (no config.json)")
    return TrainConfig.from_json(path.read_text())


def _refuse_other_settings(out: Path, asked: Any, run: Any, given: list[str]) -> None:
    """``--resume`` keeps the run's settings: any option given that differs is refused."""
    ours, theirs = asked.to_options(), run.to_options()
    differing = []
    for parameter in given:
        name = _TRAIN_PARAMETERS[parameter]
        names = ("robot", "host") if name == "host" else (name,)
        if any(ours[n] != theirs[n] for n in names):
            flag = "--" + parameter.replace("_", "-")
            differing.append(f"{flag} (the run has {theirs[name]!r}, given {ours[name]!r})")
    if differing:
        raise ValueError(
            f"--resume continues {out} with the settings it started with, and these differ: "
            f"{'; '.join(differing)}. Leave them out to resume, or start a new run with "
            "another --out"
        )


def _check_new_run_folder(out: Path) -> None:
    """A new run needs a folder that is free: not a file, not another run's."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; give a folder for the run")
    if (out / "config.json").exists():
        raise ValueError(
            f"--out {out} already holds a training run; continue it with --resume, or "
            "choose another --out"
        )


def _watch_beside(paths: list[Path], host: str, port: int, out: Path, console: Any) -> Any:
    """``--watch``: start ``reachlab watch`` in its own process and print its address."""
    from reachlab.watch.server import Beside, WatchError

    try:
        page = Beside(paths, host, port, log=out / "watch.log")
    except WatchError as error:
        raise ValueError(f"--watch: {error}") from None
    console.print(f"live page: {page.url}  (its output: {page.log})", markup=False)
    return page


def _hold_page(page: Any, console: Any) -> None:
    """After the job the page stays up, with the final figures, until Ctrl-C (or SIGTERM)."""
    import signal

    def stop(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    console.print(f"the live page stays at {page.url} until Ctrl-C", markup=False)
    try:
        page.process.wait()
    except KeyboardInterrupt:
        pass
    finally:
        page.stop()


def _key_values(text: str | None) -> dict[str, object]:
    """``KEY=VALUE,...`` as a dict of numbers (``none`` → None), strings otherwise."""
    if not text:
        return {}
    values: dict[str, object] = {}
    for item in text.split(","):
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"expected KEY=VALUE, got {item!r} in {text!r}")
        raw = raw.strip()
        value: object
        if raw.lower() == "none":
            value = None
        else:
            try:
                value = int(raw)
            except ValueError:
                try:
                    value = float(raw)
                except ValueError:
                    value = raw
        values[key.strip()] = value
    return values


def _layer_sizes(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError:
        raise ValueError(f"--hidden takes layer sizes such as 64,64; got {text!r}") from None


@app.command()
def evaluate(
    run: Path = typer.Argument(..., help="A training run's folder."),
    episodes: int = typer.Option(10, min=1, help="Episodes to run."),
    seed: int = typer.Option(None, help="Target seed (default: trial seed + 10000)."),
    stochastic: bool = typer.Option(False, "--stochastic", help="Sample actions."),
    trust: bool = typer.Option(
        False, "--trust", help="Load files that can run code (pickles; see docs/reliability.md)."
    ),
) -> None:
    """Run a trained policy deterministically; print mean final distance and return."""
    from reachlab.agents.training import evaluate as run_evaluation

    with refusals("evaluate"):
        result = run_evaluation(run, episodes, seed=seed, deterministic=not stochastic, trust=trust)
    typer.echo(result.report())


@app.command()
def experiment(
    name: str = typer.Argument(
        None, help="A built-in study (see --list) or a study file.", show_default=False
    ),
    trials: int = typer.Option(5, min=1, help="Trials per setup; trial i uses seed i."),
    clock: str = typer.Option(None, help="sim or real (default: sim for the simulated UR5)."),
    host: str = typer.Option(None, help="A real UR5's address (real time, one trial at a time)."),
    realtime_priority: int = typer.Option(
        None, help="Real time: SCHED_FIFO priority 1-99 for each trial's 8 ms path."
    ),
    backend: str = typer.Option("local", help="local (process pool) or ray."),
    workers: int = typer.Option(None, min=1, help="Trials at once (default: CPU count)."),
    address: str = typer.Option(None, help="Join this Ray cluster (with --backend ray)."),
    out: Path = typer.Option(None, help="Study folder (default: studies/<name>)."),
    minutes: float = typer.Option(None, help="Agent-experience minutes per trial (reduced)."),
    steps: int = typer.Option(
        None, min=1, help="Agent steps per trial (a tiny study; rounded up to whole batches)."
    ),
    batch_episodes: int = typer.Option(None, min=1, help="Episodes per batch (a tiny study)."),
    reuse: list[Path] = typer.Option(
        None,
        help="Copy finished trials of identical settings from this study folder "
        "instead of running them (simulated time; repeatable).",
    ),
    list_studies: bool = typer.Option(False, "--list", help="List the built-in studies."),
    watch: bool = typer.Option(
        False, "--watch", help="Serve the live page beside the study (see `reachlab watch`)."
    ),
    watch_host: str = typer.Option("127.0.0.1", help="--watch: the page's address."),
    watch_port: int = typer.Option(5006, help="--watch: the page's port (0: any free one)."),
    trust: bool = typer.Option(
        False, "--trust", help="Load files that can run code (pickles; see docs/reliability.md)."
    ),
) -> None:
    """Run a study: every setup for every trial; re-running resumes; then the figures."""
    from rich.console import Console

    from reachlab.experiments.results import FIGURE_FILES, make_figures
    from reachlab.experiments.runner import StudyPlan, TrialsFailed, run_study
    from reachlab.experiments.setups import built_in_studies, load_study
    from reachlab.files import FolderInUse

    console = Console()
    if list_studies:
        for study_name in built_in_studies():
            study = load_study(study_name)
            labels = "; ".join(s.label for s in study.setups)
            typer.echo(f"{study_name:22s} {study.description} [{labels}]")  # one line each
        return
    with refusals("experiment", FolderInUse):
        if name is None:
            raise ValueError(
                "name a study: one of the built-in studies (reachlab experiment --list) or "
                "a study file"
            )
        study = load_study(name)
        plan = StudyPlan(
            study, out or Path("studies") / study.name, trials=trials, clock=clock,
            host=host, realtime_priority=realtime_priority, minutes=minutes, steps=steps,
            batch_episodes=batch_episodes,
        )  # fmt: skip
        if plan.out_dir.exists() and not plan.out_dir.is_dir():
            raise ValueError(f"--out {plan.out_dir} is a file; give a folder for the study")
        page = (
            _watch_beside([plan.out_dir], watch_host, watch_port, plan.out_dir, console)
            if watch
            else None
        )
        try:
            with Reporter(console, study.name, 1, "steps", every=1) as bar:
                seen = [-1]

                def show(done: int, total: int, steps_done: int, steps_total: int) -> None:
                    # On a terminal the bar moves every second; in a log, a line a trial.
                    if console.is_terminal or done != seen[0]:
                        seen[0] = done
                        bar.update(steps_done, f"{done}/{total} trials", total=steps_total)

                outcome = run_study(
                    plan, backend=backend, workers=workers, address=address,
                    reuse=reuse or (), progress=show, trust=trust,
                )  # fmt: skip
            make_figures(plan.out_dir, study)
        except TrialsFailed as failed:
            # Not a refusal (exit 2): the study ran, and re-running it finishes it.
            if page is not None:
                page.stop()
            typer.echo(f"reachlab experiment: {failed}", err=True)
            raise typer.Exit(code=1) from failed
        except BaseException:
            if page is not None:
                page.stop()
            raise
    reused = f", {len(outcome.reused)} reused" if reuse else ""
    console.print(
        f"{len(outcome.ran)} trials run, {len(outcome.skipped)} already finished{reused}, "
        f"{outcome.wall_s / 60:.1f} min",
        markup=False, highlight=False,
    )  # fmt: skip
    console.print((plan.out_dir / "summary.md").read_text(), markup=False)
    console.print(
        written(plan.out_dir, ("study.json", *FIGURE_FILES))
        + f", and a folder per setup with its trials ({', '.join(s.slug for s in study.setups)})",
        markup=False, highlight=False,
    )  # fmt: skip
    if page is not None:
        _hold_page(page, console)


@app.command()
def watch(
    paths: list[Path] = typer.Argument(
        None, help="Runs, studies or folders of them (default: ./runs and ./studies)."
    ),
    host: str = typer.Option(
        "127.0.0.1", help="Address to serve on; beyond loopback the page needs a printed token."
    ),
    port: int = typer.Option(5006, help="Port (0: any free one)."),
    fps: float = typer.Option(4.0, help="Frames per second of the arm view."),
    token: str = typer.Option(
        None, help="Ask every request for this access token (beyond loopback: default a new one)."
    ),
    until_stdin_closes: bool = typer.Option(
        False, "--until-stdin-closes", hidden=True, help="Stop at the end of standard input."
    ),
) -> None:
    """Serve a live page of runs and studies: learning curves, timing, the arm, progress."""
    from reachlab.watch.server import WatchError, serve

    with refusals("watch", WatchError):
        serve(
            paths or [Path("runs"), Path("studies")], host, port, fps=fps, token=token,
            until_stdin_closes=until_stdin_closes,
        )  # fmt: skip


@app.command()
def plot(
    out: Path = typer.Argument(..., help="A study folder (from reachlab experiment)."),
) -> None:
    """Draw a study's figures and tables again from its finished trials."""
    import json

    from reachlab.experiments.results import FIGURE_FILES, make_figures
    from reachlab.experiments.setups import load_study

    with refusals("plot"):
        path = out / "study.json"
        if not path.is_file():
            raise ValueError(f"{out} holds no study (no study.json); give a study folder")
        try:
            described = json.loads(path.read_text())
            source = described["source"]
            study_name = described["study"]
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{path} is not a study's description ({error})") from None
        study = load_study(study_name if source.startswith("built-in") else source)
        make_figures(out, study)
    typer.echo(written(out, FIGURE_FILES))


@measure_app.command("xcorr")
def measure_xcorr(
    packets: int = typer.Option(5000, min=100, help="Packets per control."),
    seed: int = typer.Option(0, min=0, help="Seed of the random agent and the targets."),
    clock: str = typer.Option("sim", help="sim or real (the simulated UR5 over TCP)."),
    max_shift: int = typer.Option(20, min=1, help="Largest shift, in packets."),
    joint: int = typer.Option(1, help="Robot joint: 1 shoulder or 2 elbow."),
    out: Path = typer.Option(".", help="Directory for the CSVs and the PNG."),
) -> None:
    """A random agent at 8 ms, velocity and position control: cross-correlation of the
    actions with target acceleration, target torque and measured current (docs/study.md)."""
    from reachlab.analysis.xcorr import describe, measure

    with refusals("measure xcorr"):
        table = measure(
            out, packets=packets, seed=seed, clock=clock, max_shift=max_shift, joint=joint
        )
    typer.echo(describe(table))
    typer.echo(f"wrote {out}/xcorr.csv, xcorr-velocity.csv, xcorr-position.csv, xcorr.png")


@measure_app.command("agreement")
def measure_agreement(
    episodes: int = typer.Option(5, min=1, help="Episodes in each clock."),
    seed: int = typer.Option(0, min=0, help="Trial seed (targets, delays, links)."),
    policy: str = typer.Option("jacobian", help="jacobian (closed loop) or sine (open loop)."),
    dims: int = typer.Option(2, help="2 or 6 (UR5 Reacher 2D or 6D)."),
    cycle: float = typer.Option(0.04, help="Action cycle time in seconds."),
    control: str = typer.Option("velocity", help="velocity or position."),
    runtime: str = typer.Option("concurrent", help="concurrent or sequential."),
) -> None:
    """Run one deterministic policy with one seed in real and in simulated time on the
    simulated UR5; print how far apart fingertip paths, returns and latencies are."""
    from reachlab.analysis.agreement import compare

    with refusals("measure agreement"):
        agreement = compare(
            episodes, seed, policy, dims=dims, cycle_s=cycle, control=control, runtime=runtime
        )
    typer.echo(agreement.report())


@measure_app.command("sensitivity")
def measure_sensitivity(
    episodes: int = typer.Option(15, min=1, help="Episodes (4 s each) per cell."),
    seed: int = typer.Option(0, min=0, help="Seed of the random agent and the targets."),
    workers: int = typer.Option(None, min=1, help="Processes (default: CPU count)."),
    out: Path = typer.Option(Path("results/sensitivity"), help="Directory for CSV and table."),
) -> None:
    """The share of commanded joint speed the arm achieves under random 40 ms velocity
    actions, for each program-timing assumption, delay kind, link and speedj t."""
    import csv
    import os
    import time

    from reachlab.analysis.sensitivity import csv_rows, ideal_share, markdown_table, sensitivity
    from reachlab.files import write_atomically, write_text

    started = time.perf_counter()

    def show(done: int, total: int) -> None:
        if done % 16 == 0 or done == total:
            typer.echo(f"  {done}/{total} cells")

    results = sensitivity(seed, episodes, workers or os.cpu_count() or 1, show)
    table = markdown_table(results, ideal_share(seed, episodes))
    out.mkdir(parents=True, exist_ok=True)
    rows = csv_rows(results)

    def write_csv(file):  # type: ignore[no-untyped-def]
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    write_atomically(out / "sensitivity.csv", write_csv, binary=False)
    write_text(out / "sensitivity.md", table + "\n")
    typer.echo(table)
    typer.echo(
        f"{len(results)} cells of {episodes} episodes in {time.perf_counter() - started:.0f} s; "
        f"wrote {out}/sensitivity.csv, sensitivity.md"
    )


@measure_app.command("agent-latency")
def measure_agent_latency(
    episodes: int = typer.Option(100, min=1, help="Episodes of real-time training."),
    learner: str = typer.Option("trpo", help="trpo or ppo (on-policy learners)."),
    batch_episodes: int = typer.Option(20, min=1, help="Episodes per batch."),
    dims: int = typer.Option(2, help="2 or 6 (UR5 Reacher 2D or 6D)."),
    cycle: float = typer.Option(0.04, help="Action cycle time in seconds."),
    seed: int = typer.Option(0, min=0, help="Trial seed."),
    host: str = typer.Option(None, help="A real UR5's address (default: the simulated UR5)."),
    out: Path = typer.Option(Path("results/agent-latency"), help="Directory for the recording."),
) -> None:
    """Train in real time and record the agent's per-step computation and each learning
    update's duration: the recordings behind simulated time's agent model."""
    from reachlab.agents.latency import measure_agent_latency as measure

    with refusals("measure agent-latency"):
        if learner not in ("trpo", "ppo"):
            raise ValueError(
                f"--learner must be trpo or ppo, got {learner!r} (SAC updates within steps, "
                "in their slack)"
            )

    def show(done: int, total: int) -> None:
        if done % 10 == 0 or done == total:
            typer.echo(f"  {done}/{total} episodes")

    with refusals("measure agent-latency", RuntimeError):
        recording = measure(
            episodes=episodes, learner=learner, batch_episodes=batch_episodes, dims=dims,
            cycle_s=cycle, seed=seed, host=host, progress=show,
        )  # fmt: skip
    directory = recording.write(out)
    for name, figures in recording.percentiles().items():
        typer.echo(
            f"{name}: {figures['count']:.0f} values, p50 {figures['p50_ms']:.3f} ms, "
            f"p95 {figures['p95_ms']:.3f} ms, p99 {figures['p99_ms']:.3f} ms, "
            f"max {figures['max_ms']:.3f} ms"
        )
    typer.echo(f"wrote {directory}/agent-step.csv, update.csv, recording.json")


@app.command()
def render(
    run: Path = typer.Argument(..., help="A training run's folder."),
    out: Path = typer.Option(None, help="GIF or MP4 file (default: RUN/policy.gif)."),
    episodes: int = typer.Option(2, min=1, help="Episodes to film."),
    seed: int = typer.Option(None, help="Target seed (default: trial seed + 10000)."),
    width: int = typer.Option(480, min=16, help="Frame width in pixels."),
    height: int = typer.Option(360, min=16, help="Frame height in pixels."),
    fps: float = typer.Option(25.0, help="Frames per second of robot time."),
    stochastic: bool = typer.Option(False, "--stochastic", help="Sample actions."),
    backend: str = typer.Option(None, help="MuJoCo GL backend: egl, osmesa or glfw."),
    trust: bool = typer.Option(
        False, "--trust", help="Load files that can run code (pickles; see docs/reliability.md)."
    ),
) -> None:
    """Film a trained policy reaching as a GIF or MP4: the environment's rgb_array
    rendering (Gymnasium's MuJoCo renderer), in simulated time on fresh targets."""
    from reachlab.agents.film import film_policy
    from reachlab.sim.view import RenderUnavailable, choose_backend

    with refusals("render", RenderUnavailable):
        if backend is not None:
            choose_backend(backend)
        path, frames, rate = film_policy(
            run, out or run / "policy.gif", episodes=episodes, seed=seed, width=width,
            height=height, fps=fps, deterministic=not stochastic, trust=trust,
        )  # fmt: skip
    typer.echo(f"wrote {path} ({frames} frames at {rate:g} fps)")


@app.command("link")
def link(
    to: str = typer.Option(..., "--to", help="HOST:PORT of the controller (…:30003)."),
    listen: str = typer.Option("127.0.0.1:40003", help="HOST:PORT to listen on."),
    model: str = typer.Option("wifi", help="wired[:LATENCY_S], wifi[:KEY=VALUE,...], trace:FILE."),
    seed: int = typer.Option(0, min=0, help="Seeds the link models of each connection."),
    framing: str = typer.Option("auto", help="auto (per packet on a real-time stream) or chunk."),
    stats_every: float = typer.Option(10.0, min=0.0, help="Print statistics every N s (0: never)."),
) -> None:
    """A TCP proxy that applies a link model in both directions (put it between the
    driver and a controller: point the driver at --listen)."""
    import logging
    import time

    from reachlab.runtime.proxy import LinkProxy, describe_stats, parse_endpoint

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    with refusals("link"):
        listen_host, listen_port = parse_endpoint(listen)
        target_host, target_port = parse_endpoint(to)
        proxy = LinkProxy(
            listen_host, listen_port, target_host, target_port, model, seed, framing=framing
        )
        proxy.start()
    typer.echo(f"{proxy.model_description}: {listen_host}:{proxy.port} -> {to} (Ctrl-C stops)")
    try:
        while True:
            time.sleep(stats_every if stats_every > 0 else 3600)
            for stats in proxy.stats():
                if stats_every > 0 and stats.open:
                    typer.echo(describe_stats(stats))
    except KeyboardInterrupt:
        pass
    finally:
        proxy.stop()
        for stats in proxy.stats():
            typer.echo(describe_stats(stats))


@app.command()
def selfcheck() -> None:
    """Exercise the UR protocol layer end to end and print what it measured."""
    from reachlab.selfcheck import run_selfcheck

    raise typer.Exit(code=run_selfcheck())
