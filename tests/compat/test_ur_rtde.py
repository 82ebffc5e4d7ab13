"""ur_rtde (PyPI), the RTDE client library users run against real robots, on the simulated UR5.

``RTDEReceiveInterface`` takes no port: it always connects to 30004. So the simulated
UR5 listens on 30004 of a loopback address of its own (127.0.0.x; Linux routes all of
127.0.0.0/8 to the loopback), which leaves 127.0.0.1:30004 to any simulator already
running. It runs in its own process: ur_rtde's constructor holds the GIL while it
waits for the handshake.
"""

from __future__ import annotations

import random
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from reachlab.sim.controller import ControllerConfig
from reachlab.sim.launcher import SimulatorPorts, SimulatorProcess
from reachlab.sim.server import ServerConfig

rtde_receive = pytest.importorskip("rtde_receive", reason="ur_rtde is not installed")

pytestmark = pytest.mark.realtime

START_Q = (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)


def start_on_own_loopback(config: ControllerConfig) -> tuple[SimulatorProcess, SimulatorPorts]:
    for _ in range(20):
        host = f"127.0.{random.randint(1, 254)}.{random.randint(2, 254)}"
        simulator = SimulatorProcess(config, ServerConfig.on_free_ports(host=host, rtde_port=30004))
        try:
            return simulator, simulator.start()
        except RuntimeError:  # 30004 taken on that address: try another
            continue
    # Only something listening on 30004 of every address (0.0.0.0) does this.
    pytest.skip("port 30004 is taken on every loopback address tried (a server on 0.0.0.0?)")


@pytest.fixture(params=["3.3", "5.9"], ids=["CB3-3.3", "e-Series-5.9"])
def simulator(request: pytest.FixtureRequest) -> Iterator[tuple[SimulatorPorts, str]]:
    version = request.param
    arm = "ur5" if version.startswith("3") else "ur5e"
    process, ports = start_on_own_loopback(ControllerConfig(arm=arm, software_version=version))
    try:
        yield ports, version
    finally:
        process.stop()


def test_the_receive_interface_streams_the_simulated_robots_state(
    simulator: tuple[SimulatorPorts, str],
) -> None:
    ports, _ = simulator
    receiver = rtde_receive.RTDEReceiveInterface(ports.host)  # its default recipe
    try:
        assert receiver.isConnected()
        time.sleep(0.3)
        assert np.allclose(receiver.getActualQ(), START_Q, atol=1e-6)
        assert np.allclose(receiver.getActualQd(), 0.0, atol=1e-6)
        assert np.allclose(receiver.getTargetQ(), START_Q, atol=1e-12)
        assert receiver.getRobotMode() == 7 and receiver.getSafetyMode() == 1
        assert receiver.getRuntimeState() == 1 and not receiver.isProtectiveStopped()
        assert list(receiver.getJointMode()) == [253] * 6
        # The stream runs at the controller's rate: 125 Hz on CB3, 500 Hz on e-Series.
        t0 = receiver.getTimestamp()
        time.sleep(1.0)
        elapsed = receiver.getTimestamp() - t0
        assert 0.8 < elapsed < 1.5
        # Motion commanded on the real-time interface shows in the RTDE stream.
        with socket.create_connection((ports.host, ports.realtime), timeout=2) as script:
            script.sendall(b"speedj([0,0,0.2,0,0,0],1.0,1.0)\n")
            time.sleep(0.6)
            assert receiver.getActualQd()[2] == pytest.approx(0.2, abs=1e-3)
            assert receiver.getTargetQd()[2] == pytest.approx(0.2, abs=1e-9)
            assert receiver.getRuntimeState() == 2  # a program is playing
            q = receiver.getActualQ()
            assert q[2] > START_Q[2] + 0.05
            assert abs(receiver.getTargetQ()[2] - q[2]) < 0.01
    finally:
        receiver.disconnect()


def test_a_chosen_recipe_at_a_chosen_frequency(simulator: tuple[SimulatorPorts, str]) -> None:
    ports, _ = simulator
    names = ["timestamp", "actual_q", "actual_qd", "target_q", "robot_mode", "safety_mode"]
    receiver = rtde_receive.RTDEReceiveInterface(ports.host, 25.0, names)
    try:
        time.sleep(0.3)
        assert np.allclose(receiver.getActualQ(), START_Q, atol=1e-6)
        assert receiver.getSafetyMode() == 1
        t0 = receiver.getTimestamp()
        time.sleep(0.5)
        elapsed = receiver.getTimestamp() - t0
        # 25 Hz divides both cycles (every 5th CB3, every 20th e-Series cycle).
        assert elapsed > 0.3 and round(elapsed / 0.04) * 0.04 == pytest.approx(elapsed, abs=1e-9)
    finally:
        receiver.disconnect()
