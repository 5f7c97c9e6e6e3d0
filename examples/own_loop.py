"""Your own loop around ``controller.step``: the arm, a wall and a clock are yours.

The two-link arm moves its end effector 10 cm up in 2 s, then holds, while a
soft wall 5 cm up pushes back (30 N/m). The controller sees only what a
robot would give it each tick: joint positions and velocities, the measured
force and the measured period (every 50th tick is 1 ms late). The target
impedance M_D ẍ + C_D ẋ + G_D (x − x_r) = f_ext says where the arm must come
to rest against the wall: where the impedance's spring and the wall's
balance, x = (G_D x_r + K w) / (G_D + K).

Usage:
    python examples/own_loop.py [--estimate-scale S]
"""

import argparse

import numpy as np

import ilc_pin
from ilc_pin import AdaptiveImpedanceController, ControllerGains, TargetImpedance

RATE = 1000.0  # the controller's rate [Hz]
WALL, K_WALL = 0.05, 30.0  # the wall's height above the start [m] and stiffness [N/m]
G_D = 30.0  # the target impedance's stiffness [N/m] (M_D = 1 kg, C_D = 11 N·s/m)
LIFT, MOVE, END = 0.10, 2.0, 4.0  # the reference's rise [m], its duration and the run's [s]


def reference(t: float) -> np.ndarray:
    """x_r(t): a quintic rise of LIFT in y over MOVE seconds, then held [m]."""
    s = min(t / MOVE, 1.0)
    return np.array([0.0, LIFT * (10 * s**3 - 15 * s**4 + 6 * s**5)])


def wall_force(x: np.ndarray) -> np.ndarray:
    """The force of the wall on the end effector [N]: pushes down above y = WALL."""
    return np.array([0.0, -K_WALL * max(x[1] - WALL, 0.0)])


def main(estimate_scale: float = 0.8) -> dict:
    """Run the loop for END seconds; returns where the arm came to rest and where it should."""
    arm = ilc_pin.Arm.from_robot("two_link_planar", "ee", "xy", gravity=(0.0, -9.81, 0.0))
    q0 = np.array([np.pi / 3, -2 * np.pi / 3])
    origin = arm.task_position(q0)
    controller = AdaptiveImpedanceController(
        arm,
        TargetImpedance.create(M_D=1.0, C_D=11.0, G_D=G_D, dim=2),
        arm.estimated_parameters(scale=estimate_scale),  # the masses, 20 % light by default
        ControllerGains(adaptation=10.0, rate=RATE),
        origin=origin,
    )
    controller.start(q0, np.zeros(2))  # compiled and allocated; x_r is streamed below

    def acceleration(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Your robot: the true arm under the torque and the wall [rad/s²]."""
        f = wall_force(arm.task_position(q) - origin)
        return arm.forward_dynamics(q, dq, tau + arm.task_jacobian(q).T @ f)

    q, dq, t, k = q0.copy(), np.zeros(2), 0.0, 0
    while t < END:
        period = 2.0 / RATE if k % 50 == 49 else 1.0 / RATE  # a late tick now and then [s]
        f = wall_force(arm.task_position(q) - origin)  # what the force sensor reads [N]
        tau = controller.step(q, dq, f, x_r=reference(t), dt=period if k else None)
        a1 = acceleration(q, dq, tau)  # one RK4 step of the robot over the real period
        a2 = acceleration(q + period / 2 * dq, dq + period / 2 * a1, tau)
        a3 = acceleration(q + period / 2 * (dq + period / 2 * a1), dq + period / 2 * a2, tau)
        a4 = acceleration(q + period * (dq + period / 2 * a2), dq + period * a3, tau)
        q = q + period * dq + period**2 / 6 * (a1 + a2 + a3)
        dq = dq + period / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        t, k = t + period, k + 1
    rest = arm.task_position(q) - origin
    expected = (G_D * LIFT + K_WALL * WALL) / (G_D + K_WALL)  # the springs' balance [m]
    print(f"{k} ticks over {t:.3f} s; at rest y = {rest[1]:.5f} m against the wall")
    print(f"the target impedance and the wall balance at y = {expected:.5f} m")
    print(f"the wall pushes with {-wall_force(rest)[1]:.4f} N")
    return {"y": float(rest[1]), "expected": expected, "ticks": k, "speed": float(np.abs(dq).max())}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--estimate-scale", type=float, default=0.8)
    args = parser.parse_args()
    main(args.estimate_scale)
