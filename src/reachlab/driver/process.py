"""The robot communication process: one OS process per robot, a sensor and an actuator thread.

:class:`RobotDriver` lives in the RL process. ``start()`` spawns the driver process,
which connects to the controller's real-time interface (port 30003) or, with
``transport="rtde"``, to its RTDE interface (port 30004; commands then go as URScript
to the secondary interface, port 30002), and runs

- a **sensor thread**: receives the stream, frames it (:class:`StreamFramer`; over
  RTDE it negotiates, sets up an output recipe of what the task needs and turns each
  data package into the real-time packet it stands for, :class:`rtde.PacketBuilder`),
  timestamps every packet on arrival (``time.monotonic_ns``), detects dropped
  packets (gaps in the controller ``time`` field) and late ones (arriving later than
  the fastest path by more than ``late_threshold_s``), and publishes each packet to
  the shared-memory :class:`PacketRing`, waking the RL process;
- an **actuator thread**: on every packet (the default, one command per packet) or,
  with ``actuation="immediate"``, also as soon as a command is written, it sends the
  current command: it repeats the latest ``speedj``/``servoj`` each cycle, sends
  one-shot commands (``movej``, ``stopj``, a dashboard protective-stop unlock) once,
  and replaces a motion command older than ``watchdog_timeout_s`` with one ``stopj``.
  An optional seeded robot-actuation delay (:mod:`reachlab.delays.models`) is
  slept before each send;
- a **supervisor** (the process's main thread): publishes status and live
  statistics to shared memory, and stops the robot and exits when asked to, when a
  thread dies, or when the RL process dies.

Connection loss means reconnecting with exponential back-off, visible to the RL
process in the status block. Nothing here knows rewards or targets, and nothing is
global: an RL process may own one driver per robot or device.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import selectors
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from reachlab import pacing
from reachlab.config import require_choice, require_positive, require_type
from reachlab.delays.actuation import ActuationDelaySpec, ActuationQueue
from reachlab.delays.models import NoDelay
from reachlab.driver.actuator import UNLOCK, ActuatorLogic, repeats_in_queue
from reachlab.driver.buffers import (
    CommandKind,
    CommandRecord,
    CommandRing,
    DriverStatus,
    LinkState,
    PacketRecord,
    PacketRing,
    StatusBlock,
    WakeChannel,
)
from reachlab.driver.modes import Actuation, PacketFlag, Transport
from reachlab.driver.timing import SendTrigger, TimingLogWriter, fresh_log_directory
from reachlab.lifetime import StopLine, stop_requested
from reachlab.seeds import derive_seed
from reachlab.ur import protocol, rtde, urscript
from reachlab.ur.dashboard import DashboardClient, DashboardError

_TIME = struct.Struct(">d")
_RECEIVE_BYTES = 65536
_TIMEVAL = struct.Struct("@ll")  # struct timeval, for SO_RCVTIMEO / SO_SNDTIMEO
_RTDE_REQUIRED = ("timestamp", "actual_q", "actual_qd", "target_q", "target_qd", "safety_mode")
"""Without these the task cannot run; the rest of the driver's recipe is best effort."""


