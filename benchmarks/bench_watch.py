"""Does watching a real-time run change its timing? The achieved action cycle with and
without the live page open in a browser.

Runs ``reachlab train --clock real`` (the simulated UR5 over TCP, in real time) several
times, alternately alone and with ``--watch`` and a headless Chromium showing the page
(curves, timing, and the arm view rendering a few frames a second), and reads each run's
step log: the error of the achieved action cycle, |achieved − nominal| per step (the
first step of an episode, whose cycle is nominal by definition, left out), and its p99.
It prints every run, the mean per condition, and the run-to-run noise within each
condition (the range and the standard deviation of the p99 across its runs): watching
costs nothing measurable when the difference of the means is within that noise.

    .venv/bin/python benchmarks/bench_watch.py [--pairs 3] [--steps 1000] [--cycle 0.04]
        [--conditions alone,watched] [--accounts] [--screenshot docs/figures/watch.png]
        [--realtime-priority N]

``--conditions`` takes one factor at a time: ``server`` (``--watch``, no browser),
``noarm`` (Chromium on the page, the arm view paused), ``watched`` (the arm live),
``niced`` (as watched, Chromium's session at nice 10: not a user's browser, a probe).
The browser and what drives it run in a session of their own, as a user's browser
does. ``--accounts`` prints, per run, the CPU each process used (cores: CPU seconds
per second of run), how long the run's threads waited for a CPU
(``/proc/<pid>/task/<tid>/schedstat``), the machine's busy and stolen CPU, and the
page's main-thread time in Chromium (its Performance domain).

Needs Debian's Chromium (``apt-get install chromium``; the test suite installs it).
The figures depend on the machine's load: run it on a quiet machine, and read ``uptime``
(printed before and after) with them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from reachlab.agents.steplog import FLAG_FIRST, load_step_log
from reachlab.driver.timing import load_timing_log, summarize

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def load() -> str:
    return os.popen("uptime").read().strip()


TICK_S = os.sysconf("SC_CLK_TCK")


def _kind(pid: int, cmdline: str, train_pid: int) -> str:
    """Which part of a watched run a process is (for its CPU account)."""
    if "chromium" in cmdline:
        found = re.search(r"--type=([\w-]+)", cmdline)
        return f"chromium {found.group(1) if found else 'browser'}"
    if "reachlab.watch.arm" in cmdline:
        return "page: renderer"
    if "reachlab watch" in cmdline or " -m reachlab watch" in cmdline:
        return "page: server"
    if pid == train_pid:
        return "run: learner + environment"
    if "resource_tracker" in cmdline:
        return "run: resource tracker"
    if "multiprocessing" in cmdline:
        return "run: simulator, driver"  # the simulated UR5's and the driver's processes
    if "playwright" in cmdline or "node" in cmdline.split(" ")[0] or " --page " in cmdline:
        return "playwright driver"
    if pid == os.getpid():
        return "benchmark"
    try:
        with open(f"/proc/{pid}/comm") as f:
            comm = f.read().strip()
    except OSError:
        comm = "?"
    return cmdline.split(" ")[0].rsplit("/", 1)[-1] or comm


class Sampler(threading.Thread):
    """CPU used by every process of the benchmark's tree, and how long the run's threads
    waited for a CPU (``/proc/<pid>/task/<tid>/schedstat``: time runnable but not
    running), sampled every ``period_s`` while a run goes."""

    def __init__(self, root: int, train_pid: int, period_s: float = 0.5) -> None:
        super().__init__(daemon=True)
        self.root, self.train_pid, self.period_s = root, train_pid, period_s
        self.stop_event = threading.Event()
        self.first: dict[int, tuple[str, float]] = {}
        self.last: dict[int, tuple[str, float]] = {}
        self.delay_first: dict[tuple[int, int], tuple[str, int]] = {}
        self.delay_last: dict[tuple[int, int], tuple[str, int]] = {}
        self.worst_wait_ms: dict[str, float] = {}
        self.started = self.ended = self.tree_at = 0.0
        self.pids: list[int] = []
        self.kinds: dict[int, str] = {}
        self.stat_first = self.stat_last = None

    @staticmethod
    def _cpu_times() -> list[int]:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:]]

    def _tree(self) -> dict[int, int]:
        parents = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                try:
                    with open(f"/proc/{entry}/stat") as f:
                        text = f.read()
                except OSError:
                    continue
                parents[int(entry)] = int(text.rsplit(")", 1)[1].split()[1])
        inside, frontier = set(), {self.root}
        while frontier:
            inside |= frontier
            frontier = {p for p, parent in parents.items() if parent in frontier} - inside
        return {pid: parents.get(pid, 0) for pid in inside}

    def sample(self) -> None:
        now = time.monotonic()
        if now - self.tree_at > 1.0:
            self.tree_at, self.pids = now, list(self._tree())
        for pid in self.pids:
            try:
                with open(f"/proc/{pid}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                kind = self.kinds.get(pid)
                if kind is None:
                    with open(f"/proc/{pid}/cmdline", "rb") as f:
                        cmdline = f.read().replace(b"\0", b" ").decode(errors="replace")
                    kind = self.kinds[pid] = _kind(pid, cmdline, self.train_pid)
            except OSError:
                continue
            cpu = (int(fields[11]) + int(fields[12])) / TICK_S
            self.first.setdefault(pid, (kind, 0.0 if self.last else cpu))
            self.last[pid] = (kind, cpu)
            if not kind.startswith("run"):
                continue
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            for tid in tids:
                try:
                    with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                        delay = int(f.read().split()[1])
                    with open(f"/proc/{pid}/task/{tid}/comm") as f:
                        comm = f.read().strip()
                except OSError:
                    continue
                key = (pid, int(tid))
                name = f"{kind} [{comm}]"
                previous = self.delay_last.get(key)
                if previous is not None:
                    waited = (delay - previous[1]) / 1e6
                    self.worst_wait_ms[name] = max(self.worst_wait_ms.get(name, 0.0), waited)
                self.delay_first.setdefault(key, (name, delay))
                self.delay_last[key] = (name, delay)

    def run(self) -> None:
        # The sampler shares the run's scheduling group: it gives way to the run's threads.
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        self.started = time.monotonic()
        self.stat_first = self._cpu_times()
        while not self.stop_event.wait(self.period_s):
            self.sample()
        self.ended = time.monotonic()
        self.stat_last = self._cpu_times()

    def stop(self) -> dict:
        self.stop_event.set()
        self.join()
        seconds = max(1e-9, self.ended - self.started)
        cpu: dict[str, float] = {}
        for pid, (kind, end) in self.last.items():
            cpu[kind] = cpu.get(kind, 0.0) + (end - self.first[pid][1]) / seconds
        waits: dict[str, float] = {}
        for key, (name, end) in self.delay_last.items():
            waits[name] = waits.get(name, 0.0) + (end - self.delay_first[key][1]) / 1e6 / seconds
        total = [b - a for a, b in zip(self.stat_first, self.stat_last, strict=True)]
        busy = sum(total) - total[3] - total[4]  # all but idle and iowait
        machine = {"busy": busy / max(1, sum(total)) * (os.cpu_count() or 1),
                   "steal": total[7] / max(1, sum(total)) * (os.cpu_count() or 1)}
        return {"cpu": cpu, "wait_ms_per_s": waits, "worst_wait_ms": self.worst_wait_ms,
                "machine": machine, "seconds": seconds}


CONDITIONS = {
    "alone": "no watcher",
    "server": "--watch, no browser (the page's server only; its renderer renders for pages)",
    "noarm": "--watch and Chromium on the page, the arm view paused (Live off)",
    "watched": "--watch and Chromium on the page, the arm view live",
    "niced": "as watched, Chromium's scheduling group (its session's autogroup) at nice 10",
}


def run(
    out: Path, steps: int, cycle: float, condition: str, screenshot: Path | None,
    priority: int | None = None,
) -> dict:
    watched = condition != "alone"
    command = [sys.executable, "-m", "reachlab", "train", "--clock", "real", "--steps",
               str(steps), "--cycle", str(cycle), "--batch-episodes", "5", "--out", str(out)]
    if priority is not None:
        command += ["--realtime-priority", str(priority)]
    if watched:
        command += ["--watch", "--watch-port", "0"]
    process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, bufsize=1)  # fmt: skip
    sampler = Sampler(os.getpid(), process.pid)
    output: list[str] = []
    url: list[str] = []
    done = threading.Event()

    def read() -> None:
        assert process.stdout is not None
        for line in process.stdout:
            output.append(line)
            found = re.search(r"live page: (http://\S+)", line)
            if found:
                url.append(found.group(1))
            if "stays at" in line or "wrote " in line:
                # The run's own work is done (a watched run's page stays up after it).
                sampler.stop_event.set()
            if "stays at" in line or ("wrote " in line and not watched):
                done.set()
        done.set()

    threading.Thread(target=read, daemon=True).start()
    sampler.start()
    page_metrics: dict[str, float] = {}
    browser = None
    if condition not in ("alone", "server"):
        while not url and process.poll() is None:
            time.sleep(0.1)
        # The browser and what drives it run in a session of their own, as a user's
        # browser does: nothing of them shares the run's scheduling group.
        page_command = [sys.executable, __file__, "--page", url[0], "--conditions", condition]
        if screenshot is not None:
            page_command += ["--screenshot", str(screenshot)]
        browser = subprocess.Popen(page_command, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                   text=True, start_new_session=True)  # fmt: skip
    done.wait()
    accounts = sampler.stop()
    if browser is not None:
        said, _ = browser.communicate(timeout=120)  # closing its input ends it
        page_metrics = json.loads(said.strip().splitlines()[-1])
    if process.poll() is None:
        process.terminate()  # a watched run holds its page until then
    process.wait(timeout=60)
    if not (out / "summary.json").exists():
        raise SystemExit("the run failed:\n" + "".join(output[-20:]))
    return {**figures(out, cycle), **accounts, "page": page_metrics}


def _descendants() -> list[int]:
    """This benchmark's processes (never another's: the machine is shared)."""
    return [pid for pid in Sampler(os.getpid(), 0)._tree() if pid != os.getpid()]


def _renice_browser_group(niceness: int) -> None:
    """Chromium runs in a session (so a scheduling group) of its own: lower the group's
    priority (``/proc/<pid>/autogroup``; a process's own niceness counts only within it)."""
    for pid in _descendants():
        with contextlib.suppress(OSError):
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if b"chromium" not in f.read().split(b"\0")[0]:
                    continue
            if os.getsid(pid) == os.getsid(os.getppid()):
                raise SystemExit("Chromium shares the run's session: its group cannot be niced")
            with open(f"/proc/{pid}/autogroup", "w") as f:
                f.write(str(niceness))
            return


PAGE_METRICS = ("TaskDuration", "ScriptDuration", "LayoutDuration", "RecalcStyleDuration")


def watch_page(url: str, screenshot: Path | None, condition: str) -> None:
    """Keep the page open in Chromium until this process's input closes (a screenshot
    half-way); then print the page's main-thread seconds per second (Chrome's
    Performance domain: all tasks, scripts, layout, style) as JSON."""
    from playwright.sync_api import sync_playwright

    done = threading.Event()

    def wait_for_end_of_input() -> None:
        sys.stdin.read()
        done.set()

    threading.Thread(target=wait_for_end_of_input, daemon=True).start()
    metrics: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=FLAGS, headless=True,
            viewport={"width": 1600, "height": 1100},
        )  # fmt: skip
        page = context.new_page()
        page.goto(url)
        devtools = context.new_cdp_session(page)
        devtools.send("Performance.enable")

        def sample() -> dict[str, float]:
            found = devtools.send("Performance.getMetrics")["metrics"]
            return {m["name"]: m["value"] for m in found if m["name"] in PAGE_METRICS}

        started = time.monotonic()
        first: dict[str, float] | None = None
        shot = screenshot is None
        paused = condition != "noarm"
        while not done.wait(0.5):
            if first is None and time.monotonic() - started > 5:  # the page has loaded
                first, first_at = sample(), time.monotonic()
            if condition == "niced":
                _renice_browser_group(10)
            if not paused:
                paused = page.evaluate(
                    "() => { const d = window.Bokeh && Bokeh.documents[0];"
                    " const live = d && d.get_model_by_name('arm-live');"
                    " if (!live) return false; live.active = false; return true; }"
                )
            if not shot and time.monotonic() - started > 45:
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(screenshot), full_page=True)
                shot = True
        if first is not None:
            last, seconds = sample(), time.monotonic() - first_at
            metrics.update({k: (last[k] - first[k]) / seconds for k in PAGE_METRICS})
        context.close()
    print(json.dumps(metrics), flush=True)


