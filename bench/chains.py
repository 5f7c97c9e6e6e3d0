"""Generated serial chains of any length, for scaling tables of the per-tick cost.

:func:`chain_urdf` writes the URDF of a chain of ``n`` revolute joints whose
axes cycle z, y, y (a yaw joint, then two pitch joints, repeated), so the
chain is spatial and, away from the stretched-out q = 0, not singular for a
position task. Each link is a solid cylinder along its local z axis (mass
[kg] proportional to its length, the inertia of a cylinder about its centre
of mass, which satisfies the triangle inequalities), with effort and
position limits; the end-effector frame ``ee`` sits at the tip of the last
link. The total reach stays near 1.2 m whatever ``n``.

Run ``python bench/chains.py [--repeats N]`` for a table of ``nv`` against the
median time of ``pin.aba``, ``pin.computeJointTorqueRegressor`` and a frame
Jacobian (``pin.computeFrameJacobian``, ``LOCAL_WORLD_ALIGNED``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
from timing import per_call_us

import ilc_pin

RADIUS = 0.04  # link cylinder radius [m]
DENSITY = 4.0  # link mass per length [kg/m]
REACH = 1.2  # total length of the chain [m]
AXES = ("0 0 1", "0 1 0", "0 1 0")  # z, y, y, z, y, y, ...


def link_length(n_joints: int) -> float:
    """Length of every link [m]: 0.3 m, shortened so the whole chain reaches ``REACH``."""
    return min(0.3, REACH / n_joints)


def effort_limit(n_joints: int, k: int) -> float:
    """Effort limit of joint ``k`` [N·m]: twice the worst static gravity load on it, plus 5."""
    outboard = (n_joints - k) * link_length(n_joints)  # length of the chain beyond joint k [m]
    return 5.0 + 2.0 * DENSITY * outboard * 9.81 * outboard / 2


def chain_urdf(n_joints: int) -> str:
    """URDF text of a serial chain of ``n_joints`` revolute joints ending in a frame ``ee``.

    Args:
        n_joints: Number of joints, at least 1.

    Raises:
        ilc_pin.errors.IlcPinError: If ``n_joints < 1``.
    """
    if n_joints < 1:
        raise ilc_pin.IlcPinError(f"a chain needs at least one joint, got n_joints = {n_joints}")
    L = link_length(n_joints)
    mass = DENSITY * L
    i_xx = mass * (3 * RADIUS**2 + L**2) / 12  # solid cylinder about its centre, axis z
    i_zz = mass * RADIUS**2 / 2
    parts = [f'<robot name="chain{n_joints}">', '  <link name="base"/>']
    for k in range(n_joints):
        parent = "base" if k == 0 else f"link{k - 1}"
        offset = 0.0 if k == 0 else L
        parts += [
            f'  <link name="link{k}">',
            "    <inertial>",
            f'      <origin xyz="0 0 {L / 2:.17g}"/>',
            f'      <mass value="{mass:.17g}"/>',
            f'      <inertia ixx="{i_xx:.17g}" ixy="0" ixz="0" iyy="{i_xx:.17g}" iyz="0" '
            f'izz="{i_zz:.17g}"/>',
            "    </inertial>",
            "  </link>",
            f'  <joint name="joint{k}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="link{k}"/>',
            f'    <origin xyz="0 0 {offset:.17g}"/>',
            f'    <axis xyz="{AXES[k % 3]}"/>',
            f'    <limit lower="{-np.pi:.17g}" upper="{np.pi:.17g}" '
            f'effort="{effort_limit(n_joints, k):.17g}" velocity="5"/>',
            "  </joint>",
        ]
    parts += [
        '  <link name="ee"/>',
        '  <joint name="ee_joint" type="fixed">',
        f'    <parent link="link{n_joints - 1}"/>',
        '    <child link="ee"/>',
        f'    <origin xyz="0 0 {L:.17g}"/>',
        "  </joint>",
        "</robot>",
    ]
    return "\n".join(parts) + "\n"


def chain_arm(n_joints: int, task: str | None = None) -> ilc_pin.Arm:
    """The chain of :func:`chain_urdf` as an :class:`ilc_pin.Arm` with end-effector frame ``ee``.

    Args:
        n_joints: Number of joints.
        task: Task space; default ``"xyz"``, or ``"xy"`` for a chain of fewer
            than 3 joints (a 3-dimensional task needs 3 joints).

    The URDF is written to a temporary folder that is removed after loading;
    the arm keeps its text in ``urdf_text``.
    """
    task = task or ("xyz" if n_joints >= 3 else "xy")
    with tempfile.TemporaryDirectory(prefix="ilc-pin-chain-") as folder:
        path = Path(folder) / f"chain{n_joints}.urdf"
        path.write_text(chain_urdf(n_joints), encoding="utf-8")
        return ilc_pin.Arm.from_urdf(path, ee_frame="ee", task=task, gravity=(0, 0, -9.81))


def primitive_times(arm: ilc_pin.Arm, repeats: int) -> tuple[float, float, float]:
    """Median µs of ``aba``, the torque regressor and a frame Jacobian at a random state."""
    model, data, frame = arm.model, arm.data, arm.ee_frame_id
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.0, 1.0, arm.nv)
    v, a = rng.normal(size=(2, arm.nv))
    calls = (
        lambda: pin.aba(model, data, q, v, a),
        lambda: pin.computeJointTorqueRegressor(model, data, q, v, a),
        lambda: pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED),
    )
    aba, regressor, jacobian = (per_call_us(f, repeats)[0] for f in calls)
    return aba, regressor, jacobian


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--joints", type=int, nargs="+", default=[2, 4, 7, 12, 20, 30])
    args = parser.parse_args()
    print(f"{'n':>4}{'nv':>4}{'aba µs':>10}{'regressor µs':>14}{'frame J µs':>12}")
    for n in args.joints:
        arm = chain_arm(n)
        aba, regressor, jacobian = primitive_times(arm, args.repeats)
        print(f"{n:>4}{arm.nv:>4}{aba:10.2f}{regressor:14.2f}{jacobian:12.2f}")


if __name__ == "__main__":
    main()