@dataclass(frozen=True)
class DriverConfig:
    """How to reach one robot and how to drive it (units in the names)."""

    host: str = "127.0.0.1"
    realtime_port: int = 30003
    dashboard_port: int = 29999
    transport: Transport = Transport.REALTIME
    """Where state comes from: ``"realtime"`` (port ``realtime_port``, which also takes
    the commands) or ``"rtde"`` (port ``rtde_port``; commands go to ``script_port``)."""
    rtde_port: int = rtde.PORT
    script_port: int = 30002
    """Where URScript commands go with the RTDE transport (the secondary interface)."""
    rtde_frequency_hz: float | None = None
    """RTDE output frequency (None: the controller's highest, 125 Hz CB3, 500 Hz e-Series)."""
    name: str = "robot"
    """A label for logs and timing files (one driver per device)."""
    actuation: Actuation = Actuation.PACKET
    """``"packet"``: send the current command on every packet arrival (one command per
    packet); ``"immediate"``: that, and also as soon as a new command is written;
    ``"once"``: send each command once, as soon as it is written, never repeated
    (the sequential runtime: its ``speedj`` ``t`` must cover the action cycle)."""
    watchdog_timeout_s: float = 0.5
    """A motion command older than this is replaced by one ``stopj``."""
    stop_deceleration_rad_s2: float = 2.0
    """Leading-axis deceleration of the watchdog's and the shutdown's ``stopj``."""
    actuation_delay: ActuationDelaySpec = field(default_factory=lambda: ActuationDelaySpec("none"))
    """Robot-actuation delay: ``sleep:exponential:0.002`` (a fresh delay slept before each
    send) or ``queue:exponential:0.002`` (the study authors' per-packet queue; needs
    ``actuation="packet"``)."""
    seed: int = 0
    """Seeds the actuation delay stream."""
    controller_cycle_s: float | None = None
    """The controller's cycle, if known (the setup's); None: CB3's until the driver has
    learnt it from the stream (which it does either way)."""
    connect_timeout_s: float = 2.0
    packet_timeout_s: float = 1.0
    """No packet for this long means the connection is lost."""
    reconnect_initial_s: float = 0.05
    reconnect_max_s: float = 2.0
    late_threshold_s: float | None = None
    """A packet arriving this much later than the fastest path is late (None: half
    a control cycle)."""
    packet_sizes: tuple[int, ...] | None = None
    """Accepted packet layouts (None: any of the six)."""
    timing_log_dir: str | None = None
    """Directory for the per-run timing log (None: no log on disk)."""
    packet_slots: int = 4096
    command_slots: int = 256
    cpus: tuple[int, ...] | None = None
    """Pin the driver process to these CPUs (None: wherever the OS puts it). Off by
    default: on a shared machine pinning can only help if the CPU is kept free."""
    realtime_priority: int | None = None
    """Run the driver's threads with ``SCHED_FIFO`` at this priority (1-99) where the OS
    permits (root, or ``CAP_SYS_NICE`` / an rtprio limit); None: the normal scheduler.
    A refusal is reported in ``status().last_error`` and the driver runs on without it."""

    def __post_init__(self) -> None:
        require_choice(self, "actuation", Actuation)
        require_choice(self, "transport", Transport)
        require_type(self, "actuation_delay", ActuationDelaySpec)
        require_positive(
            self, "watchdog_timeout_s", "stop_deceleration_rad_s2", "connect_timeout_s",
            "packet_timeout_s", "reconnect_initial_s", "reconnect_max_s",
        )  # fmt: skip
        if self.actuation_delay.queues and self.actuation is not Actuation.PACKET:
            raise ValueError(
                f"DriverConfig.actuation_delay {str(self.actuation_delay)!r} queues commands "
                f"per packet; it needs actuation='packet', got {self.actuation.value!r}"
            )
        if self.controller_cycle_s is not None and (
            self.controller_cycle_s not in protocol.CONTROLLER_CYCLES_S
        ):
            raise ValueError(
                f"DriverConfig.controller_cycle_s must be one of {protocol.CONTROLLER_CYCLES_S}"
                f" s, got {self.controller_cycle_s!r}"
            )
        try:  # sent as stopj(a): within what the controller accepts
            urscript.StopJ(self.stop_deceleration_rad_s2)
        except urscript.URScriptError as error:
            raise ValueError(f"DriverConfig.stop_deceleration_rad_s2: {error}") from None
        low, high = rtde.MIN_FREQUENCY_HZ, rtde.E_SERIES_MAX_FREQUENCY_HZ
        if self.rtde_frequency_hz is not None and not (low <= self.rtde_frequency_hz <= high):
            raise ValueError(
                f"DriverConfig.rtde_frequency_hz must be in [{low:g}, {high:g}] Hz, "
                f"got {self.rtde_frequency_hz}"
            )
        for name in ("realtime_port", "dashboard_port", "rtde_port", "script_port"):
            port = getattr(self, name)
            if not 0 < port <= 65535:
                raise ValueError(f"DriverConfig.{name} must be in 1..65535, got {port}")
        if self.packet_sizes is not None:
            for size in self.packet_sizes:
                protocol.layout_for_size(size)
        pacing.check_scheduling(self.cpus, self.realtime_priority, "DriverConfig")


class DriverError(RuntimeError):
    """The driver process could not start, or died."""


# =====================================================================================
# RL-process side
# =====================================================================================


