"""The driver process against the simulated UR5 (and a chunk-splitting server) on 127.0.0.1.

Wall-clock tests: a few seconds each, bounds generous for a shared 2-core machine.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from reachlab.delays.actuation import ActuationDelaySpec
from reachlab.driver.buffers import LinkState
from reachlab.driver.modes import PacketFlag
from reachlab.driver.process import DriverConfig, DriverError, RobotDriver
from reachlab.driver.timing import load_timing_log
from reachlab.sim.controller import ControllerConfig
from reachlab.sim.server import ServerConfig, Service, SimulatedRobot
from reachlab.ur import protocol, urscript

pytestmark = pytest.mark.realtime

LAYOUT = protocol.layout_for_version("3.3")


def free_ports(**fixed: int) -> ServerConfig:
    return ServerConfig.on_free_ports(**fixed)


def driver_config(robot: SimulatedRobot, **options: object) -> DriverConfig:
    return DriverConfig(
        realtime_port=robot.ports[Service.REALTIME],
        dashboard_port=robot.ports[Service.DASHBOARD],
        **options,  # type: ignore[arg-type]
    )


def unused_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_until(condition, timeout_s: float, period_s: float = 0.02) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(period_s)
    return condition()


@pytest.fixture
def robot() -> Iterator[SimulatedRobot]:
    with SimulatedRobot(ControllerConfig(), free_ports()) as running:
        yield running


def test_ten_seconds_of_streaming_with_speedj_and_the_watchdog(
    robot: SimulatedRobot, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    config = driver_config(robot, timing_log_dir=str(tmp_path), watchdog_timeout_s=0.5)
    qd = np.array([0.0, 0.15, -0.2, 0.1, 0.0, 0.0])
    seqs: list[int] = []
    times: list[float] = []
    last_write_ns = 0
    with RobotDriver(config) as driver:
        started = time.monotonic()
        last_seen = 0
        while time.monotonic() - started < 10.0:
            record = driver.wait_packet(1.0)
            assert record is not None, "the stream stalled"
            for packet in driver.packets_since(last_seen):  # every packet, none skipped
                seqs.append(packet.seq)
                times.append(packet.controller_time_s)
                last_seen = packet.seq
            # An agent at a 40 ms action cycle for the first 3 s, then silence.
            if time.monotonic() - started < 3.0 and len(seqs) % 5 == 0:
                driver.send(urscript.SpeedJ(qd, a=1.4, t=0.008))
                last_write_ns = time.monotonic_ns()
            if 2.5 < time.monotonic() - started < 2.6:
                moving = robot.controller.qd_actual.copy()
        status = driver.status()
    log = load_timing_log(next(tmp_path.iterdir()))
    # Every packet reached this process, in order, with no gap in controller time.
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(seqs) >= 1100  # ~1250 in 10 s
    np.testing.assert_allclose(np.diff(times), 0.008, atol=1e-9)
    assert status.packets_dropped == 0
    # speedj moved the arm as commanded ...
    np.testing.assert_allclose(moving, qd, atol=0.01)
    # ... and the watchdog stopped it within its timeout + one cycle of the last write.
    watchdog = log.sends[log.sends["trigger"] == 2]
    assert len(watchdog) == 1 and status.watchdog_stops == 1
    late_by_s = (int(watchdog["sent_ns"][0]) - last_write_ns) / 1e9 - config.watchdog_timeout_s
    assert -0.005 < late_by_s < 0.008 + 0.010  # one cycle, plus scheduling slack
    assert np.allclose(robot.controller.qd_actual, 0.0, atol=1e-3)
    assert len(log.packets) >= len(seqs)


def test_reconnects_when_the_controller_restarts() -> None:
    port, dashboard_port = unused_port(), unused_port()
    servers = free_ports(realtime_port=port, dashboard_port=dashboard_port)
    first = SimulatedRobot(ControllerConfig(), servers)
    first.start()
    config = DriverConfig(realtime_port=port, dashboard_port=dashboard_port, reconnect_max_s=0.2)
    with RobotDriver(config) as driver:
        assert driver.wait_packet(2.0) is not None
        first.stop()  # the controller goes away mid-stream
        assert wait_until(lambda: driver.status().link_state is not LinkState.CONNECTED, 3.0)
        with SimulatedRobot(ControllerConfig(), servers):
            assert wait_until(lambda: driver.status().reconnects >= 1, 5.0)
            record = None
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                record = driver.wait_packet(1.0)
                if record is not None and record.controller_time_s < 1.0:
                    break  # a packet of the new controller (its clock restarted)
            assert record is not None and record.controller_time_s < 1.0
            assert wait_until(lambda: driver.status().link_state is LinkState.CONNECTED, 2.0)
            # The first packet of the new connection says so; the ones after it do not.
            flagged = [
                r for r in driver.packets_since(0) if r.flags & PacketFlag.RECONNECTED
            ]  # fmt: skip
            assert len(flagged) == 1 and flagged[0].controller_time_s < 1.0


PARENT_SCRIPT = textwrap.dedent(
    """
    import sys, time
    from reachlab.driver.process import DriverConfig, RobotDriver
    from reachlab.ur import urscript
    port, dashboard = int(sys.argv[1]), int(sys.argv[2])
    config = DriverConfig(realtime_port=port, dashboard_port=dashboard, watchdog_timeout_s=30.0)
    driver = RobotDriver(config)
    driver.start()
    print(driver.pid, flush=True)
    while True:
        driver.send(urscript.SpeedJ([0.0, 0.1, -0.1, 0.0, 0.0, 0.0], 1.4, 0.008))
        time.sleep(0.04)
    """
)


def test_driver_stops_the_arm_and_exits_when_the_rl_process_dies(robot: SimulatedRobot) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT_SCRIPT, str(robot.ports[Service.REALTIME]),
         str(robot.ports[Service.DASHBOARD])],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        driver_pid = int(parent.stdout.readline())  # type: ignore[union-attr]
        assert wait_until(lambda: abs(robot.controller.qd_actual[1]) > 0.09, 5.0)
        parent.send_signal(signal.SIGKILL)
        parent.wait(5.0)
        # The watchdog is set to 30 s, so only the driver's own shutdown can stop the arm.
        assert wait_until(lambda: np.allclose(robot.controller.qd_actual, 0, atol=1e-3), 3.0)
        assert wait_until(lambda: not _alive(driver_pid), 5.0), "driver outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (dead, not yet reaped) counts as gone
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


class ChunkingServer:
    """Streams well-formed 1060-byte packets, cut into random chunks with random pauses."""

    def __init__(self, packets: int) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.sent: list[bytes] = []
        self.packets = packets
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        connection, _ = self.listener.accept()
        rng = np.random.default_rng(11)
        record = LAYOUT.new_record()
        stream = bytearray()
        for k in range(self.packets):
            record["time"] = 0.008 * (k + 1)
            record["q_actual"] = rng.uniform(-3, 3, 6)
            record["robot_mode"], record["safety_mode"] = 7, 1
            self.sent.append(record.tobytes())
            stream += self.sent[-1]
        with connection:
            position = 0
            while position < len(stream):
                size = int(rng.choice([1, 3, 4, 5, 517, 1059, 1060, 1061, 2500]))
                connection.sendall(stream[position : position + size])
                position += size
                time.sleep(float(rng.uniform(0, 0.002)))
            time.sleep(1.0)

    def close(self) -> None:
        self.listener.close()


def test_framing_holds_when_the_socket_delivers_odd_chunks() -> None:
    server = ChunkingServer(packets=400)
    config = DriverConfig(realtime_port=server.port, dashboard_port=1, packet_sizes=(1060,))
    received: list[bytes] = []
    try:
        with RobotDriver(config) as driver:
            last = 0
            assert wait_until(lambda: driver.status().packets_received >= 400, 10.0)
            for record in driver.packets_since(last):
                received.append(record.data)
            status = driver.status()
    finally:
        server.close()
    assert received == server.sent
    assert status.packets_dropped == 0


def test_nan_or_wrong_length_never_reaches_the_socket(robot: SimulatedRobot) -> None:
    with RobotDriver(driver_config(robot)) as driver:
        with pytest.raises(ValueError, match="finite"):
            driver.send(urscript.SpeedJ([0.0, math.nan, 0, 0, 0, 0], a=1.4, t=0.008))
        with pytest.raises(ValueError, match="6"):
            driver.send(urscript.ServoJ([0.0] * 5))
        with pytest.raises(ValueError):
            driver.send(urscript.MoveJ([0.0] * 6, a=math.inf))
        time.sleep(0.2)
        assert driver.status().commands_sent == 0
    assert robot.stats.scripts_received == 1  # only the driver's shutdown stopj


def test_shutdown_sends_stopj_then_closes(robot: SimulatedRobot) -> None:
    driver = RobotDriver(driver_config(robot, watchdog_timeout_s=30.0))
    driver.start()
    try:
        for _ in range(40):
            driver.send(urscript.SpeedJ([0.2, 0, 0, 0, 0, 0], 1.4, 0.008))
            driver.wait_packet(1.0)
        assert robot.controller.qd_actual[0] > 0.1
    finally:
        driver.close()
    assert driver.pid is None
    assert wait_until(lambda: np.allclose(robot.controller.qd_actual, 0, atol=1e-3), 3.0)


def test_immediate_mode_sends_on_write_and_delays_are_injected(
    robot: SimulatedRobot, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    config = driver_config(
        robot, actuation="immediate",
        actuation_delay=ActuationDelaySpec.parse("sleep:exponential:0.002"), seed=3,
        timing_log_dir=str(tmp_path),
    )  # fmt: skip
    with RobotDriver(config) as driver:
        for k in range(100):
            driver.send(urscript.SpeedJ([0.05 * math.sin(k / 10), 0, 0, 0, 0, 0], 1.4, 0.04))
            time.sleep(0.013)  # off the packet rhythm
    log = load_timing_log(next(tmp_path.iterdir()))
    sends = log.sends[log.sends["kind"] == 1]  # speedj
    first_send: dict[int, np.void] = {}
    for send in sends:
        first_send.setdefault(int(send["command_seq"]), send)
    assert len(first_send) == 100
    # Each command went out right after its write (plus its injected delay), whether an
    # on-write send or a packet that happened to come first, not a cycle later.
    overhead_ms = np.array(
        [
            (int(s["sent_ns"]) - int(s["write_ns"]) - int(s["delay_ns"])) / 1e6
            for s in first_send.values()
        ]
    )
    assert float(np.median(overhead_ms)) < 1.0
    # A write that finds the actuator sleeping a packet repeat's own injected delay
    # (mean 2 ms, a quarter of the time) waits for it: a minority waits longer.
    assert np.mean(overhead_ms < 4.0) > 0.8
    assert np.sum(sends["trigger"] == 1) > 50
    assert 1.0 < float(np.mean(sends["delay_ns"])) / 1e6 < 3.5  # exponential, mean 2 ms


@pytest.mark.parametrize(
    ("delay", "packets_later"),
    [("sleep:constant:0.0", 1), ("queue:constant:0.0", 2), ("queue:constant:0.008", 3)],
)
def test_the_authors_queue_sends_each_command_a_packet_after_its_snapshot(
    robot: SimulatedRobot, tmp_path, delay: str, packets_later: int
) -> None:  # type: ignore[no-untyped-def]
    """Written as packet k becomes visible, a command reaches the actuator in its wake-up
    on packet k or, if that has already read the ring, on k+1 (a race between the two
    processes). The slept delay sends it in that wake-up; the queue takes its snapshot
    there and sends it one packet later (no delay) or two (one packet's delay). So,
    counted from the write: 0-1 packets, 1-2 and 2-3."""
    config = driver_config(
        robot, actuation_delay=ActuationDelaySpec.parse(delay), timing_log_dir=str(tmp_path)
    )
    writes = []
    with RobotDriver(config) as driver:
        for k in range(120):
            packet = driver.wait_packet(1.0)
            if k % 5 == 0 and packet is not None:
                seq = driver.send(urscript.SpeedJ([0.02 * (k % 7), 0, 0, 0, 0, 0], 1.4, 0.008))
                writes.append(seq)
    log = load_timing_log(next(tmp_path.iterdir()))
    arrivals = log.packets["arrival_ns"]
    later = []
    for seq in writes:
        sends = log.sends[log.sends["command_seq"] == seq]
        if sends.size == 0:
            continue
        write_ns = int(sends["write_ns"][0])
        first = int(sends["trigger_ns"].min())
        later.append(int(np.sum((arrivals > write_ns) & (arrivals <= first))))
    assert len(later) >= 20
    # A loaded machine can wake a thread late for a packet; nearly all are exact.
    expected = (packets_later - 1, packets_later)
    assert sum(v in expected for v in later) >= 0.9 * len(later), later
    assert np.all(log.sends["delay_ns"] == 0)  # the queue sleeps nothing


def test_the_queue_needs_per_packet_actuation() -> None:
    with pytest.raises(ValueError, match="actuation='packet'"):
        DriverConfig(
            actuation="immediate",
            actuation_delay=ActuationDelaySpec.parse("queue:exponential:0.002"),
        )
    with pytest.raises(TypeError, match=r"ActuationDelaySpec\.parse"):
        DriverConfig(actuation_delay="queue:exponential:0.002")  # type: ignore[arg-type]


def test_two_robots_are_driven_at_once() -> None:
    with (
        SimulatedRobot(ControllerConfig(), free_ports()) as left,
        SimulatedRobot(ControllerConfig(), free_ports()) as right,
        RobotDriver(driver_config(left, name="left")) as left_driver,
        RobotDriver(driver_config(right, name="right")) as right_driver,
    ):
        for _ in range(60):
            left_driver.send(urscript.SpeedJ([0.2, 0, 0, 0, 0, 0], 1.4, 0.008))
            right_driver.send(urscript.SpeedJ([-0.2, 0, 0, 0, 0, 0], 1.4, 0.008))
            left_driver.wait_packet(1.0)
        assert left.controller.qd_actual[0] > 0.1
        assert right.controller.qd_actual[0] < -0.1


def test_unlock_goes_through_the_dashboard(robot: SimulatedRobot) -> None:
    with RobotDriver(driver_config(robot)) as driver:
        with robot.lock:
            robot.controller.protective_stop("test", at_time_s=robot.controller.time_s - 6.0)
        driver.unlock_protective_stop()
        driver.wait_packet(1.0)
        assert wait_until(lambda: robot.controller.safety_mode.name == "NORMAL", 3.0)


def test_the_first_packets_wait_counts_from_the_driver_process_running(
    robot: SimulatedRobot,
) -> None:
    """Spawning the driver's process and its imports take 0.5-2 s here, more with
    several trials starting at once: that start is not the controller's silence, so a
    0.2 s wait for the first packet still connects (it once failed a study's trials)."""
    driver = RobotDriver(driver_config(robot))
    try:
        driver.start(wait_connected_s=0.2)  # raised DriverError before the fix
        assert driver.wait_packet(1.0) is not None
    finally:
        driver.close()


def test_start_fails_clearly_when_nothing_listens() -> None:
    config = DriverConfig(realtime_port=unused_port(), dashboard_port=1, reconnect_max_s=0.1)
    driver = RobotDriver(config)
    try:
        with pytest.raises(DriverError, match="no packet"):
            driver.start(wait_connected_s=1.0)
        # The driver says why in its status; on a loaded machine its process may not have
        # made its first attempt within that second (seen at load 5-11).
        assert wait_until(lambda: "connect" in driver.status().last_error, 10.0), (
            driver.status()
        )
    finally:
        driver.close()


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="actuation"):
        DriverConfig(actuation="sometimes")
    with pytest.raises(ValueError, match="watchdog_timeout_s"):
        DriverConfig(watchdog_timeout_s=0)
    with pytest.raises(ValueError, match="transport"):
        DriverConfig(transport="serial")
