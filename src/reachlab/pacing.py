"""Meeting wall-clock deadlines precisely, and the OS settings that keep a hot loop on time.

Every real-time loop of reachlab (the simulated controller's cycle thread, the agent's
action-cycle deadline, the driver's sensor thread) uses these helpers, so there is one
way to wait for a deadline and one set of process settings:

- :func:`sleep_until_ns`: sleep until shortly before a deadline on
  ``time.monotonic_ns()``, then spin the rest. The spin holds the interpreter (no
  ``sleep(0)``): a spin shorter than the switch interval cannot be preempted by
  another Python thread, so the deadline is met even when a thread of the same
  process has work at that moment (measured: docs/task.md, "Measured").
- :func:`tighten_timer_slack`: Linux lets a sleeping thread's timer fire up to its
  *timer slack* late (50 µs by default) so that wake-ups can be batched; a pacing
  thread asks for 1 µs instead, which halves ``time.sleep``'s median overshoot
  (81 → 33 µs measured on the project's 2-core machine).
- :func:`freeze_garbage`: collect once and move every object alive now to the
  collector's permanent generation (``gc.freeze()``), so a later full collection
  never re-scans the imported libraries (tens of thousands of objects, milliseconds
  of a held interpreter) in the middle of a cycle.
- :func:`apply_scheduling`: optional CPU affinity and real-time (``SCHED_FIFO``)
  priority of the calling thread, where the OS permits; off by default everywhere.
  :func:`leave_realtime` returns a thread to the normal scheduler (the agent's thread
  while the learner updates: docs/task.md, "Real-time priority").
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import threading
import time
from collections.abc import Iterable

SPIN_NS = 300_000
"""The last stretch before a deadline is spun, not slept. It covers ``time.sleep``'s
overshoot (33 µs median, a few hundred µs under load with a tight timer slack) and
one packet's work of another thread that may hold the interpreter when the sleep
ends; it stays below the 0.5 ms switch interval the real-time runtimes set, so the
spin itself is never preempted by a Python thread."""

TIMER_SLACK_NS = 1_000
_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30
_thread_state = threading.local()
_libc: ctypes.CDLL | None = None


def _c_library() -> ctypes.CDLL | None:
    global _libc
    if _libc is None:
        try:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        except OSError:
            return None
    return _libc


def tighten_timer_slack(slack_ns: int = TIMER_SLACK_NS) -> bool:
    """Set the calling thread's timer slack (Linux ``prctl``); False where unsupported.

    Threads it starts afterwards inherit the setting. Cheap to call again: each
    thread asks the kernel once.
    """
    if getattr(_thread_state, "slack_ns", None) == slack_ns:
        return True
    libc = _c_library()
    if libc is None or not hasattr(libc, "prctl"):
        return False
    if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
        return False
    _thread_state.slack_ns = slack_ns
    return True


def timer_slack_ns() -> int | None:
    """The calling thread's timer slack (None where it cannot be read)."""
    libc = _c_library()
    if libc is None or not hasattr(libc, "prctl"):
        return None
    value = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return None if value < 0 else int(value)


def sleep_until_ns(deadline_ns: int, spin_ns: int = SPIN_NS) -> int:
    """Return at ``deadline_ns`` on ``time.monotonic_ns()``; returns the time it returned.

    Sleeps (with this thread's timer slack tightened) until ``spin_ns`` before the
    deadline, then spins. Returns at once if the deadline has passed.
    """
    tighten_timer_slack()
    now = time.monotonic_ns()
    remaining = deadline_ns - now
    if remaining > spin_ns:
        time.sleep((remaining - spin_ns) / 1e9)
        now = time.monotonic_ns()
    while now < deadline_ns:
        now = time.monotonic_ns()
    return now


def freeze_garbage() -> None:
    """Collect, then exempt every object alive now from later collections (``gc.freeze``).

    For a process that owns a hot loop (the driver, the simulated controller) or a
    real-time environment: objects created later are still collected as usual.
    """
    gc.collect()
    gc.freeze()


def apply_scheduling(
    cpus: Iterable[int] | None = None, realtime_priority: int | None = None
) -> str:
    """Pin the calling thread to ``cpus`` and/or give it ``SCHED_FIFO`` priority.

    Both are optional (None leaves the OS's choice). Returns "" on success, or why a
    setting was refused (not permitted, not supported): the caller reports it and
    runs on without it.
    """
    problems: list[str] = []
    if cpus is not None:
        wanted = set(cpus)
        try:
            os.sched_setaffinity(0, wanted)
        except (OSError, AttributeError, ValueError) as error:
            problems.append(f"CPU affinity {sorted(wanted)} refused: {error}")
    if realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime_priority))
        except (OSError, AttributeError, ValueError) as error:
            problems.append(f"SCHED_FIFO priority {realtime_priority} refused: {error}")
    return "; ".join(problems)


def realtime_process(realtime_priority: int) -> str:
    """Give every thread of this process ``SCHED_FIFO`` at ``realtime_priority``: the
    calling one (threads it starts later inherit it) and those already running (the
    thread pools numerical libraries start at import). For a process that *is* the 8 ms
    path, such as the simulated UR5. Returns "" or why it was refused, as
    :func:`apply_scheduling`."""
    refused = apply_scheduling(realtime_priority=realtime_priority)
    if refused:
        return refused
    with contextlib.suppress(OSError):
        for task in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):  # a thread that has just ended
                os.sched_setscheduler(
                    int(task), os.SCHED_FIFO, os.sched_param(realtime_priority)
                )
    return ""


def leave_realtime() -> None:
    """Return the calling thread to the normal scheduler (``SCHED_OTHER``), e.g. after
    :func:`apply_scheduling` gave it ``SCHED_FIFO``. Never fails: a thread that was not
    real-time stays as it was."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def check_scheduling(cpus: Iterable[int] | None, realtime_priority: int | None, owner: str) -> None:
    """Raise ValueError naming ``owner`` if the settings can never be valid here."""
    if cpus is not None:
        cpu_list = list(cpus)
        if not cpu_list or any(not isinstance(c, int) or c < 0 for c in cpu_list):
            raise ValueError(f"{owner}: cpus must be non-negative CPU numbers, got {cpu_list!r}")
        available = os.cpu_count() or 1
        if max(cpu_list) >= available:
            raise ValueError(f"{owner}: cpus {cpu_list} name a CPU beyond the {available} here")
    if realtime_priority is not None and (problem := priority_problem(realtime_priority)):
        raise ValueError(f"{owner}: realtime_priority {problem}")


def priority_problem(realtime_priority: object) -> str:
    """"" if ``realtime_priority`` is a ``SCHED_FIFO`` priority this OS has, else what is
    wrong with it ("must be an integer in [1, 99], got 0")."""
    low = os.sched_get_priority_min(os.SCHED_FIFO)
    high = os.sched_get_priority_max(os.SCHED_FIFO)
    if type(realtime_priority) is not int or not low <= realtime_priority <= high:
        return f"must be an integer in [{low}, {high}], got {realtime_priority!r}"
    return ""


__all__ = [
    "SPIN_NS",
    "apply_scheduling",
    "check_scheduling",
    "freeze_garbage",
    "leave_realtime",
    "priority_problem",
    "realtime_process",
    "sleep_until_ns",
    "tighten_timer_slack",
    "timer_slack_ns",
]
