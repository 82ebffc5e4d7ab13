"""Run the simulated UR5 in its own process, as an embedded robot for environments and tools.

The simulated controller must not share a process (and a GIL) with the RL process
it serves: its 8 ms cycle would then compete with the agent for the interpreter, a
coupling no real robot has. :class:`SimulatorProcess` spawns it on free ports of
127.0.0.1 and reports them; it stops when asked and when its parent dies.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from dataclasses import dataclass

from reachlab import pacing
from reachlab.lifetime import StopLine, stop_requested
from reachlab.sim.controller import ControllerConfig
from reachlab.sim.server import ServerConfig, Service, SimulatedRobot


@dataclass(frozen=True)
class SimulatorPorts:
    host: str
    primary: int
    secondary: int
    realtime: int
    realtime_readonly: int
    dashboard: int
    rtde: int


class SimulatorProcess:
    """A :class:`SimulatedRobot` in a child process (context manager)."""

    def __init__(
        self,
        controller_config: ControllerConfig | None = None,
        server_config: ServerConfig | None = None,
        realtime_priority: int | None = None,
    ) -> None:
        """``realtime_priority``: run the robot's threads with ``SCHED_FIFO`` at this
        priority where the OS permits (a refusal is printed once; it runs on without)."""
        self.controller_config = controller_config or ControllerConfig()
        self.realtime_priority = realtime_priority
        self.server_config = server_config or ServerConfig.on_free_ports()
        self._process: multiprocessing.process.BaseProcess | None = None
        self._stop: StopLine | None = None
        self.ports: SimulatorPorts | None = None

    def __enter__(self) -> SimulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def start(self, timeout_s: float = 20.0) -> SimulatorPorts:
        context = multiprocessing.get_context("spawn")
        receiver, sender = context.Pipe(duplex=False)
        self._stop = StopLine(context)
        self._process = context.Process(
            target=_serve,
            args=(
                self.controller_config, self.server_config, sender, self._stop.child_end,
                os.getpid(), self.realtime_priority,
            ),
            name="reachlab-sim",
            daemon=True,
        )  # fmt: skip
        self._process.start()
        self._stop.started()
        sender.close()
        if not receiver.poll(timeout_s):
            self.stop()
            raise RuntimeError(f"the simulated UR5 did not start within {timeout_s} s")
        message = receiver.recv()
        if isinstance(message, str):
            self.stop()
            raise RuntimeError(f"the simulated UR5 could not start: {message}")
        self.ports = message
        return message

    def stop(self) -> None:
        if self._process is not None:
            assert self._stop is not None
            self._stop.stop()  # never blocks, even if the process was killed
            self._process.join(5.0)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(1.0)
            self._process = None


def _serve(
    controller_config: ControllerConfig,
    server_config: ServerConfig,
    sender: object,
    stop: object,
    parent_pid: int,
    realtime_priority: int | None = None,
) -> None:
    try:
        robot = SimulatedRobot(controller_config, server_config)
        pacing.freeze_garbage()  # this process is the robot: keep collections short
        if realtime_priority is not None:
            # Before the robot's threads start, so that they inherit it: the whole process
            # is the robot.
            refused = pacing.realtime_process(realtime_priority)
            if refused:
                print(f"reachlab-sim: {refused}; running on the normal scheduler", file=sys.stderr)
        robot.start()
    except (OSError, ValueError) as error:
        sender.send(str(error))  # type: ignore[attr-defined]
        return
    ports = robot.ports
    sender.send(  # type: ignore[attr-defined]
        SimulatorPorts(
            server_config.host,
            ports[Service.PRIMARY],
            ports[Service.SECONDARY],
            ports[Service.REALTIME],
            ports[Service.REALTIME_READONLY],
            ports[Service.DASHBOARD],
            ports[Service.RTDE],
        )
    )
    try:
        while not stop_requested(stop, 0.2):  # type: ignore[arg-type]
            if os.getppid() != parent_pid:
                break  # the process that wanted a robot is gone
    finally:
        robot.stop()


__all__ = ["SimulatorPorts", "SimulatorProcess"]