def figures(run_dir: Path, cycle: float) -> dict:
    steps = load_step_log(run_dir / "steplog").steps
    later = steps[(steps["flags"] & FLAG_FIRST) == 0]
    achieved = later["achieved_cycle_ms"].astype(np.float64)
    error = np.abs(achieved - cycle * 1e3)
    timing = summarize(load_timing_log(next((run_dir / "timing").iterdir())))
    interarrival = timing.inter_arrival_ms
    return {
        "steps": int(steps.size),
        "error_p50": float(np.percentile(error, 50)),
        "error_p99": float(np.percentile(error, 99)),
        "error_max": float(error.max()),
        "interarrival_p99": interarrival.p99 if interarrival else float("nan"),
        "late": timing.late_packets,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=3, help="rounds of every condition")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--cycle", type=float, default=0.04)
    parser.add_argument(
        "--conditions", default="alone,watched",
        help="comma-separated, each run once per round, the first the reference: "
        + "; ".join(f"{k}: {v}" for k, v in CONDITIONS.items()),
    )  # fmt: skip
    parser.add_argument("--accounts", action="store_true",
                        help="print each run's CPU per process and its threads' CPU waits")
    parser.add_argument("--screenshot", type=Path, help="a PNG of the page during a run")
    parser.add_argument("--realtime-priority", type=int, metavar="N",
                        help="train with --realtime-priority N (SCHED_FIFO for the 8 ms path)")
    parser.add_argument("--page", help=argparse.SUPPRESS)  # the browser's side, internal
    args = parser.parse_args()
    if args.page:
        watch_page(args.page, args.screenshot, args.conditions)
        return
    conditions = args.conditions.split(",")
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown or len(conditions) < 2:
        raise SystemExit(f"--conditions: two or more of {', '.join(CONDITIONS)}, got {unknown}")
    if not Path(CHROMIUM).exists():
        raise SystemExit(f"{CHROMIUM} is missing: apt-get install chromium")
    print(f"load before: {load()}")
    results: dict[str, list[dict]] = {c: [] for c in conditions}
    with tempfile.TemporaryDirectory() as scratch:
        for round_ in range(args.pairs):
            # Rotate which comes first, so that a drift of the machine's load over the
            # benchmark does not fall on one condition.
            order = conditions[round_ % len(conditions):] + conditions[:round_ % len(conditions)]
            for condition in order:
                shot = (args.screenshot if condition == "watched" and round_ == args.pairs - 1
                        else None)  # fmt: skip
                out = Path(scratch) / f"run-{round_}-{condition}"
                result = run(
                    out, args.steps, args.cycle, condition, shot, args.realtime_priority
                )
                results[condition].append(result)
                print(
                    f"round {round_} {condition:8}: "
                    f"{result['steps']} steps, |achieved − {1000 * args.cycle:g} ms| "
                    f"p50 {result['error_p50']:.3f} p99 {result['error_p99']:.3f} "
                    f"max {result['error_max']:.2f} ms; packet inter-arrival p99 "
                    f"{result['interarrival_p99']:.2f} ms, {result['late']} late; "
                    f"machine busy {result['machine']['busy']:.2f} of {os.cpu_count()} CPUs "
                    f"[{load().split('load average: ')[-1]}]",
                    flush=True,
                )
                if args.accounts:
                    print_accounts(result)
    print(f"load after: {load()}")
    print()
    means = {}
    for condition, runs in results.items():
        p99 = [r["error_p99"] for r in runs]
        means[condition] = statistics.fmean(p99)
        spread = max(p99) - min(p99)
        sd = statistics.stdev(p99) if len(p99) > 1 else float("nan")
        cpu: dict[str, float] = {}
        for r in runs:
            for kind, used in r["cpu"].items():
                cpu[kind] = cpu.get(kind, 0.0) + used / len(runs)
        print(
            f"{condition}: p99 error mean {means[condition]:.3f} ms over {len(p99)} runs; "
            f"run-to-run range {spread:.3f} ms, s.d. {sd:.3f} ms; CPU (cores): "
            + ", ".join(f"{k} {v:.2f}" for k, v in sorted(cpu.items()) if v >= 0.005)
        )
    reference = conditions[0]
    for condition in conditions[1:]:
        noise = max(
            max(r["error_p99"] for r in results[c]) - min(r["error_p99"] for r in results[c])
            for c in (reference, condition)
        )
        difference = means[condition] - means[reference]
        verdict = "within" if abs(difference) <= noise else "BEYOND"
        print(
            f"{condition} − {reference}: {difference:+.3f} ms, {verdict} the run-to-run noise "
            f"(the larger range, {noise:.3f} ms)"
        )


def print_accounts(result: dict) -> None:
    print("    CPU (cores): " + ", ".join(
        f"{k} {v:.3f}" for k, v in sorted(result["cpu"].items(), key=lambda kv: -kv[1])
        if v >= 0.001))  # fmt: skip
    print(f"    machine: busy {result['machine']['busy']:.2f}, "
          f"steal {result['machine']['steal']:.3f} CPUs")  # fmt: skip
    waits = sorted(result["wait_ms_per_s"].items(), key=lambda kv: -kv[1])[:4]
    print("    waiting for a CPU (ms per s): " + ", ".join(f"{k} {v:.1f}" for k, v in waits))
    if result["page"]:
        shares = [f"{k.removesuffix('Duration')} {v:.3f}" for k, v in result["page"].items()]
        print("    the page's main thread (s per s): " + ", ".join(shares))
    worst = sorted(result["worst_wait_ms"].items(), key=lambda kv: -kv[1])[:3]
    print("    worst 0.5 s (ms waited): " + ", ".join(f"{k} {v:.1f}" for k, v in worst))


if __name__ == "__main__":
    main()
