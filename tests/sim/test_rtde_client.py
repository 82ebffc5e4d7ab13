"""The simulated controller's RTDE server (port 30004, protocol version 2), seen from a
small client written here from the protocol description alone.

Nothing is imported from reachlab's own RTDE code: the client below frames on the
size field, packs and unpacks every message itself, and decodes data packages with
the types the server names in its recipe answers (checked against UR's types for
each variable). Values are checked exactly; wall-clock bounds are generous (a
shared 2-core machine). Every socket has a timeout and every loop a deadline, so a
silent or stalled server fails a test within seconds instead of hanging it.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from reachlab.sim.controller import ControllerConfig
from reachlab.sim.server import ServerConfig, Service, SimulatedRobot

# --- the protocol, from the description ----------------------------------------------

PROTOCOL_VERSION = 2
HEADER = struct.Struct(">HB")  # size (including these 3 bytes), type

REQUEST_PROTOCOL_VERSION = ord("V")  # 86
GET_URCONTROL_VERSION = ord("v")  # 118
TEXT_MESSAGE = ord("M")  # 77
SETUP_OUTPUTS = ord("O")  # 79
SETUP_INPUTS = ord("I")  # 73
START = ord("S")  # 83
PAUSE = ord("P")  # 80
DATA_PACKAGE = ord("U")  # 85

TYPE_FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

UR_TYPES = {  # UR's own type for every variable used here
    "timestamp": "DOUBLE",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "runtime_state": "UINT32",
    "actual_digital_input_bits": "UINT64",
    "input_int_register_0": "INT32",
    "input_double_register_0": "DOUBLE",
}

ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
JOINT_MODE_RUNNING = 253
START_POSE = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
CB3_CYCLE_S = 0.008
REPLY_TIMEOUT_S = 5.0
"""Longest wait for one message: a loaded machine can stall the server for seconds
(it logs "schedule moved"); every loop also has an overall deadline under 20 s."""
E_SERIES_CYCLE_S = 0.002


class ServerClosed(ConnectionError):
    """The server closed the connection (recv returned b"")."""


@dataclass(frozen=True)
class Recipe:
    id: int
    names: tuple[str, ...]
    types: tuple[str, ...]

    @property
    def format(self) -> struct.Struct:
        return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in self.types))

    def unpack(self, payload: bytes) -> dict[str, object]:
        """A data package's payload (recipe id + fields) as {name: value}."""
        assert payload[0] == self.id, f"data package for recipe {payload[0]}, expected {self.id}"
        assert len(payload) == 1 + self.format.size, (
            f"data package of {len(payload)} payload bytes, recipe needs {1 + self.format.size}"
        )
        flat = list(self.format.unpack(payload[1:]))
        values: dict[str, object] = {}
        for name, type_name in zip(self.names, self.types, strict=True):
            count = int(TYPE_FORMATS[type_name][:-1] or 1)
            field, flat = flat[:count], flat[count:]
            values[name] = tuple(field) if count > 1 else field[0]
        return values

    def pack(self, values: Sequence[object]) -> bytes:
        flat: list[object] = []
        for value in values:
            flat.extend(value if isinstance(value, (tuple, list)) else [value])
        return bytes([self.id]) + self.format.pack(*flat)


