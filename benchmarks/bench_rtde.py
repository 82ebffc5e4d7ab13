"""Cost of RTDE at both ends, against the controller cycle it rides on.

Server side: the microseconds a control cycle spends on one RTDE client's data
package (sampling the cycle's packet, packing the recipe) for the driver's recipe
and for the 57-variable recipe ur_rtde's receive interface asks of a 5.9
controller, beside the cost of the controller's own cycle (``step()`` and
``packet()``) measured in the same run. On e-Series timing a cycle is 2 ms: the
ratio says how much of the simulated controller's time one RTDE client takes.

Driver side: turning one data package into a real-time packet
(``rtde.PacketBuilder.build``), beside parsing that packet (``Layout.unpack``, what
the RL process then does with it).

    .venv/bin/python benchmarks/bench_rtde.py
"""

from __future__ import annotations

import time
from collections.abc import Callable

from reachlab.sim.controller import Controller, ControllerConfig
from reachlab.sim.rtde import CycleSample, RegisterBank, RTDESession
from reachlab.ur import rtde

N = 5_000

# The recipe ur_rtde 1.6.5's RTDEReceiveInterface sends to a 5.9 controller (logged
# from the simulated UR5's server; 37 of these on 3.3).
UR_RTDE_DEFAULT = [
    "timestamp",
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "actual_digital_input_bits",
    "joint_temperatures",
    "actual_execution_time",
    "robot_mode",
    "joint_mode",
    "safety_mode",
    "actual_tool_accelerometer",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "actual_joint_voltage",
    "actual_digital_output_bits",
    "runtime_state",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "robot_status_bits",
    "safety_status_bits",
    "ft_raw_wrench",
    "payload",
    "payload_cog",
    "output_int_register_2",
    "output_int_register_12",
    "output_int_register_13",
    "output_int_register_14",
    "output_int_register_15",
    "output_int_register_16",
    "output_int_register_17",
    "output_int_register_18",
    "output_int_register_19",
    "output_double_register_12",
    "output_double_register_13",
    "output_double_register_14",
    "output_double_register_15",
    "output_double_register_16",
    "output_double_register_17",
    "output_double_register_18",
    "output_double_register_19",
]


def per_call_us(function: Callable[[], object], n: int = N) -> float:
    best = float("inf")
    for _ in range(3):
        started = time.perf_counter()
        for _ in range(n):
            function()
        best = min(best, (time.perf_counter() - started) / n)
    return best * 1e6


def started_session(controller: Controller, names: list[str]) -> RTDESession:
    session = RTDESession(
        "bench", controller.full_software_version(), controller.cycle_s,
        controller.layout, RegisterBank(),
    )  # fmt: skip
    session.receive(rtde.encode_protocol_request(2))
    reply = session.receive(rtde.encode_setup_outputs(500.0, names))
    assert reply[3] == 1, f"recipe refused: {reply!r}"
    session.receive(rtde.message(rtde.Command.CONTROL_PACKAGE_START))
    return session


def main() -> None:
    controller = Controller(ControllerConfig(software_version="5.9"))  # e-Series timing
    controller.step()

    def cycle() -> None:
        controller.step()
        controller.packet()

    cycle_us = per_call_us(cycle, 2_000)
    packet = controller.packet()
    print(f"controller cycle (step + packet), 5.9 layout: {cycle_us:8.1f} µs   (reference)")
    for label, names in (("driver recipe", list(rtde.DRIVER_RECIPE)),
                         ("ur_rtde default", UR_RTDE_DEFAULT)):  # fmt: skip
        session = started_session(controller, names)

        def one_package(session: RTDESession = session) -> bytes:
            sample = CycleSample(packet, False, 7, 1)
            return session.packages_due(sample)

        cost = per_call_us(one_package)
        print(
            f"RTDE package, {label:15s} ({len(names):2d} variables): {cost:6.1f} µs"
            f"   {cost / cycle_us:5.2f} of a controller cycle, "
            f"{cost / 2000:.1%} of a 2 ms cycle"
        )
    names = list(rtde.DRIVER_RECIPE)
    recipe = rtde.Recipe(1, tuple(names), tuple(rtde.OUTPUTS[n] for n in names))
    builder = rtde.PacketBuilder(recipe, controller.layout)
    session = started_session(controller, names)
    package = session.packages_due(CycleSample(packet, False, 7, 1))
    payload = package[3:]
    build_us = per_call_us(lambda: builder.build(payload), 20_000)
    unpack_us = per_call_us(lambda: controller.layout.unpack(packet), 20_000)
    print(
        f"driver: package -> real-time packet {build_us:5.1f} µs, "
        f"parsing that packet {unpack_us:5.1f} µs (reference), ratio {build_us / unpack_us:.2f}"
    )


if __name__ == "__main__":
    main()