class RobotDriver:
    """Handle, in the RL process, on one driver process.

    Every method is non-blocking except :meth:`start` (waits until connected, if
    asked), :meth:`wait_packet` (blocks until a packet newer than the last one seen,
    or the timeout) and :meth:`close`.
    """

    def __init__(self, config: DriverConfig | None = None) -> None:
        self.config = config or DriverConfig()
        self._process: multiprocessing.process.BaseProcess | None = None
        self._packets: PacketRing | None = None
        self._commands: CommandRing | None = None
        self._status: StatusBlock | None = None
        self._stop: StopLine | None = None
        self._last_seq = 0

    def __enter__(self) -> RobotDriver:
        self.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- lifecycle ------------------------------------------------------------------

    def start(self, wait_connected_s: float | None = 5.0) -> None:
        """Spawn the driver process; with ``wait_connected_s``, wait for the first packet."""
        if self._process is not None:
            raise DriverError("this driver is already started")
        context = multiprocessing.get_context("spawn")
        packet_wake, command_wake = WakeChannel(), WakeChannel()
        self._packets = PacketRing.create(self.config.packet_slots, wake=packet_wake)
        self._commands = CommandRing.create(self.config.command_slots, wake=command_wake)
        self._status = StatusBlock.create()
        self._stop = StopLine(context)
        self._process = context.Process(
            target=_driver_main,
            name=f"reachlab-driver-{self.config.name}",
            args=(
                self.config,
                self._packets.name,
                self._commands.name,
                self._status.name,
                packet_wake,
                command_wake,
                self._stop.child_end,
                os.getpid(),
            ),
            daemon=True,
        )
        self._process.start()
        self._stop.started()
        if wait_connected_s is not None:
            self.wait_connected(wait_connected_s)

    START_TIMEOUT_S = 60.0
    """How long the driver's process may take to start (spawn, imports) before it
    connects. Apart from ``wait_connected``'s timeout: on a busy machine, several
    trials starting at once take seconds to import, and that says nothing of the
    controller (docs/driver.md)."""

    def wait_connected(self, timeout_s: float) -> None:
        """Block until the first packet arrived (raises :class:`DriverError` on timeout).

        ``timeout_s`` counts from the moment the driver's process is running (its first
        status heartbeat), so a slow start on a loaded machine is not a silent controller.
        """
        assert self._packets is not None
        start_deadline = time.monotonic() + self.START_TIMEOUT_S
        while self.status().heartbeat_ns == 0:
            if self._packets.wait_newer(0, 0.05) > 0:
                return
            self._check_alive()
            if time.monotonic() > start_deadline:
                raise DriverError(
                    f"driver process {self.config.name} did not start within "
                    f"{self.START_TIMEOUT_S:g} s"
                )
        if self._packets.wait_newer(0, timeout_s) > 0:
            return
        status = self.status()
        self._check_alive()
        raise DriverError(
            f"no packet from {self.config.host}:{self.config.realtime_port} within "
            f"{timeout_s} s (link {status.link_state.name}: {status.last_error or 'no error'})"
        )

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the robot (``stopj``), stop the driver process and free shared memory."""
        if self._process is not None:
            assert self._stop is not None
            self._stop.stop()  # never blocks, even if the driver process was killed
            self._process.join(timeout_s)
            if self._process.is_alive():
                self._process.terminate()
                self._process.join(1.0)
            self._process = None
        for block in (self._packets, self._commands, self._status):
            if block is not None:
                block.close()
                block.unlink()
        self._packets = self._commands = self._status = None

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def _check_alive(self) -> None:
        if self._process is not None and not self._process.is_alive():
            raise DriverError(
                f"driver process {self.config.name} exited (code {self._process.exitcode})"
            )

    # --- sensing --------------------------------------------------------------------

    def wait_packet(self, timeout_s: float) -> PacketRecord | None:
        """The next packet newer than the last one returned, blocking up to ``timeout_s``.

        If the reader fell behind, this returns the newest packet (and skips the
        ones in between: use :meth:`packets_since` to see them all).
        """
        assert self._packets is not None
        seq = self._packets.wait_newer(self._last_seq, timeout_s)
        if seq <= self._last_seq:
            return None
        record = self._packets.read(seq)
        if record is not None:
            self._last_seq = record.seq
        return record

    def packets_since(self, after_seq: int) -> list[PacketRecord]:
        """Every packet still in the ring newer than ``after_seq``, in order."""
        assert self._packets is not None
        latest = self._packets.latest_seq()
        start = max(after_seq + 1, latest - self.config.packet_slots + 1)
        records = [self._packets.read(seq) for seq in range(start, latest + 1)]
        return [r for r in records if r is not None]

    def latest_packet(self) -> PacketRecord | None:
        assert self._packets is not None
        return self._packets.read_latest()

    def status(self) -> DriverStatus:
        assert self._status is not None
        return self._status.snapshot()

    # --- actuation ------------------------------------------------------------------

    def send(self, command: urscript.Command) -> int:
        """Hand the actuator a URScript command: a ``speedj``/``servoj`` becomes the
        repeated motion command, a ``stopj``/``movej`` is sent once and ends the
        repetition. The command validated itself when it was made (NaN or a value the
        controller refuses never got this far); its seq in the command ring is returned."""
        assert self._commands is not None, "start() the driver first"
        return self._commands.write(command)

    def unlock_protective_stop(self) -> int:
        """Ask the dashboard to release a protective stop (refused by UR within 5 s)."""
        assert self._commands is not None, "start() the driver first"
        return self._commands.write_unlock()


# =====================================================================================
# Driver-process side
# =====================================================================================


def _driver_main(
    config: DriverConfig,
    packet_ring_name: str,
    command_ring_name: str,
    status_name: str,
    packet_wake: WakeChannel,
    command_wake: WakeChannel,
    stop_event: object,
    parent_pid: int,
) -> None:
    driver = _Driver(
        config,
        PacketRing.attach(packet_ring_name, wake=packet_wake),
        CommandRing.attach(command_ring_name, wake=command_wake),
        StatusBlock.attach(status_name),
        command_wake,
        stop_event,
        parent_pid,
    )
    # Before the threads start, so that they inherit it.
    refusals = [pacing.apply_scheduling(config.cpus)]
    if config.realtime_priority is not None:
        refusals.append(pacing.realtime_process(config.realtime_priority))
    refused = "; ".join(r for r in refusals if r)
    if refused:
        driver.last_error = refused
    driver.run()


class _Driver:
    """The driver process's state and threads (see the module docstring)."""

    SUPERVISE_PERIOD_S = 0.05
    STATISTICS_PERIOD_S = 0.5

    def __init__(
        self,
        config: DriverConfig,
        packets: PacketRing,
        commands: CommandRing,
        status: StatusBlock,
        command_wake: WakeChannel,
        stop_event: object,
        parent_pid: int,
    ) -> None:
        self.config = config
        self.packets = packets
        self.commands = commands
        self.status_block = status
        self.command_wake = command_wake
        self.stop_event = stop_event
        self.parent_pid = parent_pid
        self.stopping = threading.Event()
        actuation_delay = config.actuation_delay
        delay_model = actuation_delay.build_delay(derive_seed(config.seed, "robot_actuation_delay"))
        # Slept before each send, or drawn per queued snapshot (delays/actuation.py).
        self.delay = delay_model if actuation_delay.sleeps else NoDelay()
        self.queue: ActuationQueue[CommandRecord] | None = (
            # The setup's cycle (else CB3's) until the driver has learnt it from the stream.
            ActuationQueue(
                delay_model, config.controller_cycle_s or protocol.CB3_CYCLE_S, repeats_in_queue
            )
            if actuation_delay.queues
            else None
        )
        self.actuator: ActuatorLogic[CommandRecord] = ActuatorLogic(
            config.actuation, int(config.watchdog_timeout_s * 1e9), self.queue
        )
        self.log = (
            TimingLogWriter(
                fresh_log_directory(Path(config.timing_log_dir), config.name),
                run_name=config.name,
                metadata={
                    "host": config.host,
                    "transport": config.transport.value,
                    "port": config.realtime_port
                    if config.transport is Transport.REALTIME
                    else config.rtde_port,
                    "actuation": config.actuation.value,
                    "actuation_delay": str(config.actuation_delay),
                    "watchdog_timeout_s": config.watchdog_timeout_s,
                },
            )
            if config.timing_log_dir
            else None
        )
        # Shared between the threads: the socket (sensor connects, actuator sends).
        self.socket_lock = threading.Lock()
        self.socket: socket.socket | None = None
        # The sensor tells the actuator about every packet.
        self.trigger = threading.Condition()
        self.trigger_packet_seq = 0
        self.trigger_packet_ns = 0
        self.trigger_command = False
        # Counters, published by the supervisor.
        self.link_state = LinkState.STARTING
        self.counters = dict.fromkeys(
            (
                "packets", "dropped", "late", "reconnects", "commands_sent",
                "commands_refused", "watchdog_stops", "framer_discarded_bytes",
            ),
            0,
        )  # fmt: skip
        self.layout_size = 0
        self.controller_cycle_s = 0.0
        self.last_error = ""
        self.send_latency_ns: list[int] = []
        self._formatted: tuple[CommandRecord | None, str] = (None, "")
        """The last command the actuator formatted, and its URScript line."""
        self.thread_failed = threading.Event()
        self._rtde: _RTDESetup  # set by each RTDE connection (transport="rtde")

    # --- supervisor -----------------------------------------------------------------

    def run(self) -> None:
        threads = [
            threading.Thread(target=self._guard(self._sensor_loop), name="sensor", daemon=True),
            threading.Thread(target=self._guard(self._actuator_loop), name="actuator", daemon=True),
        ]
        if self.config.actuation in (Actuation.IMMEDIATE, Actuation.ONCE):
            watch = self._guard(self._command_watch)
            threads.append(threading.Thread(target=watch, name="commands", daemon=True))
        if self.log is not None:
            self.log.start_background_flush()
        for thread in threads:
            thread.start()
        # Once running (so that connecting is not held up): the collector never again
        # re-scans the imported libraries while a packet waits.
        pacing.freeze_garbage()
        next_statistics = 0.0
        try:
            while True:
                stop = stop_requested(self.stop_event, self.SUPERVISE_PERIOD_S)  # type: ignore[arg-type]
                if os.getppid() != self.parent_pid:
                    self.last_error = "the RL process died"
                    break
                if stop:
                    break
                if self.thread_failed.is_set():
                    break
                now = time.monotonic()
                self._publish_status(statistics=now >= next_statistics)
                if now >= next_statistics:
                    next_statistics = now + self.STATISTICS_PERIOD_S
        finally:
            self._shutdown(threads)

    def _guard(self, loop):  # type: ignore[no-untyped-def]
        """Run a thread loop; a crash is reported and stops the whole driver."""

        def guarded() -> None:
            try:
                loop()
            except Exception as error:  # the supervisor stops the robot and exits
                self.last_error = f"{threading.current_thread().name} thread failed: {error!r}"
                self.link_state = LinkState.FAILED
                self.thread_failed.set()

        return guarded

    def _shutdown(self, threads: list[threading.Thread]) -> None:
        self.stopping.set()
        with self.trigger:
            self.trigger.notify_all()
        # Leave the robot stopped before letting go of it.
        self._send_line(
            urscript.stopj(self.config.stop_deceleration_rad_s2), CommandKind.STOPJ, 0, 0, 0,
            SendTrigger.SHUTDOWN,
        )  # fmt: skip
        for thread in threads:
            thread.join(timeout=2.0)
        with self.socket_lock:
            if self.socket is not None:
                with contextlib.suppress(OSError):
                    self.socket.shutdown(socket.SHUT_RDWR)
                self.socket.close()
                self.socket = None
        if self.link_state is not LinkState.FAILED:
            self.link_state = LinkState.STOPPED
        self._publish_status(statistics=True)
        if self.log is not None:
            self.log.close()
        for block in (self.packets, self.commands, self.status_block):
            block.close()

    def _publish_status(self, statistics: bool) -> None:
        fields: dict[str, object] = {
            "link_state": self.link_state,
            "packets_received": self.counters["packets"],
            "packets_dropped": self.counters["dropped"],
            "packets_late": self.counters["late"],
            "reconnects": self.counters["reconnects"],
            "commands_sent": self.counters["commands_sent"],
            "commands_refused": self.counters["commands_refused"],
            "watchdog_stops": self.counters["watchdog_stops"],
            "layout_size": self.layout_size,
            "controller_cycle_s": self.controller_cycle_s,
            "cpu_s": time.process_time(),
            "last_error": self.last_error,
            "heartbeat_ns": time.monotonic_ns(),
        }
        if statistics:
            _, arrival_ns, _ = self.packets.arrivals(10_000)
            if len(arrival_ns) > 2:
                gaps_ms = np.diff(arrival_ns) / 1e6
                p = np.percentile(gaps_ms, [5, 25, 50, 75, 95, 99])
                fields.update(
                    interarrival_p5_ms=p[0], interarrival_p25_ms=p[1], interarrival_p50_ms=p[2],
                    interarrival_p75_ms=p[3], interarrival_p95_ms=p[4], interarrival_p99_ms=p[5],
                    interarrival_max_ms=float(gaps_ms.max()),
                )  # fmt: skip
            latencies = self.send_latency_ns[-10_000:]
            if latencies:
                p50, p99 = np.percentile(np.array(latencies) / 1e6, [50, 99])
                fields.update(send_latency_p50_ms=p50, send_latency_p99_ms=p99)
            del self.send_latency_ns[:-10_000]
        self.status_block.update(**fields)

    # --- sensor thread --------------------------------------------------------------

    def _sensor_loop(self) -> None:
        backoff = self.config.reconnect_initial_s
        first_connection = True
        while not self.stopping.is_set():
            self.link_state = LinkState.CONNECTING
            try:
                state_socket, command_socket = self._connect()
            except (OSError, rtde.RTDEProtocolError, DriverError) as error:
                self.last_error = str(error)
                self.link_state = LinkState.DISCONNECTED
                self.stopping.wait(backoff)
                backoff = min(backoff * 2, self.config.reconnect_max_s)
                continue
            with self.socket_lock:
                self.socket = command_socket
            if not first_connection:
                self.counters["reconnects"] += 1
            first_connection = False
            try:
                if self._stream(state_socket, command_socket):
                    backoff = self.config.reconnect_initial_s  # it worked for a while
            finally:
                with self.socket_lock:
                    self.socket = None
                for sock in {state_socket, command_socket}:
                    sock.close()
            if not self.stopping.is_set():
                self.link_state = LinkState.DISCONNECTED
                self.stopping.wait(backoff)
                backoff = min(backoff * 2, self.config.reconnect_max_s)

    def _open(self, port: int) -> socket.socket:
        config = self.config
        try:
            sock = socket.create_connection((config.host, port), config.connect_timeout_s)
        except OSError as error:
            raise OSError(f"connect {config.host}:{port}: {error}") from error
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(config.packet_timeout_s)
        return sock

    def _connect(self) -> tuple[socket.socket, socket.socket]:
        """The socket state arrives on and the one commands leave by (the same one on
        the real-time interface)."""
        if self.config.transport is Transport.REALTIME:
            sock = self._open(self.config.realtime_port)
            return sock, sock
        state = self._open(self.config.rtde_port)
        try:
            self._rtde = _RTDESetup.negotiate(state, self.config)
            commands = self._open(self.config.script_port)
        except BaseException:
            state.close()
            raise
        return state, commands

    def _stream(self, sock: socket.socket, command_socket: socket.socket) -> bool:
        """Read state until the connection fails; True if any packet arrived."""
        publisher = _PacketPublisher(self)
        if self.config.transport is Transport.RTDE:
            publisher.controller_cycle_s = self.controller_cycle_s = 1.0 / self._rtde.frequency_hz
            if self.queue is not None:
                self.queue.set_packet_period(self.controller_cycle_s)
            return self._stream_rtde(sock, command_socket, publisher)
        framer = protocol.StreamFramer(self.config.packet_sizes)
        # One blocking read per packet into a buffer allocated once: the receive
        # timeout is the socket's own (SO_RCVTIMEO), so no poll() precedes the read,
        # and a chunk that is exactly one packet (the healthy case) is published
        # straight from the buffer. Measured in docs/driver.md.
        _use_kernel_timeouts(sock, self.config.packet_timeout_s)
        buffer = bytearray(_RECEIVE_BYTES)
        view = memoryview(buffer)
        while not self.stopping.is_set():
            size = self._receive_into(sock, buffer)
            if size is None:
                return publisher.got_any
            arrival_ns = time.monotonic_ns()
            chunk = view[:size]
            if framer.take_whole(chunk):
                publisher.publish(chunk, arrival_ns)
                continue
            packets = framer.feed(chunk)
            self.counters["framer_discarded_bytes"] = framer.stats.discarded_bytes
            for packet in packets:
                publisher.publish(packet, arrival_ns)
        return publisher.got_any

    def _receive_into(self, sock: socket.socket, buffer: bytearray) -> int | None:
        """Read the next bytes from the controller into ``buffer``; their count, or
        None (with the reason) if the connection is lost."""
        try:
            size = sock.recv_into(buffer)
        except (BlockingIOError, TimeoutError):  # SO_RCVTIMEO ran out
            self.last_error = f"no data for {self.config.packet_timeout_s} s"
            return None
        except OSError as error:
            self.last_error = f"receive failed: {error}"
            return None
        if not size:
            self.last_error = "the controller closed the connection"
            return None
        return size

    def _receive(self, sock: socket.socket) -> bytes | None:
        """The next bytes from the controller, or None (with the reason) if the
        connection is lost."""
        try:
            data = sock.recv(65536)
        except TimeoutError:
            self.last_error = f"no data for {self.config.packet_timeout_s} s"
            return None
        except OSError as error:
            self.last_error = f"receive failed: {error}"
            return None
        if not data:
            self.last_error = "the controller closed the connection"
            return None
        return data

    def _stream_rtde(
        self, sock: socket.socket, command_socket: socket.socket, publisher: _PacketPublisher
    ) -> bool:
        setup = self._rtde
        reader = setup.reader
        self._take_rtde(setup, setup.early, time.monotonic_ns(), publisher)
        # The script socket is the secondary interface: it streams robot state at
        # 10 Hz, which is read and dropped so that its buffers never fill.
        watched = selectors.DefaultSelector()
        watched.register(sock, selectors.EVENT_READ, "state")
        watched.register(command_socket, selectors.EVENT_READ, "commands")
        try:
            while not self.stopping.is_set():
                ready = watched.select(self.config.packet_timeout_s)
                if not ready:
                    self.last_error = f"no data for {self.config.packet_timeout_s} s"
                    return publisher.got_any
                for key, _ in ready:
                    data = self._receive(key.fileobj)  # type: ignore[arg-type]
                    if data is None:
                        return publisher.got_any
                    if key.data != "state":
                        continue
                    arrival_ns = time.monotonic_ns()
                    try:
                        messages = reader.feed(data)
                    except rtde.RTDEProtocolError as error:
                        self.last_error = f"RTDE stream broken: {error}"
                        return publisher.got_any
                    self._take_rtde(setup, messages, arrival_ns, publisher)
        finally:
            watched.close()
        return publisher.got_any

    def _take_rtde(
        self, setup: _RTDESetup, messages: list[tuple[int, bytes]], arrival_ns: int,
        publisher: _PacketPublisher,
    ) -> None:  # fmt: skip
        for kind, payload in messages:
            if kind == rtde.Command.DATA_PACKAGE and payload[:1] == setup.recipe_id:
                publisher.publish(setup.builder.build(payload), arrival_ns)
            elif kind == rtde.Command.TEXT_MESSAGE:
                with contextlib.suppress(rtde.RTDEProtocolError):  # a garbled text: no news
                    text, _, _ = rtde.decode_text_message(payload, rtde.PROTOCOL_VERSION)
                    self.last_error = f"RTDE: {text}"

    # --- actuator thread ------------------------------------------------------------

    def _command_watch(self) -> None:
        """``actuation="immediate"``: wake the actuator as soon as a command is written."""
        while not self.stopping.is_set():
            if self.command_wake.wait(0.1):
                with self.trigger:
                    self.trigger_command = True
                    self.trigger.notify()

    def _actuator_loop(self) -> None:
        seen_packet = 0
        seen_command = 0
        logic = self.actuator
        stop_line = urscript.stopj(self.config.stop_deceleration_rad_s2)
        while not self.stopping.is_set():
            with self.trigger:
                if self.trigger_packet_seq == seen_packet and not self.trigger_command:
                    self.trigger.wait(timeout=0.1)
                on_packet = self.trigger_packet_seq != seen_packet
                seen_packet = self.trigger_packet_seq
                trigger_ns = self.trigger_packet_ns
                on_command = self.trigger_command
                self.trigger_command = False
            if self.stopping.is_set():
                return
            new, _lost = self.commands.read_since(seen_command)
            if new:
                seen_command = new[-1].seq
            # Woken at least every 0.1 s, so the watchdog looks often enough.
            actions = logic.wake(
                new, on_packet, on_command, trigger_ns, time.monotonic_ns(), packet=seen_packet
            )
            for command, trigger, since_ns in actions:
                if trigger is UNLOCK:
                    threading.Thread(target=self._unlock, name="unlock", daemon=True).start()
                elif trigger is SendTrigger.WATCHDOG:
                    self.counters["watchdog_stops"] += 1
                    self._send_line(
                        stop_line, CommandKind.STOPJ, command.seq, command.write_ns, since_ns,
                        SendTrigger.WATCHDOG,
                    )  # fmt: skip
                else:
                    self._send_command(command, trigger, since_ns)

    def _send_command(self, command: CommandRecord, trigger: SendTrigger, trigger_ns: int) -> None:
        formatted, line = self._formatted
        if formatted is not command:
            # A repeated command is formatted once (tens of µs of Python per packet).
            try:
                line = command.to_urscript()
            except (ValueError, urscript.URScriptError) as error:
                # The ring validates on write; this is the last defence before the wire.
                self.counters["commands_refused"] += 1
                self.last_error = f"command {command.seq} refused: {error}"
                return
            self._formatted = (command, line)
        self._send_line(line, command.kind, command.seq, command.write_ns, trigger_ns, trigger)

    def _send_line(
        self, line: str, kind: int, seq: int, write_ns: int, trigger_ns: int,
        trigger: SendTrigger,
    ) -> None:  # fmt: skip
        delay_s = self.delay.sample()
        if delay_s > 0:
            _precise_sleep(delay_s)
        with self.socket_lock:
            sock = self.socket
            if sock is None:
                return
            try:
                sock.sendall(line.encode("ascii"))
            except OSError as error:
                self.last_error = f"send failed: {error}"
                return
        sent_ns = time.monotonic_ns()
        self.counters["commands_sent"] += 1
        if trigger_ns:
            self.send_latency_ns.append(sent_ns - trigger_ns)
        if self.log is not None:
            delay_ns = round(delay_s * 1e9)
            self.log.add_send(
                seq, int(kind), int(trigger), write_ns, trigger_ns, delay_ns, sent_ns
            )

    def _unlock(self) -> None:
        try:
            with DashboardClient(self.config.host, self.config.dashboard_port) as dashboard:
                if not dashboard.unlock_protective_stop():
                    self.last_error = "protective stop unlock refused (within 5 s of the stop)"
        except DashboardError as error:
            self.last_error = f"dashboard: {error}"


