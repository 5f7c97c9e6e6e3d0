"""Load your own arm and check its CasADi regressors against Pinocchio.

Usage:
    python examples/your_arm_regressors.py [URDF_OR_ROBOT] [EE_FRAME] [TASK]

With no arguments it uses the Panda from example-robot-data.
"""

import sys

import numpy as np

import ilc_pin
from ilc_pin.symbolic.regressors import regressors


def main(robot: str = "panda", ee_frame: str = "panda_hand", task: str = "xyz") -> float:
    """Print the parameter counts and the largest residual of ``Y π`` against Pinocchio."""
    arm = ilc_pin.Arm.load(robot, ee_frame, task)
    reg = regressors(arm)
    pi = arm.inertial_parameters()
    rng = np.random.default_rng(0)
    q = arm.random_configuration(rng)
    v, vr, ar = rng.normal(size=(3, arm.nv))
    # Y π = M ar + C(q, v) vr + G, against Pinocchio's numerics
    tau_symbolic = reg.slotine_li(q, v, vr, ar) @ pi
    tau_pinocchio = arm.mass_matrix(q) @ ar + arm.coriolis_matrix(q, v) @ vr + arm.gravity_torque(q)
    error = float(np.abs(tau_symbolic - tau_pinocchio).max())
    print(f"{arm}: {reg.n_params} parameters, {reg.n_base} base, max |Y π − τ| = {error:.1e}")
    return error


if __name__ == "__main__":
    main(*sys.argv[1:])
