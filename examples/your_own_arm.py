"""Your own arm: a URDF path, an environment you write, your cost weights.

This uses the library directly, without a scenario file: load the arm, write
the environment as a plain function f(x, xdot, t), pick the target impedance
and cost, and let the learner shape the reference over a few trials.

Usage:
    python examples/your_own_arm.py [--urdf PATH --ee-frame F] [--trials N]
"""

import argparse
from pathlib import Path

import numpy as np

import ilc_pin
from ilc_pin.control.controller import AdaptiveImpedanceController
from ilc_pin.control.gains import ControllerGains
from ilc_pin.control.impedance import TargetImpedance
from ilc_pin.cost import Cost
from ilc_pin.learning import TrialOutcome, TrustRegionLearner, learn, residual_vector
from ilc_pin.sim.engines import simulate
from ilc_pin.trajectory import Bezier, PointToPoint

HERE = Path(__file__).resolve().parent


def sticky_patch(x: np.ndarray, xdot: np.ndarray, t: float) -> np.ndarray:
    """A viscous patch above y = 0.15 m that drags against the motion [N]."""
    return -8.0 * xdot if x[1] > 0.15 else np.zeros_like(x)


def main(urdf: str | None = None, ee_frame: str = "ee", trials: int = 6) -> float:
    """Learn a reference for the arm; returns the best V."""
    path = urdf or HERE.parent / "urdf" / "two_link_planar.urdf"
    arm = ilc_pin.Arm.from_urdf(path, ee_frame, "xy", gravity=(0.0, -9.81, 0.0))
    q0 = np.array([np.pi / 3, -2 * np.pi / 3])
    impedance = TargetImpedance.create(M_D=0.5, C_D=6.0, G_D=16.0, dim=2)
    controller = AdaptiveImpedanceController(
        arm,
        impedance,
        arm.estimated_parameters(scale=0.8),
        ControllerGains(adaptation=10.0),
        origin=arm.task_position(q0),
    )
    task = PointToPoint([0.0, 0.0], [0.1, 0.3], duration=3.0, profile="quintic")
    reference = Bezier(task.start, task.end, degree=3, duration=3.0)
    cost = Cost(Q=50.0, R=0.5)

    def trial(theta: np.ndarray) -> TrialOutcome:
        rollout = simulate(
            arm,
            controller,
            sticky_patch,
            reference.at(theta),
            3.0,
            q0,
            task=task,
            record_lyapunov=False,
        )
        if rollout.failed:
            return TrialOutcome(theta, None, None, rollout)
        return TrialOutcome(theta, rollout.cost(cost), residual_vector(rollout, cost), rollout)

    theta0 = reference.fit(task)  # start from the control points that reproduce the task
    history = learn(TrustRegionLearner(theta0), trial, trials)
    for i, outcome in enumerate(history.outcomes):
        print(f"trial {i + 1}: V = {outcome.value:.5f}")
    return float(history.best_so_far[-1])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--urdf")
    parser.add_argument("--ee-frame", default="ee")
    parser.add_argument("--trials", type=int, default=6)
    args = parser.parse_args()
    main(args.urdf, args.ee_frame, args.trials)
