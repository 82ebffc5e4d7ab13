"""The wall clock's robot port: the runtimes of :mod:`reachlab.runtime.core` over the driver.

:class:`DriverPort` gives a runtime the robot as the robot communication process
(:class:`~reachlab.driver.process.RobotDriver`) sees it, in real time: packets from
the driver's shared-memory ring, commands into its command ring, waits on
``time.monotonic_ns``. With a concurrent runtime it runs the *environment thread*:
a real thread that wakes on every packet, publishes it to the agent side and calls
the runtime's update. :class:`~reachlab.runtime.factory.RuntimeFactory` builds the
runtimes on it.
"""

from __future__ import annotations

import struct
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from reachlab import pacing
from reachlab.driver.modes import PacketFlag
from reachlab.driver.process import RobotDriver
from reachlab.runtime.core import RobotPort, RobotState
from reachlab.ur import protocol, urscript

_DROPPED_BEFORE = int(PacketFlag.DROPPED_BEFORE)  # a plain int: read for every packet
_SWITCH_INTERVAL_S = 0.0005
"""Longer than the deadline spin (:data:`reachlab.pacing.SPIN_NS`), so no Python thread
preempts a spinning step, and short enough that the environment thread gets the
interpreter within a fraction of a cycle while the agent computes."""
_POLL_S = 0.1
_QUIET_BEFORE_NS = pacing.SPIN_NS + 200_000
"""The environment thread leaves the interpreter to the step from this long before its
deadline (the step's spin, and its wake-up from the sleep before the spin) ..."""
_QUIET_AFTER_NS = 300_000
"""... to this long after it (the step's own work after the deadline: the observation,
reward and info), so that a packet arriving then does not make the step wait for the
interpreter (docs/task.md, "Measured")."""
_PERIOD_WAIT_S = 2.0

# Every layout starts with the same fields (later software appends), so the task's
# fields sit at the same offsets in all six: q_target ... qd_actual are 42 doubles
# from byte 12 on, read as one block; safety_mode is further on.
_FIRST = protocol.layout_for_version("3.0")
_JOINTS_OFFSET = _FIRST.field("q_target").offset
_BLOCK_DOUBLES = (_FIRST.field("qd_actual").offset + 48 - _JOINTS_OFFSET) // 8
_Q_TARGET, _QD_TARGET = slice(0, 6), slice(6, 12)
_Q_ACTUAL, _QD_ACTUAL = slice(30, 36), slice(36, 42)
_SAFETY_MODE = struct.Struct(">d")
_SAFETY_MODE_OFFSET = _FIRST.field("safety_mode").offset
assert all(  # the claim above, for every layout
    [layout.field(name).offset for name in ("q_target", "qd_target", "q_actual", "qd_actual")]
    == [_JOINTS_OFFSET + 8 * s.start for s in (_Q_TARGET, _QD_TARGET, _Q_ACTUAL, _QD_ACTUAL)]
    and layout.field("safety_mode").offset == _SAFETY_MODE_OFFSET
    for layout in protocol.LAYOUTS.values()
)


def state_from_record(record) -> RobotState:  # type: ignore[no-untyped-def]
    """The task's view of one packet record from the driver's ring.

    Reads only the fields the task uses (one conversion of 42 doubles, ~4 µs, where
    unpacking the whole packet takes ~23 µs): it runs for every packet.
    """
    data = record.data
    joints = np.frombuffer(data, ">f8", _BLOCK_DOUBLES, _JOINTS_OFFSET).astype(np.float64)
    return RobotState(
        record.seq,
        record.arrival_ns,
        record.controller_time_s,
        joints[_Q_ACTUAL],
        joints[_QD_ACTUAL],
        joints[_Q_TARGET],
        joints[_QD_TARGET],
        int(_SAFETY_MODE.unpack_from(data, _SAFETY_MODE_OFFSET)[0]),
        bool(record.flags & _DROPPED_BEFORE),
    )


