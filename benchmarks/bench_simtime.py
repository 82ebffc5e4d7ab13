"""Speed of simulated time: UR5 Reacher 2D at 40 ms with random actions.

Prints agent steps per second and simulated seconds per wall second of
``reachlab/UR5Reacher2D-v0`` in simulated time (velocity control, concurrent
runtime, resets with the real ``movej``), beside, measured in the same run:

- Gymnasium's MuJoCo ``Reacher-v5`` with random actions (a familiar reference:
  a two-link arm, no controller model, no events);
- bare ``mujoco.mj_step`` of the simulated UR5's own MuJoCo model (the physics
  alone: the bound no simulation of this arm can beat).

Simulated seconds count the whole simulated clock, resets included; the ratio to
bare physics is what the controller model, the event scheduler, the task and the
Gymnasium API cost on top of the physics (1.0 would be no overhead at all).

    .venv/bin/python benchmarks/bench_simtime.py [--steps 20000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco

import reachlab  # noqa: F401  (registers the environments)
from reachlab.sim.controller import Controller


def reacher_ur5(steps: int, **options: object) -> tuple[float, float]:
    """(agent steps per wall second, simulated seconds per wall second)."""
    env = gym.make("reachlab/UR5Reacher2D-v0", cycle_s=0.04, seed=0, **options)
    port = env.unwrapped.runtime.port  # type: ignore[attr-defined]
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset()
    sim_start = port.now_ns()
    started = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
            port = env.unwrapped.runtime.port  # type: ignore[attr-defined]
    wall = time.perf_counter() - started
    simulated = (port.now_ns() - sim_start) / 1e9
    env.close()
    return steps / wall, simulated / wall


def gymnasium_reacher(steps: int) -> tuple[float, float]:
    env = gym.make("Reacher-v5")
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    started = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    wall = time.perf_counter() - started
    dt = env.unwrapped.dt  # type: ignore[attr-defined]
    env.close()
    return steps / wall, steps * dt / wall


def bare_physics(simulated_s: float) -> float:
    """Simulated seconds per wall second of mj_step on the simulated UR5's model."""
    controller = Controller()
    model, data = controller.model, controller.data
    steps = round(simulated_s / model.opt.timestep)
    started = time.perf_counter()
    mujoco.mj_step(model, data, nstep=steps)
    return simulated_s / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3, help="best of N for each figure")
    args = parser.parse_args()
    ours = max((reacher_ur5(args.steps) for _ in range(args.repeats)), key=lambda r: r[1])
    place = max(
        (reacher_ur5(args.steps, reset_motion="place") for _ in range(args.repeats)),
        key=lambda r: r[1],
    )
    theirs = max((gymnasium_reacher(args.steps) for _ in range(args.repeats)), key=lambda r: r[1])
    bare = max(bare_physics(60.0) for _ in range(args.repeats))
    print(f"best of {args.repeats}, {args.steps} random-action steps each")
    print(f"{'':44s} {'steps/s':>9s} {'sim-s/wall-s':>13s} {'÷ bare physics':>15s}")
    rows = [
        ("UR5 Reacher 2D, 40 ms, simulated time", *ours),
        ("  same, resets placing the arm", *place),
        ("Gymnasium Reacher-v5 (dt 20 ms)", *theirs),
    ]
    for name, steps_s, sim_s in rows:
        print(f"{name:44s} {steps_s:9.0f} {sim_s:13.1f} {sim_s / bare:15.3f}")
    print(f"{'bare mujoco.mj_step, UR5 model (2 ms)':44s} {'':9s} {bare:13.1f} {1.0:15.3f}")
    cycles_per_s = ours[1] / 0.008
    print(
        f"UR5 Reacher: {1e6 / cycles_per_s:.1f} µs per 8 ms controller cycle, of which "
        f"bare physics {1e6 * 0.008 / bare:.1f} µs"
    )


if __name__ == "__main__":
    main()
