"""The ``ilc-pin`` command."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from .errors import IlcPinError
from .robot import TASK_DIMENSIONS, Arm


def self_check(arm: Arm, states: int = 20, seed: int = 0) -> float:
    """Largest relative residual of ``Y π`` against Pinocchio's RNEA at random states.

    Also checks the base regressor, ``Y_b Ψ_b``, against the same torques.
    """
    reg = arm.regressors()
    pi = arm.inertial_parameters()
    psi = reg.base.project(pi)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(states):
        q = arm.random_configuration(rng)
        v, a = rng.normal(size=(2, arm.nv))
        tau = arm.inverse_dynamics(q, v, a)
        scale = max(1.0, float(np.abs(tau).max()))
        for estimate in (reg.slotine_li(q, v, v, a) @ pi, reg.slotine_li_base(q, v, v, a) @ psi):
            worst = max(worst, float(np.abs(estimate - tau).max()) / scale)
    return worst


def _info(args: argparse.Namespace) -> int:
    arm = Arm.load(args.robot, args.ee_frame, args.task, gravity=args.gravity)
    reg = arm.regressors(backend=args.backend)
    print(f"robot        {arm.name}  ({arm.source})")
    print(f"end effector {arm.ee_frame}   task {arm.task} (m = {arm.task_dim})")
    print(f"DoF          {arm.nv}{'  (redundant)' if arm.is_redundant else ''}")
    print(f"gravity      {np.array2string(arm.gravity, precision=3)} m/s²")
    print("joints")
    for name, kind, lo, hi, effort in zip(
        arm.joint_names,
        arm.joint_kinds,
        arm.lower_limit,
        arm.upper_limit,
        arm.effort_limit,
        strict=True,
    ):
        print(f"  {name:<24} {kind:<10} [{lo:+.3f}, {hi:+.3f}]  effort {effort:g}")
    if arm.locked_joints:
        locked = ", ".join(f"{k}={v:g}" for k, v in arm.locked_joints.items())
        print(f"locked       {locked}")
    if arm.converted_continuous:
        print(f"continuous   {', '.join(arm.converted_continuous)} (as unlimited revolute)")
    print(f"frames       {', '.join(arm.frame_names)}")
    print(f"parameters   {reg.n_params} inertial (10 x {arm.n_bodies} bodies), {reg.n_base} base")
    print(
        f"regressors   {reg.backend} backend, {'cached' if reg.from_cache else 'built'} "
        f"in {reg.seconds:.2f} s  ({reg.folder})"
    )
    residual = self_check(arm)
    print(f"self-check   max |Y π − RNEA| / max(1, |τ|) = {residual:.2e} over 20 random states")
    return 0 if residual < 1e-9 else 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ilc-pin``."""
    parser = argparse.ArgumentParser(
        prog="ilc-pin",
        description="Adaptive impedance control with reference-trajectory learning.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="describe an arm and self-check its regressors")
    info.add_argument("robot", help="URDF path, or a robot name (two_link_planar, panda, ur5...)")
    info.add_argument("--ee-frame", help="end-effector frame (default: the model's last frame)")
    info.add_argument("--task", choices=list(TASK_DIMENSIONS), default="xyz")
    info.add_argument(
        "--gravity",
        type=float,
        nargs=3,
        default=(0.0, 0.0, -9.81),
        metavar=("GX", "GY", "GZ"),
        help="gravity in the world frame [m/s²] (default: 0 0 -9.81)",
    )
    info.add_argument("--backend", choices=["auto", "compiled", "vm"], default="auto")
    info.set_defaults(handler=_info)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ilc-pin`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.handler(args))
    except IlcPinError as e:
        print(f"ilc-pin: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
