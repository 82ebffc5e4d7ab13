"""How many packets after its observation each new action's command is made, per collection.

In the concurrent runtime the environment thread makes an action's command at its first
wake-up (one per packet) after the agent handed the action over. If the agent's step
(the observation's age at the step's return plus the agent's computation) ends before
the next packet's wake-up, the command is made on the packet after the observation's,
otherwise one packet later: an extra 8 ms before the action reaches the controller.
This prints, for a short TRPO training run in simulated time (the README's main job,
baseline setup), the share of new actions whose command was made in each packet period
after their observation's packet, for batched and one-arm collection, and the median of
the episodes' median observation age. The two collections should agree: they model the
same one-arm process (docs/training.md, "Batched collection").

It instruments the runtime's own methods for the run (wrappers that count, changing
nothing the run computes).

    .venv/bin/python benchmarks/action_lag.py [--steps 10000] [--seed 0]
"""

from __future__ import annotations

import argparse
import collections
import csv
import statistics
import tempfile
from pathlib import Path

from reachlab.agents.training import TrainConfig, train
from reachlab.runtime import core

PACKET_NS = 8_000_000


def instrument(lags: collections.Counter[int]) -> None:
    """Count, for every new action's command, the packet periods since the arrival of
    the packet its observation came from."""
    runtime = core.ConcurrentRuntime
    observe, command_for = runtime._observe, runtime._command_for

    def observed(self: core.ConcurrentRuntime) -> core.RobotState:
        state = observe(self)
        self._lag_observed_ns = state.arrival_ns  # type: ignore[attr-defined]
        return state

    def commanded(self: core.ConcurrentRuntime, action, state):  # type: ignore[no-untyped-def]
        observed_ns = getattr(self, "_lag_observed_ns", None)
        # An episode's first action follows a reset, not an observed step: left out.
        new = self._command_action is not action and self.steps_in_episode > 0
        if new and observed_ns is not None:
            lags[(self.port.now_ns() - observed_ns) // PACKET_NS] += 1  # 1: the next packet
        return command_for(self, action, state)

    runtime._observe = observed  # type: ignore[method-assign]
    runtime._command_for = commanded  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    lags: collections.Counter[int] = collections.Counter()
    instrument(lags)
    print(f"TRPO, UR5 Reacher 2D, 40 ms, simulated time, {args.steps} steps, seed {args.seed}")
    for collection in ("batched", "sequential"):
        lags.clear()
        with tempfile.TemporaryDirectory() as run_dir:
            config = TrainConfig.from_options(
                steps=args.steps, collection=collection, seed=args.seed
            )
            train(config, run_dir)
            with (Path(run_dir) / "episodes.csv").open() as file:
                ages = [float(r["observation_age_ms_p50"]) for r in csv.DictReader(file)]
        total = sum(lags.values())
        shares = ", ".join(
            f"{k}: {lags[k] / total:.3f}" for k in sorted(lags) if lags[k] / total >= 5e-4
        )
        print(
            f"{collection:10s} {total} actions; share whose command was made k packets "
            f"after the observation's packet: {shares}; episodes' median observation age "
            f"{statistics.median(ages):.2f} ms"
        )


if __name__ == "__main__":
    main()
