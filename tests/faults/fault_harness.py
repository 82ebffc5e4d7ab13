"""Helpers for the fault suite: simulators on free ports, raw clients, invariant checks.

Everything here is real: the simulated UR5 runs its TCP servers on 127.0.0.1 (in this
process, or as the ``reachlab sim`` command in a child process when a test must kill it
or limit its descriptors), clients are plain sockets, and the checks read what a client
sees (packets, dashboard replies, robot messages) besides the controller's counters.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reachlab.sim.server import Service, SimulatedRobot
from reachlab.ur import primary, protocol

LAYOUT = protocol.layout_for_version("3.3")
CYCLE_S = 0.008


def connect(port: int, timeout_s: float = 5.0) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def recv_exactly(sock: socket.socket, n: int) -> bytes:
    data = bytearray()
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError("the server closed the connection")
        data += chunk
    return bytes(data)


def read_packet(sock: socket.socket) -> bytes:
    """One real-time packet, framed by hand from its size field."""
    header = recv_exactly(sock, 4)
    (size,) = struct.unpack(">i", header)
    return header + recv_exactly(sock, size - 4)


def read_primary_message(sock: socket.socket) -> primary.ParsedMessage:
    header = recv_exactly(sock, 5)
    (size,) = struct.unpack(">i", header[:4])
    return primary.parse_message(header + recv_exactly(sock, size - 5))


def stream_times(port: int, packets: int, timeout_s: float = 5.0) -> np.ndarray:
    """Controller times of ``packets`` consecutive packets from a fresh real-time client."""
    with connect(port, timeout_s) as sock:
        return np.array([float(LAYOUT.unpack(read_packet(sock))["time"]) for _ in range(packets)])


def assert_streaming(port: int, packets: int = 25) -> None:
    """The simulator still streams one packet per 8 ms cycle, none skipped or repeated."""
    times = stream_times(port, packets)
    np.testing.assert_allclose(np.diff(times), CYCLE_S, atol=1e-9)


def dashboard_answers(port: int, timeout_s: float = 5.0) -> str:
    """The dashboard's answer to ``robotmode`` on a fresh connection."""
    with connect(port, timeout_s) as sock:
        file = sock.makefile("rb")
        file.readline()  # the banner
        sock.sendall(b"robotmode\n")
        return file.readline().decode().strip()


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.01) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


def q_actual(robot: SimulatedRobot) -> np.ndarray:
    with robot.lock:
        return robot.controller.q_actual


# --- the `reachlab sim` command in a child process -------------------------------------

_PORT_LINE = re.compile(r"^\s+(?P<service>.+?)\s+127\.0\.0\.1:(?P<port>\d+)\s*$")
_SERVICES = {service.value: service for service in Service}


@dataclass
class SimCommand:
    """``reachlab sim`` on free ports of 127.0.0.1, in its own process."""

    process: subprocess.Popen[str]
    ports: dict[Service, int]
    log: Path
    """Its standard error (a file: a pipe nobody reads could fill and stall it)."""

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")

    @property
    def pid(self) -> int:
        return self.process.pid

    def kill(self) -> None:
        """SIGKILL: the process gets no chance to clean up."""
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.process.pid, signal.SIGKILL)
        self.process.wait(10)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()


# The simulators' logs, removed when the test process ends (however many tests read them).
_LOGS = tempfile.TemporaryDirectory(prefix="reachlab-sim-logs-")


def start_sim_command(
    ports: dict[Service, int] | None = None,
    nofile: int | None = None,
    extra: Sequence[str] = (),
) -> SimCommand:
    """Start ``reachlab sim`` (with ``ports``, else every port 0) and wait for its ports.

    ``nofile`` limits the process's open descriptors, as ``prlimit --nofile=N:N`` would.
    """
    wanted = ports or {}
    options = {
        Service.PRIMARY: "--primary-port", Service.SECONDARY: "--secondary-port",
        Service.REALTIME: "--realtime-port", Service.REALTIME_READONLY: "--readonly-port",
        Service.DASHBOARD: "--dashboard-port", Service.RTDE: "--rtde-port",
    }  # fmt: skip
    command = [sys.executable, "-m", "reachlab", "sim"]
    for service, option in options.items():
        command += [option, str(wanted.get(service, 0))]
    command += list(extra)

    def limit() -> None:
        import ctypes

        # Interrupted when the test process dies, however it dies (Linux's prctl).
        ctypes.CDLL(None).prctl(1, signal.SIGINT)  # PR_SET_PDEATHSIG
        if nofile is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))

    log = Path(tempfile.mkstemp(prefix="reachlab-sim-", suffix=".log", dir=_LOGS.name)[1])
    with log.open("w") as stderr:
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=stderr, text=True, preexec_fn=limit
        )
    found: dict[Service, int] = {}
    assert process.stdout is not None
    deadline = time.monotonic() + 60.0
    while len(found) < len(options):
        line = process.stdout.readline()
        if not line:
            raise RuntimeError(f"reachlab sim exited before listening: {log.read_text()}")
        match = _PORT_LINE.match(line)
        if match:
            found[_SERVICES[match["service"]]] = int(match["port"])
        if time.monotonic() > deadline:
            process.kill()
            raise RuntimeError("reachlab sim did not report its ports within 60 s")
    return SimCommand(process, found, log)


@contextlib.contextmanager
def sim_command(**options: object) -> Iterator[SimCommand]:
    sim = start_sim_command(**options)  # type: ignore[arg-type]
    try:
        yield sim
    finally:
        sim.stop()


# --- processes ------------------------------------------------------------------------


def process_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if process_alive(child):
                found.append(child)
                todo.append(child)
    return found


def rss_bytes(pid: int) -> int:
    pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE")


def open_descriptors(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))
