"""``ilc-pin info``: what ilc-pin makes of an arm, and a self-check of its regressors."""

from __future__ import annotations

import argparse
from collections.abc import Iterable


def show_info(args: argparse.Namespace) -> int:
    """Print the arm's joints, frames, parameters and regressors; 0 if the self-check passes."""
    import numpy as np

    from ..model.arm import Arm
    from ..model.posture import default_start
    from ..symbolic.regressors import regressors, self_check
    from .streams import printable

    arm = Arm.load(
        args.robot, args.ee_frame, args.task, gravity=args.gravity, lock=args.lock,
        package_dirs=args.package_dir,
    )  # fmt: skip
    reg = regressors(arm, backend=args.backend)

    def names(items: Iterable[object]) -> str:  # a URDF's name may hold a line break
        return ", ".join(printable(str(item)) for item in items)

    print(f"robot        {names([arm.name])}  ({names([arm.source])})")
    print(f"end effector {names([arm.ee_frame])}   task {arm.task} (m = {arm.task_dim})")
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
        estimated = "  (estimated)" if name in arm.estimated_effort else ""
        unbounded = name in arm.converted_continuous
        span = "unlimited (continuous)" if unbounded else f"[{lo:+.3f}, {hi:+.3f}]"
        print(f"  {names([name]):<24} {kind:<10} {span}  effort {effort:.4g}{estimated}")
    if arm.locked_joints:
        locked = names(f"{k}={v:g}" for k, v in arm.locked_joints.items())
        print(f"locked       {locked}")
    if arm.converted_continuous:
        print(f"continuous   {names(arm.converted_continuous)} (as unlimited revolute)")
    print(f"frames       {names(arm.frame_names)}")
    print(f"parameters   {reg.n_params} inertial (10 x {arm.n_bodies} bodies), {reg.n_base} base")
    print(
        f"regressors   {reg.backend} backend, {'cached' if reg.from_cache else 'built'} "
        f"in {reg.seconds:.2f} s  ({reg.folder})"
    )
    print(f"start        q0 = {np.array2string(default_start(arm), precision=3)} (the default)")
    residual = self_check(arm, backend=args.backend)
    print(f"self-check   max |Y π − RNEA| / max(1, |τ|) = {residual:.2e} over 20 random states")
    return 0 if residual < 1e-9 else 1