class RTDEClient:
    """A minimal RTDE v2 client: framing on the size field, request/reply, data packages."""

    def __init__(self, port: int, timeout_s: float = 5.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout_s)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buffer = bytearray()
        self.skipped: list[tuple[int, bytes]] = []  # data/text messages seen while awaiting replies

    def __enter__(self) -> RTDEClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        self.sock.close()

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    # framing

    def send(self, kind: int, payload: bytes = b"") -> None:
        self.sock.sendall(HEADER.pack(HEADER.size + len(payload), kind) + payload)

    def receive(self, timeout_s: float = REPLY_TIMEOUT_S) -> tuple[int, bytes]:
        """The next whole message (type, payload); TimeoutError if none in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            if len(self._buffer) >= HEADER.size:
                size, kind = HEADER.unpack_from(self._buffer)
                assert size >= HEADER.size, f"server sent a message of size {size}"
                if len(self._buffer) >= size:
                    payload = bytes(self._buffer[HEADER.size : size])
                    del self._buffer[:size]
                    return kind, payload
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no whole RTDE message within {timeout_s} s")
            self.sock.settimeout(remaining)
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ServerClosed("the RTDE server closed the connection")
            self._buffer += chunk

    def reply(self, kind: int, timeout_s: float = REPLY_TIMEOUT_S) -> bytes:
        """The payload of the next message of type ``kind``, passing over data packages
        and text messages (which may arrive at any time once started)."""
        deadline = time.monotonic() + timeout_s
        while True:
            got, payload = self.receive(max(0.0, deadline - time.monotonic()))
            if got == kind:
                return payload
            assert got in (DATA_PACKAGE, TEXT_MESSAGE), (
                f"expected a reply of type {chr(kind)!r}, got {chr(got)!r} {payload!r}"
            )
            self.skipped.append((got, payload))

    def request(self, kind: int, payload: bytes = b"", timeout_s: float = REPLY_TIMEOUT_S) -> bytes:
        self.send(kind, payload)
        return self.reply(kind, timeout_s)

    # the protocol's requests

    def negotiate(self, version: int = PROTOCOL_VERSION) -> bool:
        answer = self.request(REQUEST_PROTOCOL_VERSION, struct.pack(">H", version))
        assert len(answer) == 1, f"protocol version answer {answer!r} is not exactly 1 byte"
        return answer[0] == 1

    def controller_version(self) -> tuple[int, int, int, int]:
        answer = self.request(GET_URCONTROL_VERSION)
        assert len(answer) == 16, f"controller version answer {answer!r} is not 4 x uint32"
        return struct.unpack(">4I", answer)  # type: ignore[return-value]

    def send_text(self, message: str, source: str, level: int) -> None:
        text, origin = message.encode(), source.encode()
        self.send(
            TEXT_MESSAGE,
            bytes([len(text)]) + text + bytes([len(origin)]) + origin + bytes([level]),
        )

    def setup_outputs(self, names: Sequence[str], frequency_hz: float) -> Recipe:
        answer = self.request(
            SETUP_OUTPUTS, struct.pack(">d", frequency_hz) + ",".join(names).encode("ascii")
        )
        return self._recipe(answer, names)

    def setup_inputs(self, names: Sequence[str]) -> Recipe:
        return self._recipe(self.request(SETUP_INPUTS, ",".join(names).encode("ascii")), names)

    @staticmethod
    def _recipe(answer: bytes, names: Sequence[str]) -> Recipe:
        assert len(answer) >= 1, "recipe answer without a recipe id"
        types = tuple(answer[1:].decode("ascii").split(","))
        return Recipe(answer[0], tuple(names), types)

    def start(self) -> bool:
        answer = self.request(START)
        assert len(answer) == 1, f"start answer {answer!r}"
        return answer[0] == 1

    def pause(self) -> bool:
        answer = self.request(PAUSE)
        assert len(answer) == 1, f"pause answer {answer!r}"
        return answer[0] == 1

    def send_inputs(self, recipe: Recipe, values: Sequence[object]) -> None:
        self.send(DATA_PACKAGE, recipe.pack(values))

    def next_data(self, recipe: Recipe, timeout_s: float = REPLY_TIMEOUT_S) -> dict[str, object]:
        """The next output data package (text messages passed over), decoded."""
        return recipe.unpack(self.reply(DATA_PACKAGE, timeout_s))

    def collect(self, recipe: Recipe, count: int, within_s: float) -> tuple[list, list[float]]:
        """``count`` data packages and their wall-clock arrival times, all within ``within_s``."""
        deadline = time.monotonic() + within_s
        packages, arrivals = [], []
        while len(packages) < count:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"only {len(packages)} of {count} data packages within {within_s} s")
            packages.append(self.next_data(recipe, timeout_s=min(REPLY_TIMEOUT_S, remaining)))
            arrivals.append(time.monotonic())
        return packages, arrivals


# --- fixtures and helpers ------------------------------------------------------------


@pytest.fixture
def robot() -> Iterator[SimulatedRobot]:
    with SimulatedRobot(ControllerConfig(), ServerConfig.on_free_ports()) as running:
        yield running


def rtde_client(robot: SimulatedRobot, negotiate: bool = True) -> RTDEClient:
    client = RTDEClient(robot.ports[Service.RTDE])
    if negotiate:
        assert client.negotiate(PROTOCOL_VERSION)
    return client


def expected_types(names: Sequence[str]) -> tuple[str, ...]:
    return tuple(UR_TYPES[name] for name in names)


def started_recipe(client: RTDEClient, names: Sequence[str], frequency_hz: float) -> Recipe:
    recipe = client.setup_outputs(names, frequency_hz)
    assert recipe.types == expected_types(names)
    assert recipe.id != 0
    assert client.start()
    return recipe


def assert_cycle_steps(
    timestamps: Sequence[float], cycle_s: float, min_exact: int, context: object = ""
) -> None:
    """Timestamps step by whole control cycles, at least ``min_exact`` by exactly one."""
    steps = np.diff(np.asarray(timestamps))
    assert np.all(steps > 0), f"timestamps not strictly increasing: {steps[steps <= 0]} {context}"
    cycles = steps / cycle_s
    np.testing.assert_allclose(
        steps, np.round(cycles) * cycle_s, atol=1e-9, err_msg=f"steps not whole cycles {context}"
    )
    exact = int(np.sum(np.abs(steps - cycle_s) <= 1e-9))
    assert exact >= min_exact, (
        f"only {exact} of {len(steps)} steps are one {cycle_s} s cycle {context}"
    )


def wait_until_closed(sock: socket.socket, within_s: float) -> bool:
    """Whether the server closes ``sock`` within ``within_s`` (anything it sends is read)."""
    deadline = time.monotonic() + within_s
    while (remaining := deadline - time.monotonic()) > 0:
        sock.settimeout(remaining)
        try:
            if not sock.recv(65536):
                return True
        except TimeoutError:
            return False
        except (ConnectionResetError, ConnectionAbortedError, BrokenPipeError):
            return True
    return False


FULL_RECIPE = (
    "timestamp", "actual_q", "actual_qd", "target_q", "robot_mode", "safety_mode",
    "joint_mode", "runtime_state",
)  # fmt: skip

# --- 1. negotiation ------------------------------------------------------------------


def test_negotiation_version_and_text_message(robot: SimulatedRobot) -> None:
    with rtde_client(robot, negotiate=False) as client:
        assert client.negotiate(2) is True
        assert client.controller_version() == robot.controller.full_software_version()
        assert robot.controller.full_software_version() == (3, 3, 0, 0)
        client.send_text("hello from pytest", "test_rtde_client", 3)  # level 3: info
        # The session survives the text message: requests are still answered.
        assert client.controller_version() == (3, 3, 0, 0)
        recipe = client.setup_outputs(["timestamp"], 125.0)
        assert recipe.types == ("DOUBLE",) and recipe.id != 0


# --- 2. recipe setup -----------------------------------------------------------------


def test_output_recipe_setup_answers_ur_types(robot: SimulatedRobot) -> None:
    with rtde_client(robot) as client:
        recipe = client.setup_outputs(FULL_RECIPE, 125.0)
    assert recipe.types == (
        "DOUBLE", "VECTOR6D", "VECTOR6D", "VECTOR6D", "INT32", "INT32", "VECTOR6INT32",
        "UINT32",
    )  # fmt: skip
    assert recipe.id != 0


# --- 3. a thousand packages at 125 Hz --------------------------------------------------


@pytest.mark.realtime
def test_thousand_packages_at_125_hz_while_idle(robot: SimulatedRobot) -> None:
    with rtde_client(robot) as client:
        recipe = started_recipe(client, FULL_RECIPE, 125.0)
        packages, arrivals = client.collect(recipe, 1000, within_s=18.0)
    timestamps = [p["timestamp"] for p in packages]
    # On failure, say whether the server's cycle thread ran late (a loaded machine).
    assert_cycle_steps(timestamps, CB3_CYCLE_S, min_exact=990, context=robot.stats)
    for package in packages:
        assert package["robot_mode"] == ROBOT_MODE_RUNNING
        assert package["safety_mode"] == SAFETY_MODE_NORMAL
        assert package["joint_mode"] == (JOINT_MODE_RUNNING,) * 6
        assert 0 <= package["runtime_state"] <= 5  # a RuntimeState code
    np.testing.assert_allclose([p["actual_q"] for p in packages], [START_POSE] * 1000, atol=1e-6)
    np.testing.assert_allclose([p["target_q"] for p in packages], [START_POSE] * 1000, atol=1e-6)
    np.testing.assert_allclose([p["actual_qd"] for p in packages], 0.0, atol=1e-6)
    wall_s = arrivals[-1] - arrivals[0]  # 999 intervals of 8 ms = 7.99 s
    assert 6.0 < wall_s < 12.0, f"1000 packages took {wall_s:.2f} s of wall time; {robot.stats}"


# --- 4. motion commanded on the real-time port -------------------------------------


@pytest.mark.realtime
def test_speedj_motion_appears_in_the_stream(robot: SimulatedRobot) -> None:
    speed = 0.2
    names = ("timestamp", "actual_q", "target_q", "actual_qd")
    with rtde_client(robot) as client:
        recipe = started_recipe(client, names, 125.0)
        before = client.next_data(recipe)
        np.testing.assert_allclose(before["actual_q"], START_POSE, atol=1e-6)
        with socket.create_connection(("127.0.0.1", robot.ports[Service.REALTIME]), 5.0) as rt:
            rt.sendall(f"speedj([0,0,{speed},0,0,0],1.0,2.0)\n".encode())
            # 100 packages = 0.8 s of controller time, well inside the 2 s speedj.
            packages, _ = client.collect(recipe, 100, within_s=10.0)
            last = packages[-1]
            with robot.lock:
                q_now = robot.controller.q_actual
                t_now = robot.controller.time_s
    actual = np.array([p["actual_q"] for p in packages])
    target = np.array([p["target_q"] for p in packages])
    timestamps = [before["timestamp"]] + [p["timestamp"] for p in packages]
    assert_cycle_steps(timestamps, CB3_CYCLE_S, min_exact=95, context=robot.stats)
    # Joint 2 moves (0.8 s at up to 0.2 rad/s after a 0.2 s ramp: ~0.14 rad).
    moved = actual[-1, 2] - before["actual_q"][2]
    assert 0.08 < moved < speed * (last["timestamp"] - before["timestamp"]) + 1e-6
    assert last["actual_qd"][2] == pytest.approx(speed, abs=0.01)
    # The other joints' targets never change; actual follows target closely.
    still = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(target[:, still], [np.delete(START_POSE, 2)] * 100, atol=1e-9)
    np.testing.assert_allclose(actual, target, atol=0.002)
    # The stream agrees with the controller, allowing for the cycles since the last package.
    assert t_now >= last["timestamp"] - 1e-9
    allowance = speed * (t_now - last["timestamp"] + 2 * CB3_CYCLE_S)
    assert abs(q_now[2] - last["actual_q"][2]) <= allowance
    np.testing.assert_allclose(np.delete(q_now, 2), np.delete(last["actual_q"], 2), atol=1e-3)


# --- 5. unknown variables --------------------------------------------------------------


def test_unknown_variable_is_not_found_and_the_session_survives(robot: SimulatedRobot) -> None:
    with rtde_client(robot) as client:
        failed = client.setup_outputs(["actual_q", "not_a_variable"], 125.0)
        assert failed.types == ("VECTOR6D", "NOT_FOUND")
        recipe = client.setup_outputs(["timestamp", "actual_q"], 125.0)
        assert recipe.types == ("DOUBLE", "VECTOR6D")
        assert recipe.id != 0
        assert client.start()
        package = client.next_data(recipe)
    np.testing.assert_allclose(package["actual_q"], START_POSE, atol=1e-6)


# --- 6. pause and restart --------------------------------------------------------------


@pytest.mark.realtime
def test_pause_stops_the_stream_and_start_resumes_it(robot: SimulatedRobot) -> None:
    with rtde_client(robot) as client:
        recipe = started_recipe(client, ("timestamp", "actual_q"), 125.0)
        packages, _ = client.collect(recipe, 20, within_s=5.0)
        client.skipped.clear()
        assert client.pause() is True
        # Packages already in flight before the pause answer are fine; none after it.
        in_flight = [recipe.unpack(p) for kind, p in client.skipped if kind == DATA_PACKAGE]
        last_before = max(p["timestamp"] for p in packages + in_flight)
        quiet_until = time.monotonic() + 0.3
        while (remaining := quiet_until - time.monotonic()) > 0:
            try:
                kind, payload = client.receive(remaining)
            except TimeoutError:
                break
            assert kind != DATA_PACKAGE, f"data package after the pause answer: {payload!r}"
        assert client.start() is True
        resumed, _ = client.collect(recipe, 10, within_s=5.0)
    timestamps = [p["timestamp"] for p in resumed]
    assert timestamps[0] > last_before
    assert_cycle_steps(timestamps, CB3_CYCLE_S, min_exact=8)


# --- 7. input recipes ------------------------------------------------------------------

REGISTERS = ("input_int_register_0", "input_double_register_0")


def wait_for_registers(
    client: RTDEClient, recipe: Recipe, wanted: tuple[int, float], within_s: float = 3.0
) -> dict[str, object]:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        package = client.next_data(recipe)
        if (package[REGISTERS[0]], package[REGISTERS[1]]) == wanted:
            return package
    pytest.fail(f"registers never read {wanted} within {within_s} s")


def test_input_recipe_sets_registers_read_back_by_outputs(robot: SimulatedRobot) -> None:
    with rtde_client(robot) as writer, rtde_client(robot) as other:
        inputs = writer.setup_inputs(REGISTERS)
        assert inputs.types == ("INT32", "DOUBLE")
        assert inputs.id != 0
        taken = other.setup_inputs(REGISTERS)
        assert taken.types == ("IN_USE", "IN_USE")
        # Both clients read the registers through output recipes.
        readback = started_recipe(writer, REGISTERS, 125.0)
        watcher = started_recipe(other, ("timestamp", *REGISTERS), 125.0)
        first = writer.next_data(readback)
        assert (first[REGISTERS[0]], first[REGISTERS[1]]) == (0, 0.0)
        writer.send_inputs(inputs, (42, 2.5))
        wait_for_registers(writer, readback, (42, 2.5))
        seen = wait_for_registers(other, watcher, (42, 2.5))
        # The values hold until changed, and change again on the next input package.
        for _ in range(5):
            package = other.next_data(watcher)
            assert (package[REGISTERS[0]], package[REGISTERS[1]]) == (42, 2.5)
            assert package["timestamp"] > seen["timestamp"]
        writer.send_inputs(inputs, (-7, -1.25))
        wait_for_registers(other, watcher, (-7, -1.25))


# --- 8. frequencies --------------------------------------------------------------------


@pytest.mark.realtime
def test_ten_hz_recipe_on_cb3_steps_twelve_or_thirteen_cycles(robot: SimulatedRobot) -> None:
    with rtde_client(robot) as client:
        recipe = started_recipe(client, ("timestamp",), 10.0)
        packages, arrivals = client.collect(recipe, 12, within_s=6.0)
    steps = np.diff([p["timestamp"] for p in packages])
    cycles = steps / CB3_CYCLE_S
    np.testing.assert_allclose(cycles, np.round(cycles), atol=1e-6)
    assert set(np.round(cycles).astype(int).tolist()) <= {12, 13}, cycles
    assert abs(steps.mean() - 0.1) <= 0.005
    wall_s = arrivals[-1] - arrivals[0]  # 11 intervals of 0.1 s
    assert 0.7 < wall_s < 4.0, f"12 packages at 10 Hz took {wall_s:.2f} s; {robot.stats}"


@pytest.mark.realtime
def test_e_series_streams_500_hz_in_2_ms_steps() -> None:
    with SimulatedRobot(ControllerConfig(arm="ur5e"), ServerConfig.on_free_ports()) as robot:
        assert robot.controller.full_software_version() == (5, 9, 0, 0)
        with rtde_client(robot) as client:
            assert client.controller_version() == (5, 9, 0, 0)
            recipe = started_recipe(client, ("timestamp", "actual_q", "robot_mode"), 500.0)
            packages, arrivals = client.collect(recipe, 500, within_s=10.0)
    timestamps = [p["timestamp"] for p in packages]
    assert_cycle_steps(timestamps, E_SERIES_CYCLE_S, min_exact=490, context=robot.stats)
    assert all(p["robot_mode"] == ROBOT_MODE_RUNNING for p in packages)
    wall_s = arrivals[-1] - arrivals[0]  # 499 intervals of 2 ms = 1.0 s
    assert 0.5 < wall_s < 4.0, f"500 packages took {wall_s:.2f} s of wall time; {robot.stats}"


# --- 9. malformed input ---------------------------------------------------------------


class StreamWatcher(threading.Thread):
    """Reads a started client's data packages until stopped, noting when each arrived."""

    def __init__(self, client: RTDEClient, recipe: Recipe) -> None:
        super().__init__(daemon=True)
        self.client, self.recipe = client, recipe
        self.stop = threading.Event()
        self.arrivals: list[float] = []
        self.timestamps: list[float] = []
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while not self.stop.is_set():
                package = self.client.next_data(self.recipe)
                self.arrivals.append(time.monotonic())
                self.timestamps.append(package["timestamp"])
        except BaseException as error:
            self.error = error