class DriverPort(RobotPort):
    """A robot reached through a started :class:`RobotDriver`, on the wall clock.

    With ``realtime_priority``, the environment thread runs with ``SCHED_FIFO`` at that
    priority, and so does the agent's thread from its first wait on the robot until the
    learner's update (:meth:`pause_for_update`): what it computes in between (the policy,
    ~1 ms) is short, an update is seconds of work no deadline waits for
    (docs/task.md, "Real-time priority")."""

    def __init__(self, driver: RobotDriver, realtime_priority: int | None = None) -> None:
        self.driver = driver
        self.realtime_priority = realtime_priority
        self._agent_thread: int | None = None  # the thread raised to realtime_priority
        self._refusal_told = False
        self._latest: RobotState | None = None
        # With an environment thread, it is the driver's only blocking reader and the
        # agent side waits for the states it publishes.
        self._new_state = threading.Condition()
        self._thread: threading.Thread | None = None
        self._running = False
        self._failure: BaseException | None = None
        self._quiet_window = (0, 0)  # (start, end) in monotonic ns: see _QUIET_BEFORE_NS

    # --- clock ----------------------------------------------------------------------

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def wait_until_ns(self, deadline_ns: int) -> None:
        """Sleep until shortly before the deadline, then spin the rest
        (:func:`reachlab.pacing.sleep_until_ns`).

        The spin holds the interpreter, so the environment thread cannot delay the
        step's return; the step's observation is still the newest packet, because
        :meth:`latest_state` reads it from the driver's ring, not from the thread.
        Around the deadline the environment thread defers its work on a packet
        (:meth:`_environment_loop`), so the step does not wait for the interpreter.
        """
        self._quiet_window = (deadline_ns - _QUIET_BEFORE_NS, deadline_ns + _QUIET_AFTER_NS)
        if self.realtime_priority is not None and self._agent_thread is None:
            self._raise_agent_thread()
        pacing.sleep_until_ns(deadline_ns)

    # --- real-time priority ---------------------------------------------------------

    def _apply_priority(self) -> None:
        refused = pacing.apply_scheduling(realtime_priority=self.realtime_priority)
        if refused and not self._refusal_told:
            self._refusal_told = True
            print(f"reachlab: {refused}; running on the normal scheduler", file=sys.stderr)

    def _raise_agent_thread(self) -> None:
        self._agent_thread = threading.get_ident()
        self._apply_priority()

    def pause_for_update(self) -> None:
        """The learner updates: the agent's thread returns to the normal scheduler until
        it waits on the robot again."""
        if self._agent_thread == threading.get_ident():
            pacing.leave_realtime()
            self._agent_thread = None

    # --- packets --------------------------------------------------------------------

    def next_state(self, timeout_s: float) -> RobotState | None:
        if self.realtime_priority is not None and self._agent_thread is None:
            self._raise_agent_thread()
        if self._thread is None:
            record = self.driver.wait_packet(timeout_s)
            if record is None:
                return None
            self._latest = state_from_record(record)
            return self._latest
        if self._failure is not None:
            raise RuntimeError("the environment thread failed") from self._failure
        with self._new_state:
            seen = self._latest.seq if self._latest is not None else 0
            self._new_state.wait_for(
                lambda: self._latest is not None and self._latest.seq > seen, timeout_s
            )
            state = self._latest
        if state is None or state.seq <= seen:
            return None
        return state

    def latest_state(self) -> RobotState | None:
        """The newest packet in the driver's ring: what the RL process can see now
        (as in simulated time), even if the environment thread has not woken for it yet."""
        record = self.driver.latest_packet()
        if record is None:
            return self._latest
        latest = self._latest
        if latest is not None and latest.seq == record.seq:
            return latest
        return state_from_record(record)

    def dropped_packets(self) -> int:
        return self.driver.status().packets_dropped

    def packet_period_ns(self) -> int:
        # The driver tells the cycle from the stream's first packets; its status
        # shows it within one supervisor period (50 ms) of the sixth packet.
        deadline = time.monotonic() + _PERIOD_WAIT_S
        while not (cycle_s := self.driver.status().controller_cycle_s) > 0:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the driver does not know the controller's cycle after {_PERIOD_WAIT_S} s "
                    f"({self.unavailable_reason()})"
                )
            time.sleep(0.01)
        return round(cycle_s * 1e9)

    def unavailable_reason(self) -> str:
        status = self.driver.status()
        return f"link {status.link_state.name}: {status.last_error or 'no error'}"

    # --- commands -------------------------------------------------------------------

    def send(self, command: urscript.Command) -> None:
        self.driver.send(command)

    def unlock_protective_stop(self) -> None:
        self.driver.unlock_protective_stop()

    # --- environment thread ---------------------------------------------------------

    def run_environment(self, update: Callable[[RobotState], None]) -> None:
        if self._thread is not None:
            raise RuntimeError("this port already runs an environment thread")
        # The environment thread must get the interpreter within a fraction of a cycle
        # while the agent computes in Python (CPython's default switch interval is 5 ms).
        if sys.getswitchinterval() > _SWITCH_INTERVAL_S:
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
        self._running = True
        self._thread = threading.Thread(
            target=self._environment_loop, args=(update,), name="environment", daemon=True
        )
        self._thread.start()

    def _environment_loop(self, update: Callable[[RobotState], None]) -> None:
        if self.realtime_priority is not None:
            self._apply_priority()
        try:
            while self._running:
                record = self.driver.wait_packet(_POLL_S)
                if record is None:
                    continue
                state = state_from_record(record)
                with self._new_state:
                    self._latest = state
                    self._new_state.notify_all()
                # A packet just before a step's deadline: its state is published (the
                # step observes it), its environment work waits until the step has
                # returned. That costs nothing: a command computed now goes out with
                # the next packet either way (the driver sends on each packet's arrival).
                start, end = self._quiet_window
                now = time.monotonic_ns()
                if start <= now < end:
                    time.sleep((end - now) / 1e9)
                update(state)
        except BaseException as error:  # surfaced to the agent at its next wait
            self._failure = error

    def close(self) -> None:
        self.pause_for_update()  # the agent's thread (if it closes) leaves real-time priority
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)


__all__ = ["DriverPort", "state_from_record"]
