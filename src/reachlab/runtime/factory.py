"""The one place a runtime is wired from a :class:`~reachlab.setup.Setup`, on either clock.

:class:`RuntimeFactory` turns a setup into what a runtime runs on: the task and its
action transform, and the robot side. In simulated time that is a
:class:`~reachlab.runtime.simtime.SimulatedPort` (the controller model, the link and
latency models, the simulated driver) built afresh for every runtime. In real time
the factory owns, for its whole life, the processes and sockets a run needs: the
simulated UR5's process (``robot="sim"``), the link proxy between the driver and the
controller's real-time port (a link model other than the plain wire), and the robot
driver process, started on the ports the others report. :meth:`RuntimeFactory.runtime`
then builds a concurrent or sequential runtime over them for one trial seed;
:meth:`RuntimeFactory.close` stops everything, in reverse order.

The setup arrives parsed: spec objects and enums go on to the configurations of the
pieces (:class:`~reachlab.runtime.core.RuntimeConfig`,
:class:`~reachlab.runtime.simtime.SimTimeConfig`,
:class:`~reachlab.driver.process.DriverConfig`) as they are.
"""

from __future__ import annotations

from typing import Any

from reachlab import pacing
from reachlab.driver.modes import Actuation
from reachlab.runtime.core import ConcurrentRuntime, Runtime, RuntimeConfig, SequentialRuntime
from reachlab.setup import Clock, Robot, RuntimeKind, Setup
from reachlab.sim.controller import ControllerConfig
from reachlab.task.actions import make_action_transform
from reachlab.task.reacher import ReacherTask

WATCHDOG_FLOOR_S = 0.5
"""The driver's watchdog stops a motion command at least this old; the runtime holds
the arm itself, so the watchdog is the last resort (and at least three action cycles)."""


