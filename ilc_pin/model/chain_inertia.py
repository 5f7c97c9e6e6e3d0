"""The inertia of an arm's chain: physical bodies and a mass matrix that is not singular.

:func:`check_chain_inertia` refuses, in one line each, a chain whose bodies
break the rules of a rigid body (naming every such body and the links it
carries), that has no mass at all, whose mass matrix is not finite, or whose
mass matrix is singular (a joint that moves no inertia, or joints that move
the same).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..errors import ParameterError
from .frames import located
from .parameters import check_physical
from .urdf import UrdfFacts


def check_chain_inertia(
    model: pin.Model, path: str | None = None, facts: UrdfFacts | None = None
) -> None:
    """Refuse a chain whose bodies are not physical or whose mass matrix is singular.

    Args:
        model: The chain's model.
        path: The URDF file, to lead the messages (none if not given).
        facts: What the URDF checks learned, for the lines of the joints and
            the links that are not physical.

    Raises:
        ParameterError: A body with a negative mass or an inertia that is not
            positive semi-definite or breaks the triangle inequality (naming
            the joint that carries it), a chain with no mass at all, a mass
            matrix that is not finite, a joint that moves no inertia, or
            joints that move the same inertia (the mass matrix is singular).
    """
    chain = set(model.names[1:])

    def line(joint: str) -> int | None:
        return facts.line(joint) if facts is not None else None

    refused: list[tuple[int, str, list[str]]] = []  # every body, said at once (not one a run)
    for j in range(1, model.njoints):
        block = model.inertias[j].toDynamicParameters()
        try:
            with np.errstate(all="ignore"):
                check_physical(block, f"the body moved by joint {model.names[j]!r}", strict=False)
        except (ParameterError, np.linalg.LinAlgError) as e:
            reason = " ".join(str(e).split())  # numpy may wrap an array over lines
            if isinstance(e, np.linalg.LinAlgError):
                reason = (
                    f"the body moved by joint {model.names[j]!r} has an inertia too large to "
                    "compute with"
                )
            links = [
                link
                for link in (facts.unphysical if facts else ())
                if facts is not None and facts.carrier(link, chain) == model.names[j]
            ]
            refused.append((j, reason, links))
    if refused:
        j, reason, links = refused[0]
        problems = facts.unphysical if facts is not None else {}
        among = "; ".join(f"link {link!r}: {problems[link][0]}" for link in links)
        more = ""
        if len(refused) > 1:
            others = ", ".join(
                f"{model.names[k]!r}" + (f" (link {', '.join(map(repr, ls))})" if ls else "")
                for k, _, ls in refused[1:]
            )
            more = f"; so are the bodies moved by joint {others}"
        raise located(
            ParameterError(
                f"{reason}{f' ({among})' if among else ''}{more}; fix the <inertial> of the "
                f"links {'they carry' if more else 'it carries'}"
            ),
            path,
            line(model.names[j]),
        ) from None
    if all(model.inertias[j].mass <= 0 for j in range(1, model.njoints)):
        raise located(
            ParameterError(
                "no link of the arm has a mass: the URDF describes its kinematics only, and "
                "ilc-pin needs its dynamics (an <inertial> on each moving link)"
            ),
            path,
        )
    data = model.createData()
    q = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    with np.errstate(all="ignore"):
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
    d = 1.0 / np.sqrt(np.abs(np.diag(M)) + 1e-300)
    try:
        with np.errstate(all="ignore"):
            eig, vectors = np.linalg.eigh(M * d[:, None] * d[None, :])  # each joint's own unit
    except np.linalg.LinAlgError:
        eig, vectors = np.full(model.nv, np.nan), np.eye(model.nv)  # refused just below
    if not np.all(np.isfinite(M)) or not np.all(np.isfinite(eig)):
        raise located(
            ParameterError(
                "the arm's mass matrix is not finite: a mass, inertia or length in the URDF is "
                "too large to compute with; give them in kg, kg·m² and m"
            ),
            path,
        )
    scale = max(float(np.abs(np.diag(M)).max(initial=0.0)), 1e-300)
    for k in range(1, model.njoints):
        i = model.joints[k].idx_v
        if M[i, i] <= 1e-12 * scale or M[i, i] <= 1e-15:
            raise located(
                ParameterError(
                    f"joint {model.names[k]!r} moves no inertia (the links after it have no "
                    "mass or inertia in the URDF), so the arm's mass matrix is singular; give "
                    f"those links an <inertial>, or lock the joint (lock=[{model.names[k]!r}])"
                ),
                path,
                line(model.names[k]),
            )
    if eig[0] <= 1e-10 * eig[-1]:
        weights = np.abs(vectors[:, 0])
        joints = [
            model.names[k]
            for k in range(1, model.njoints)
            if weights[model.joints[k].idx_v] > 0.1 * weights.max()
        ]
        listed = " and ".join(
            [", ".join(repr(n) for n in joints[:-1]), repr(joints[-1])]
            if joints[1:]
            else [repr(joints[-1])]
        )
        raise located(
            ParameterError(
                f"joints {listed} move the same inertia (the links between them have no mass "
                "or inertia in the URDF, and their axes line up), so the arm's mass matrix is "
                f"singular; give those links an <inertial>, or lock one (lock=[{joints[-1]!r}])"
            ),
            path,
            line(joints[-1]),
        )