class _PacketPublisher:
    """Per connection: checks each packet's timing and publishes it to the ring."""

    def __init__(self, driver: _Driver) -> None:
        self.driver = driver
        self.controller_cycle_s = driver.controller_cycle_s
        self.previous_time: float | None = None
        self.cycle_samples: list[float] = []
        self.fastest_offset = math.inf
        self.got_any = False
        # A connection after the first: its first packet says so (the gap before it is
        # the time the link was down, not an inter-arrival time).
        self.first_flags = PacketFlag.RECONNECTED if driver.counters["reconnects"] else 0

    def publish(self, packet: bytes | memoryview, arrival_ns: int) -> None:
        driver = self.driver
        controller_time = _TIME.unpack_from(packet, 4)[0]
        flags = self.first_flags
        self.first_flags = 0
        dropped = 0
        if self.previous_time is not None:
            step = controller_time - self.previous_time
            if not self.controller_cycle_s and step > 0:
                self.cycle_samples.append(step)
                if len(self.cycle_samples) >= 5:
                    cycle = _nominal_cycle(self.cycle_samples)
                    self.controller_cycle_s = driver.controller_cycle_s = cycle
                    if driver.queue is not None:
                        driver.queue.set_packet_period(self.controller_cycle_s)
            if self.controller_cycle_s and step > 1.5 * self.controller_cycle_s:
                dropped = round(step / self.controller_cycle_s) - 1
                flags |= PacketFlag.DROPPED_BEFORE
        self.previous_time = controller_time
        # Late: slower than the fastest path seen between controller and us.
        offset = arrival_ns / 1e9 - controller_time
        self.fastest_offset = min(self.fastest_offset, offset)
        late = driver.config.late_threshold_s
        threshold = late if late is not None else 0.5 * self.controller_cycle_s
        if self.controller_cycle_s and offset - self.fastest_offset > threshold:
            flags |= PacketFlag.LATE
            driver.counters["late"] += 1
        seq = driver.packets.write(packet, arrival_ns, controller_time, int(flags))
        driver.counters["packets"] += 1
        driver.counters["dropped"] += dropped
        driver.layout_size = len(packet)
        if driver.log is not None:
            driver.log.add_packet(seq, arrival_ns, controller_time, dropped, int(flags))
        with driver.trigger:
            driver.trigger_packet_seq = seq
            driver.trigger_packet_ns = arrival_ns
            driver.trigger.notify()
        self.got_any = True
        driver.link_state = LinkState.CONNECTED


