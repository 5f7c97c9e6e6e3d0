"""``reproduce``'s rows beyond the paper: the target impedance learned with the reference.

The paper learns only the reference and names learning the target
impedance as future work. ``reproduce`` runs each case a third time with
``[learning] impedance = ["G_D", "C_D"]`` (M_D fixed; see
:mod:`ilc_pin.experiment.impedance_search`) and the same trial budget, and
compares its best V, and the impedance it found, with the trust-region
learner's on the reference alone; ``impedance.png`` shows the best V so far
against the trial for both.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..learning.outcome import TrialOutcome

JOINT = "trust-region+impedance"
"""The label of the runs that learn the impedance too."""

JOINT_OVERRIDES = {"learning.learner": "trust-region", "learning.impedance": ["G_D", "C_D"]}
"""What those runs set on top of each case."""

REFERENCE_ONLY = "trust-region"
"""The runs they are compared with: the same learner on the reference alone."""


def impedance_lines(
    cases: Sequence[str],
    best: dict[tuple[str, str], float],
    found: dict[str, dict[str, list[float]] | None],
) -> list[str]:
    """The report's section on the learned impedance.

    Args:
        cases: The cases, in order.
        best: Best adapted V by ``(case, learner)``: after the first feasible
            trial, which on the arm runs with the controller's initial
            estimate (another plant; see ``reproduce``'s table).
        found: The impedance of each case's best adapted joint trial (its diagonal values).
    """
    lines = [
        "## Learning the target impedance with the reference (beyond the paper)",
        "",
        f"'{JOINT}' learns θ together with G_D and C_D (M_D fixed), with the same trial "
        f"budget as '{REFERENCE_ONLY}' on the reference alone. Both are the best adapted V, "
        "after the first trial: on the arm that one runs with the controller's initial "
        "estimate, another plant.",
        "",
        "| case | best adapted V, reference only | best adapted V, with the impedance | change "
        "| G_D found [N/m] | C_D found [N·s/m] |",
        "|---|---|---|---|---|---|",
    ]
    for case in cases:
        alone, joint = best[(case, REFERENCE_ONLY)], best[(case, JOINT)]
        change = 100.0 * (joint / alone - 1.0) if np.isfinite(alone) and alone > 0 else np.nan
        impedance = found.get(case) or {}
        values = [_per_axis(impedance.get(name)) for name in ("G_D", "C_D")]
        lines.append(
            f"| {case} | {alone:.4f} | {joint:.4f} | {change:+.1f} % | {values[0]} | {values[1]} |"
        )
    return lines


def _per_axis(values: list[float] | None) -> str:
    """One value for an isotropic parameter, else each axis's, ``a/b/c``."""
    if not values:
        return "–"
    return f"{values[0]:.3g}" if len(set(values)) == 1 else "/".join(f"{v:.3g}" for v in values)


def impedance_figure(
    path: Path, cases: Sequence[str], outcomes: dict[tuple[str, str], list[TrialOutcome]]
) -> Path:
    """``impedance.png``: the best V so far against the trial, with and without the impedance.

    The y range ends 25 % above the reference-only learner's best, so that
    the end of both searches is seen; the first trials lie above it.
    """
    from .figures import V_LABEL
    from .figures_canvas import new_figure
    from .figures_common import integer_ticks, save

    columns = min(len(cases), 3)
    rows = -(-len(cases) // columns)
    fig = new_figure(4.2 * columns, 3.4 * rows)
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    for ax, case in zip(axes, cases, strict=False):
        ends, count = [], 1
        for learner, style in ((REFERENCE_ONLY, "o-"), (JOINT, "s-")):
            values = np.array([o.value for o in outcomes[(case, learner)]])
            if not len(values):
                continue
            so_far = np.minimum.accumulate(values)
            label = "reference only" if learner == REFERENCE_ONLY else "with G_D, C_D"
            ax.plot(np.arange(1, len(values) + 1), so_far, style, ms=3, label=label)
            ends.append(so_far[-1])
            count = max(count, len(values))
        if ends and np.all(np.isfinite(ends)):
            ax.set_ylim(0.97 * min(ends), 1.25 * ends[0])
        ax.set_xticks(integer_ticks(count))
        ax.set(title=case, xlabel="trial", ylabel=f"best so far: {V_LABEL}")
        ax.grid(True, alpha=0.25)
        ax.legend(fontsize=7)
    for ax in axes[len(cases) :]:
        ax.set_visible(False)
    return save(fig, path)
