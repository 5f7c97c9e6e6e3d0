"""What ``ilc-pin run`` prints when a run ends: every trial, and how the best one went.

One row per trial (numbered from 1, like ``summary.json`` and
``trials/NNN.npz``) with V and its parts, the peak force after the start
burst, how far the arm was from its target impedance and how often the
torque saturated, with the θ the learner refused before running them in
the order it did; a legend of the columns; then the trials that did not
count and why, and a sentence on the best trial.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..experiment.run import RunResult
    from ..learning.outcome import LearningHistory


def _number(value: float | None, digits: int) -> str:
    return "" if value is None else f"{value:.{digits}g}"


def trial_table(summary: dict) -> list[str]:
    """The lines of the trial table of a run's summary.

    Where the learner predicted its trials (:mod:`ilc_pin.learning.safety`),
    the predicted V and peak force stand beside the measured V and largest
    ``|f|``.
    """
    predicted = any("predicted" in row for row in summary["trials"])
    extra = f" {'pred. V':>10} {'max|f| [N]':>10} {'pred. [N]':>9}" if predicted else ""
    lines = [
        f"{'trial':>5}  {'status':<8} {'V':>10}{extra} {'tracking':>10} {'force':>10} "
        f"{'peak [N]':>9} {'imp. [N]':>9} {'saturated':>9}  θ"
    ]
    for row in summary["trials"]:
        theta = ", ".join(f"{v:.4f}" for v in row["theta"])
        guess = row.get("predicted", {})
        beside = (
            f" {_number(guess.get('V'), 5):>10} {_number(row.get('max_force'), 3):>10} "
            f"{_number(guess.get('peak_force'), 3):>9}"
            if predicted
            else ""
        )
        lines.append(
            f"{row['trial']:>5}  {row['status']:<8} {_number(row['V'], 5):>10}{beside} "
            f"{_number(row['tracking'], 4):>10} {_number(row['force'], 4):>10} "
            f"{_number(row['peak_force'], 3):>9} {_number(row['impedance_rms'], 3):>9} "
            f"{row['saturated_samples']:>9}  [{theta}]"
        )
    return lines


def best_trial_lines(summary: dict, period: float) -> list[str]:
    """What the best trial was, and how far its arm was from the target impedance.

    Args:
        summary: The run's summary.
        period: The control period [s], to say how long the torque saturated.
    """
    best = summary["best"]
    if best is None:
        return ["no trial succeeded"]
    row = summary["trials"][best["trial"] - 1]
    theta = ", ".join(f"{v:.4f}" for v in best["theta"])
    lines = [f"best: trial {best['trial']}, V = {best['V']:.5g}, θ = [{theta}]"]
    if row["impedance_rms"] is None:
        return lines
    parts = [
        f"  its arm missed the target impedance by {row['impedance_rms']:.3g} N RMS; "
        f"peak force {row['peak_force']:.3g} N after a start burst of {row['start_force']:.3g} N"
    ]
    if row["saturated_samples"]:
        parts.append(
            f"the torque limit held it back for {row['saturated_samples']} samples "
            f"({row['saturated_samples'] * period:.3g} s)"
        )
    if row["estimate_error"] is not None:
        parts.append(f"its parameter estimate ended {100 * row['estimate_error']:.2g} % off")
    lines.append("; ".join(parts))
    return lines


def arm_lines(choices: dict) -> list[str]:
    """The end effector, chain, locked joints and start a run drives (``Setup.choices``)."""
    picked = set(choices["picked"])
    locked = ", ".join(f"{k} = {v:.4g}" for k, v in choices["locked_joints"].items()) or "none"
    q0 = ", ".join(f"{v:.4g}" for v in choices["q0"])
    return [
        f"arm: end effector {choices['ee_frame']!r}"
        f"{' (picked: the tip of its chain)' if 'ee_frame' in picked else ''}, "
        f"chain {', '.join(choices['chain'])}; locked {locked}",
        f"  q0 = [{q0}]{' (picked)' if 'q0' in picked else ''}",
    ]


LEGEND = (
    "V: the cost (eq. 7), lower is better: tracking ∫ (x − x_t)ᵀQ(x − x_t) dt + force "
    "∫ f_extᵀR f_ext dt",
    "pred.: predicted before the trial; peak: largest |f_ext| after the start burst "
    "(the force at t = 0)",
    "imp.: RMS of M_D ẍ + C_D ẋ + G_D (x − x_r) − f_ext, 0 for an arm that obeys its target "
    "impedance",
    "saturated: ticks at a torque limit; θ: the reference's free parameters",
)
"""What the columns of the trial table mean (printed under it)."""


def with_refusals(table: list[str], history: LearningHistory) -> list[str]:
    """The trial table with a line for each θ refused before a trial, where it happened.

    Args:
        table: :func:`trial_table`'s lines (a header, then one line per trial).
        history: The run's history, whose ``screened_after`` places each refusal.
    """
    placed = history.screened_after
    if len(placed) != len(history.screened):  # a history that does not know: at the end
        placed = [len(table) - 1] * len(history.screened)
    lines = table[:1]
    for k in range(len(table)):
        for outcome, after in zip(history.screened, placed, strict=True):
            if after == k:
                theta = ", ".join(f"{v:.4f}" for v in outcome.theta)
                lines.append(f"{'–':>5}  not run, θ = [{theta}]: {outcome.screened}")
        lines.extend(table[k + 1 : k + 2])
    return lines


def print_run(result: RunResult, written: list[Path]) -> int:
    """Print the end of a run; returns the command's exit status (1 if no trial succeeded)."""
    summary = result.summary
    print("\n".join(with_refusals(trial_table(summary), result.history)))
    print("\n".join(LEGEND))
    for row in summary["trials"]:
        if row["status"] != "ok":
            print(f"trial {row['trial']} {row['status']}: {row['reason']}")
    for row in summary["trials"]:
        note = row.get("predicted", {}).get("note")
        if note:
            print(f"trial {row['trial']} predicted: {note}")
    if result.history.stopped:
        print(f"learning stopped: {result.history.stopped}")
    print("\n".join(best_trial_lines(summary, 1.0 / result.setup.gains.rate)))
    names = ["summary.json", "trials/", *(p.name for p in written)]
    print(f"results in {result.folder}/ ({', '.join(names)})")
    return 0 if summary["best"] is not None else 1