@dataclass
class _RTDESetup:
    """A negotiated RTDE connection: its recipe and how to turn packages into packets."""

    reader: rtde.MessageReader
    early: list[tuple[int, bytes]]
    """Messages that came in the same read as the start's answer (the first data)."""
    recipe_id: bytes
    frequency_hz: float
    builder: rtde.PacketBuilder

    @classmethod
    def negotiate(cls, sock: socket.socket, config: DriverConfig) -> _RTDESetup:
        """Version 2, the controller's version, an output recipe, start. Raises
        DriverError naming what the controller refused."""
        reader = rtde.MessageReader()
        early: list[tuple[int, bytes]] = []

        def ask(request: bytes, kind: int) -> bytes:
            sock.sendall(request)
            deadline = time.monotonic() + config.connect_timeout_s
            while time.monotonic() < deadline:
                data = sock.recv(65536)
                if not data:
                    raise DriverError("the controller closed the RTDE connection")
                messages = reader.feed(data)
                for index, (got, payload) in enumerate(messages):
                    if got == kind:
                        early[:] = messages[index + 1 :]
                        return payload
            raise DriverError(f"no answer to RTDE request {chr(kind)!r}")

        where = f"RTDE at {config.host}:{config.rtde_port}"
        if ask(rtde.encode_protocol_request(2), rtde.Command.REQUEST_PROTOCOL_VERSION) != b"\x01":
            raise DriverError(f"{where} refused protocol version 2")
        major, minor, _, _ = struct.unpack(
            ">IIII", ask(rtde.message(rtde.Command.GET_URCONTROL_VERSION),
                         rtde.Command.GET_URCONTROL_VERSION),
        )  # fmt: skip
        try:
            layout = protocol.layout_for_version(f"{major}.{minor}")
        except ValueError as error:
            raise DriverError(f"{where}: controller {major}.{minor}: {error}") from error
        frequency = config.rtde_frequency_hz or rtde.max_frequency_hz(major)
        names = list(rtde.DRIVER_RECIPE)
        for _attempt in range(2):  # once more without what this software lacks
            reply = ask(rtde.encode_setup_outputs(frequency, names),
                        rtde.Command.CONTROL_PACKAGE_SETUP_OUTPUTS)  # fmt: skip
            recipe_id, types = rtde.decode_setup_reply(reply)
            missing = [n for n, t in zip(names, types, strict=False) if t == rtde.NOT_FOUND]
            if recipe_id and not missing:
                break
            lacking = [n for n in missing if n in _RTDE_REQUIRED]
            if lacking or not missing:
                raise DriverError(
                    f"{where} refused the output recipe at {frequency:g} Hz"
                    + (f": it lacks {lacking}" if lacking else "")
                )
            names = [n for n in names if n not in missing]
        else:
            raise DriverError(f"{where} refused the output recipe at {frequency:g} Hz")
        if ask(rtde.message(rtde.Command.CONTROL_PACKAGE_START),
               rtde.Command.CONTROL_PACKAGE_START) != b"\x01":  # fmt: skip
            raise DriverError(f"{where} refused to start synchronizing")
        recipe = rtde.Recipe(recipe_id, tuple(names), tuple(types))
        builder = rtde.PacketBuilder(recipe, layout)
        return cls(reader, early, bytes((recipe_id,)), frequency, builder)