GARBAGE = {
    "size-below-header": HEADER.pack(2, REQUEST_PROTOCOL_VERSION),
    "data-for-unknown-recipe": HEADER.pack(3 + 1 + 4, DATA_PACKAGE) + bytes([200]) + b"\0" * 4,
    "unknown-message-type": HEADER.pack(3, ord("X")),
}


@pytest.mark.parametrize("garbage", GARBAGE.values(), ids=GARBAGE.keys())
def test_malformed_input_closes_only_that_client(
    robot: SimulatedRobot, caplog: pytest.LogCaptureFixture, garbage: bytes
) -> None:
    caplog.set_level(logging.INFO, logger="reachlab")
    with rtde_client(robot) as bystander:
        recipe = started_recipe(bystander, ("timestamp",), 125.0)
        watcher = StreamWatcher(bystander, recipe)
        watcher.start()
        try:
            with rtde_client(robot) as vandal:
                vandal_port = vandal.local_port
                time.sleep(0.2)
                logged_before = len(caplog.records)
                vandal.sock.sendall(garbage)
                sent_at = time.monotonic()
                assert wait_until_closed(vandal.sock, within_s=3.0), "server kept the client"
            closed_at = time.monotonic()
            time.sleep(0.3)
            with rtde_client(robot) as newcomer:  # negotiates in rtde_client
                assert newcomer.controller_version() == robot.controller.full_software_version()
            time.sleep(0.1)
        finally:
            watcher.stop.set()
            watcher.join(timeout=5.0)
    assert watcher.error is None, f"the bystander's stream broke: {watcher.error!r}"
    assert closed_at - sent_at < 3.0
    # The bystander kept receiving throughout, in whole 8 ms cycles.
    assert watcher.arrivals and watcher.arrivals[0] < sent_at
    gap = max(np.diff(watcher.arrivals))
    assert gap < 1.5, f"the bystander's stream stalled for {gap:.2f} s; {robot.stats}"
    assert watcher.arrivals[-1] > closed_at + 0.3
    assert_cycle_steps(watcher.timestamps, CB3_CYCLE_S, min_exact=len(watcher.timestamps) // 2)
    # A reason was logged (loosely: a record after the garbage naming the peer or RTDE).
    records = [
        r for r in caplog.records[logged_before:]
        if r.name.startswith("reachlab") and r.levelno >= logging.INFO
    ]  # fmt: skip
    assert any(
        str(vandal_port) in r.getMessage() or "rtde" in r.getMessage().lower() for r in records
    ), [r.getMessage() for r in records]