class RuntimeFactory:
    """Task, transform and robot side of one setup; runtimes for any trial seed on them.

    In real time the constructor starts the simulated UR5 (if the robot is ``sim``),
    the link proxy (if the link is not the plain wire) and the driver, and
    :meth:`close` stops them; if starting fails part-way, what was started is stopped.
    ``timing_log_dir``: where the driver (or its simulated-time twin) writes its
    timing log. ``seed`` seeds what lives as long as the factory (the simulated UR5's
    noise and the link proxy in real time)."""

    def __init__(self, setup: Setup, *, seed: int = 0, timing_log_dir: str | None = None) -> None:
        self.setup = setup
        self.task = ReacherTask(setup.reacher_config())
        self.transform = make_action_transform(self.task)
        self.timing_log_dir = timing_log_dir
        self.simulator: Any = None
        """The simulated UR5's process in real time (None otherwise)."""
        self.link_proxy: Any = None
        """The link proxy in real time with a link model (None otherwise)."""
        self.driver: Any = None
        """The real-time robot driver (None in simulated time)."""
        if setup.clock is Clock.REAL:
            try:
                self._connect(seed)
            except BaseException:
                self.close()
                raise

    @property
    def watchdog_timeout_s(self) -> float:
        return max(WATCHDOG_FLOOR_S, 3 * self.setup.timing.action_cycle_s)

    def controller_config(self, seed: int) -> ControllerConfig:
        robot = self.setup.robot
        return ControllerConfig(
            software_version=robot.software_version, timing=robot.program_timing, seed=seed
        )

    def runtime_config(self, seed: int) -> RuntimeConfig:
        setup = self.setup
        return RuntimeConfig(
            action_cycle_s=setup.timing.action_cycle_s,
            action_delay=setup.delays.action_update, seed=seed,
            reset_motion=setup.runtime.reset_motion,
            max_observation_age_s=setup.runtime.max_observation_age_s,
            step_alignment=setup.timing.step_alignment,
        )  # fmt: skip

    @property
    def actuation(self) -> Actuation:
        """When the driver sends (the setup's: by default once for the sequential
        runtime, on packets for the concurrent one)."""
        actuation = self.setup.runtime.actuation
        assert actuation is not None  # resolved by the Setup
        return actuation

    # --- runtimes ---------------------------------------------------------------------

    def runtime(self, seed: int) -> Runtime:
        """A fresh runtime of this setup for trial ``seed`` (its targets, its delay and
        link streams); in real time on the robot side this factory holds."""
        if self.setup.clock is Clock.SIM:
            port = self._simulated_port(seed)
        else:
            from reachlab.runtime.realtime import DriverPort

            if self.driver is None:
                raise RuntimeError("the runtime factory is closed")
            port = DriverPort(self.driver, self.setup.runtime.realtime_priority)
        concurrent = self.setup.runtime.kind is RuntimeKind.CONCURRENT
        cls = ConcurrentRuntime if concurrent else SequentialRuntime
        return cls(port, self.task, self.transform, self.runtime_config(seed))

    def _simulated_port(self, seed: int) -> Any:
        from reachlab.runtime.simtime import SimTimeConfig, SimulatedPort

        setup = self.setup
        config = SimTimeConfig(
            link=setup.link, actuation=self.actuation, actuation_delay=setup.delays.actuation,
            seed=seed, latencies=setup.latencies, watchdog_timeout_s=self.watchdog_timeout_s,
            timing_log_dir=self.timing_log_dir,
        )  # fmt: skip
        return SimulatedPort(self.controller_config(seed), config)

    # --- the real-time robot side -----------------------------------------------------

    def _connect(self, seed: int) -> None:
        from reachlab.driver.process import DriverConfig, RobotDriver

        setup = self.setup
        robot = setup.robot
        host, ports = robot.host, robot.ports
        realtime, dashboard = ports.realtime, ports.dashboard
        rtde, script = ports.rtde, ports.script
        if robot.kind is Robot.SIM:
            from reachlab.sim.launcher import SimulatorProcess

            self.simulator = SimulatorProcess(
                self.controller_config(seed), realtime_priority=setup.runtime.realtime_priority
            )
            started = self.simulator.start()
            host, realtime, dashboard = started.host, started.realtime, started.dashboard
            rtde, script = started.rtde, started.secondary
        link = setup.link
        if link.kind != "wired" or link.latency_s:
            # In real time the link model is a TCP proxy between the driver and the
            # controller's real-time port (the dashboard goes direct).
            from reachlab.runtime.proxy import LinkProxy

            self.link_proxy = LinkProxy("127.0.0.1", 0, host, realtime, link, seed)
            self.link_proxy.start()
            host, realtime = "127.0.0.1", self.link_proxy.port
        self.driver = RobotDriver(
            DriverConfig(
                host=host, realtime_port=realtime, dashboard_port=dashboard,
                transport=robot.transport, rtde_port=rtde, script_port=script,
                actuation=self.actuation, actuation_delay=setup.delays.actuation, seed=seed,
                timing_log_dir=self.timing_log_dir,
                controller_cycle_s=setup.timing.controller_cycle_s,
                watchdog_timeout_s=self.watchdog_timeout_s,
                realtime_priority=setup.runtime.realtime_priority,
            )
        )  # fmt: skip
        self.driver.start()
        # Real time: a full collection of everything imported so far would hold the
        # interpreter for milliseconds in the middle of a step (docs/task.md).
        pacing.freeze_garbage()

    def close(self) -> None:
        """Stop the driver, the link proxy and the simulated UR5 (whichever run)."""
        if self.driver is not None:
            self.driver.close()
            self.driver = None
        if self.link_proxy is not None:
            self.link_proxy.stop()
            self.link_proxy = None
        if self.simulator is not None:
            self.simulator.stop()
            self.simulator = None

    def __getstate__(self) -> dict[str, Any]:
        """A snapshot (simulated time) holds the setup, task and transform only."""
        if self.driver is not None:
            raise RuntimeError("a real-time runtime factory cannot be snapshot")
        return dict(self.__dict__)


__all__ = ["WATCHDOG_FLOOR_S", "RuntimeFactory"]