def _use_kernel_timeouts(sock: socket.socket, timeout_s: float) -> None:
    """Make ``sock`` blocking with the kernel's receive and send timeouts.

    Python implements ``settimeout`` with a ``poll()`` before every read; the
    kernel's ``SO_RCVTIMEO`` gives the same timeout in the read itself (a read that
    times out raises ``BlockingIOError``), one system call and one wake-up fewer per
    packet (11 µs at the median, measured in docs/driver.md).
    """
    seconds = int(timeout_s)
    timeval = _TIMEVAL.pack(seconds, int((timeout_s - seconds) * 1e6))
    sock.settimeout(None)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, timeval)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, timeval)


def _nominal_cycle(samples: list[float]) -> float:
    """The controller cycle (2 or 8 ms) from observed controller-time steps."""
    median = float(np.median(samples))
    return min(protocol.CONTROLLER_CYCLES_S, key=lambda cycle: abs(cycle - median))


def _precise_sleep(duration_s: float) -> None:
    """Sleep, then wait out the last 200 µs yielding the interpreter on every turn
    (``time.sleep`` alone overshoots by ~50-100 µs; a plain spin would hold the GIL
    against the sensor thread)."""
    deadline = time.perf_counter() + duration_s
    coarse = duration_s - 0.0002
    if coarse > 0:
        time.sleep(coarse)
    while time.perf_counter() < deadline:
        time.sleep(0)


__all__ = ["DriverConfig", "DriverError", "RobotDriver"]
