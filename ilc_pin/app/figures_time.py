"""The figures against time: task axes, force, impedance error, estimates and L.

* ``axes.png`` (paper Fig. 10): ``x``, ``x_r`` and ``x_t`` per task
  coordinate, for the first and the best trial;
* ``force.png`` (Fig. 3): each force component and ``|f_ext|`` for every
  trial, its y range fitted to the framing trials after their start burst;
* ``impedance_error.png`` (arm plant): ε per axis and the impedance residual
  ``M_D ẍ + C_D ẋ + G_D (x − x_r) − f_ext`` of the first and the best trial,
  with the samples where the torque saturated shaded;
* ``estimates.png`` (arm plant): how the base-parameter estimates Ψ̂_b
  approach the truth in the first trial (where they adapt) and in the best
  one, each error as a fraction of its error at the start, and the
  Lyapunov function ``L`` and its two terms.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

import numpy as np

from ..experiment.setup import Setup
from ..sim.lyapunov import lyapunov_terms
from ..sim.metrics import impedance_residual, start_burst_end
from ..sim.rollout import Rollout
from .figures_canvas import Grid, new_axes
from .figures_common import (
    Figure,
    Trials,
    colormaps,
    coordinates,
    fitted_limits,
    listed,
    log_scale,
    note,
    place,
    rcParams,
    shade,
    unit,
)
from .kept import kept

FEW_PARAMETERS = 10
"""Up to this many base parameters, ``estimates.png`` names each estimate in its legend."""


FORCE_NORM_LABEL = "|$f_{ext}$| [N]"
RESIDUAL_TITLE = "residual $M_D$ẍ + $C_D$ẋ + $G_D$(x − $x_r$) − $f_{ext}$ (eq. 6)"
ERROR_LABEL = r"$\|\hat\Psi_b - \Psi_b\|_\Gamma$ (all)"
FRACTION_LABEL = r"$\tilde\Psi_{b,i}(t) \,/\, \tilde\Psi_{b,i}$(start of trial 1) [–]"
KINETIC = r"$\frac{1}{2} s^T M s$"
ESTIMATE = r"$\frac{1}{2} \tilde\Psi^T \Gamma \tilde\Psi$"
LYAPUNOV_TITLE = f"Lyapunov function $L$ = {KINETIC} + {ESTIMATE} (true $M$ and $\\Psi_b$)"
LYAPUNOV_TITLE_SIZE = 9
LEGEND_SIZE = 8
"""The formulas these figures write (mathtext), and the sizes [pt] of the texts that hold
them where they are not matplotlib's defaults: :func:`formulas` lists them for parsing
ahead."""


def _force_label(name: str) -> str:
    return f"$f_{name}$ [N]"


def _estimate_label(i: int) -> str:
    return f"$\\hat\\Psi_{{b,{i + 1}}}$"


def formulas(setup: Setup, names: Collection[str], parameters: int) -> list[tuple[str, Any]]:
    """The formulas the figures ``names`` of a run of ``setup`` write, each with its size.

    ``parameters`` is the number of base parameters (``estimates.png`` names
    each estimate if there are few). Each size is the text's, in points or
    by matplotlib's name (a label's, a title's), for
    :func:`~ilc_pin.app.figures_canvas.parse_ahead`.
    """
    label, title = rcParams["axes.labelsize"], rcParams["axes.titlesize"]
    texts: list[tuple[str, Any]] = []
    if "force.png" in names:
        components = coordinates(min(setup.arm.task_dim, 3))
        texts += [(_force_label(name), label) for name, _ in components]
        texts.append((FORCE_NORM_LABEL, label))
    if "impedance_error.png" in names:
        texts.append((RESIDUAL_TITLE, title))
    if "estimates.png" in names:
        few = parameters <= FEW_PARAMETERS
        texts += [(_estimate_label(i), LEGEND_SIZE) for i in range(parameters if few else 0)]
        texts += [(ERROR_LABEL, LEGEND_SIZE), (FRACTION_LABEL, label)]
        texts += [(LYAPUNOV_TITLE, LYAPUNOV_TITLE_SIZE), (KINETIC, LEGEND_SIZE)]
        texts.append((ESTIMATE, LEGEND_SIZE))
    return texts


def axes_grid(setup: Setup) -> Grid:
    """The grid of ``axes.png``: one row per task coordinate."""
    rows = len(coordinates(setup.arm.task_dim))
    return Grid(10.0, 1.2 + 1.9 * rows, rows, 1)


def force_grid(rows: int) -> Grid:
    """The grid of ``force.png``: one row per acting force component, and one for ``|f_ext|``."""
    return Grid(8.0, 1.2 + 1.9 * rows, rows, 1)


def impedance_grid(setup: Setup) -> Grid:
    """The grid of ``impedance_error.png``: ε and the residual of each task coordinate."""
    rows = len(coordinates(setup.arm.task_dim))
    return Grid(11.0, 1.4 + 1.8 * rows, rows, 2)


def estimates_grid(columns: int) -> Grid:
    """The grid of ``estimates.png``: the estimates and L of each trial shown (one or two)."""
    return Grid(5.5 + 4.5 * columns, 7.5, 2, columns, sharex="col", log_rows=(1,))


def axes_figure(setup: Setup, trials: Trials) -> Figure:
    """``x`` (solid), ``x_r`` (dashed) and ``x_t`` per task coordinate, first and best trial."""
    names = coordinates(setup.arm.task_dim)
    fig, grid = new_axes(axes_grid(setup))
    axes = grid[:, 0]
    shown = trials.highlighted()
    for row, (ax, (name, orientation)) in enumerate(zip(axes, names, strict=True)):
        for number in shown:
            r = trials.rollout(number)
            style = trials.style(number, label=_trial_label(trials, number) + ": x")
            style.pop("path_effects", None)
            ax.plot(r.t, r.x[:, row], **style)
            ax.plot(r.t, r.x_r[:, row], "--", color=style["color"], lw=1.1,
                    label=_trial_label(trials, number) + ": xᵣ")  # fmt: skip
        r = trials.rollout(shown[-1])
        ax.plot(r.t, r.x_t[:, row], "-.", color="purple", lw=1.6, label="task xₜ")
        limits = fitted_limits([trials.rollout(n).x[:, row] for n in shown] + [r.x_t[:, row]])
        if limits is not None:  # a reference far off the path does not flatten it
            low, high = limits
            refs = [trials.rollout(n).x_r[:, row] for n in shown]
            wide = fitted_limits(refs + [np.array([low, high])])
            if wide is not None and wide[1] - wide[0] <= 3 * (high - low):
                low, high = wide
            ax.set_ylim(low, high)
        ax.set_ylabel(f"{name} [{unit(orientation, 'position')}]")
        ax.grid(True, alpha=0.25)
    top = 0.5
    legend = fig.legend(*axes[0].get_legend_handles_labels(), loc="upper right", fontsize=8,
                        bbox_to_anchor=(1.0, 1.0 - top / fig.get_figheight()))  # fmt: skip
    axes[-1].set_xlabel("t [s]")
    which = " and ".join(_trial_label(trials, n) for n in shown)
    fig.suptitle(f"{setup.scenario.name}: task coordinates of {which}", fontsize=11)
    place(fig, top=top, gap=0.2, beside=[legend])
    return fig


def _trial_label(trials: Trials, number: int) -> str:
    return f"best trial {number}" if number == trials.best else f"trial {number}"


def force_figure(setup: Setup, trials: Trials) -> Figure:
    """Each force component and ``|f_ext|`` against time, every trial."""
    names = coordinates(min(setup.arm.task_dim, 3))
    p = len(names)
    acting = [k for k in range(p) if any(np.any(r.f_ext[:, k] != 0.0) for _, r in trials)]
    labels = [_force_label(names[k][0]) for k in acting] + [FORCE_NORM_LABEL]
    series = {
        n: [r.f_ext[:, k] for k in acting] + [np.linalg.norm(r.f_ext[:, :p], axis=1)]
        for n, r in trials
    }
    fig, grid = new_axes(force_grid(len(labels)))
    axes = grid[:, 0]
    starts = {n: _after_burst(trials.rollout(n)) for n in trials.framing}
    burst = max(starts.values(), default=0.0)
    clipped: set[int] = set()
    cut = False  # whether the start burst goes off the y range
    for row, (ax, label) in enumerate(zip(axes, labels, strict=True)):
        for number, rollout in trials:
            ax.plot(rollout.t, series[number][row], **trials.style(number))
        window = [series[n][row][trials.rollout(n).t >= start] for n, start in starts.items()]
        limits = fitted_limits(window, floor=1e-6)
        if limits is not None:
            ax.set_ylim(*limits)
            clipped |= {n for n, r in trials if _beyond(series[n][row][r.t >= burst], limits)}
            cut |= any(_beyond(series[n][row][r.t < burst], limits) for n, r in trials)
        if burst > 0:
            ax.axvspan(0.0, burst, color="0.8", alpha=0.5, lw=0, label="start burst")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.25)
    handles, _ = axes[-1].get_legend_handles_labels()
    axes[0].legend(handles=handles + trials.proxies(), fontsize=7, loc="best")
    axes[-1].set_xlabel("t [s]")
    if burst > 0:
        peak = max(float(series[n][-1][r.t < burst].max(initial=0.0)) for n, r in trials)
        clip = f"; the burst, up to {peak:.3g} N, is clipped" if cut else ""
        scope = f"after the start burst (t > {burst:.2g} s{clip})"
    else:
        scope = "over the whole trial"
    lines = [f"{setup.scenario.name}: interaction force per trial",
             f"y range fitted to the feasible trials {scope}"]  # fmt: skip
    if clipped:
        lines.append(f"{listed(sorted(clipped))} leave the y range")
    idle = [names[k][0] for k in range(p) if k not in acting]
    if idle:
        lines.append(f"{', '.join('f_' + n for n in idle)} = 0 in every trial (not drawn)")
    fig.suptitle("\n".join(lines), fontsize=10)
    place(fig, top=0.25 + 0.17 * len(lines), right=0.8, gap=0.2)  # the colourbar's labels
    trials.colorbar(fig, list(axes), fraction=0.06, pad=0.03)
    return fig


def _after_burst(rollout: Rollout) -> float:
    """The time [s] at which a trial's start burst of force is over (0 without one).

    The burst is the one the metrics name (:func:`~ilc_pin.sim.metrics.start_burst_end`).
    """
    end = start_burst_end(np.linalg.norm(rollout.f_ext, axis=1))
    return float(rollout.t[min(end, len(rollout.t) - 1)]) if end > 0 else 0.0


def _beyond(values: np.ndarray, limits: tuple[float, float]) -> bool:
    """Whether any finite value lies outside ``limits``."""
    shown = values[np.isfinite(values)]
    return bool(np.any(shown < limits[0]) or np.any(shown > limits[1]))


def impedance_figure(setup: Setup, trials: Trials) -> Figure:
    """ε per axis and the impedance residual, first and best trial, saturation shaded."""
    names = coordinates(setup.arm.task_dim)
    fig, axes = new_axes(impedance_grid(setup))
    shown = [n for n in trials.highlighted() if trials.rollout(n).plant == "arm"]
    eps = {n: trials.rollout(n).eps for n in shown}
    residuals = {n: impedance_residual(trials.rollout(n), setup.impedance) for n in shown}
    for row, (name, orientation) in enumerate(names):
        panels = (
            (axes[row, 0], eps, "ε", "velocity"),
            (axes[row, 1], residuals, "residual", "force"),
        )
        for ax, data, what, kind in panels:
            for number in shown:
                r = trials.rollout(number)
                style = trials.style(number, label=_trial_label(trials, number))
                style.pop("path_effects", None)
                ax.plot(r.t, data[number][:, row], **style)
                shade(ax, r.t, r.saturated, style["color"],
                      f"torque saturated ({_trial_label(trials, number)})")  # fmt: skip
            ax.axhline(0.0, color="0.5", lw=0.6)
            ax.set_ylabel(f"{what} {name} [{unit(orientation, kind)}]")
            ax.grid(True, alpha=0.25)
    axes[0, 0].set_title("impedance error ε = ẋ + Ξx − xₐ", y=1.0)
    axes[0, 1].set_title(RESIDUAL_TITLE, y=1.0)
    legend = fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center",
                        ncol=4, fontsize=8, frameon=False)  # fmt: skip
    saturated = [n for n in shown if trials.rollout(n).saturated.any()]
    status = (f"the torque saturated in {listed(saturated)} (shaded)" if saturated
              else "the torque never saturated")  # fmt: skip
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{setup.scenario.name}: how far the arm is from its target impedance; "
                 f"{status}", fontsize=11)  # fmt: skip
    place(fig, top=0.75, gap=0.2, below=[legend])
    return fig


FRACTION_FRAME = 3.0
"""The largest error fraction ``estimates.png`` shows (3: three times as wrong as at the start)."""


def estimates_figure(setup: Setup, trials: Trials, number: int) -> Figure:
    """The estimates Ψ̂_b and ``L`` in the first arm trial, beside trial ``number`` (the best).

    The first trial is where the estimate adapts; by the best trial it has
    usually converged. Each estimate's error is drawn as a fraction of its
    error when the first trial began, ``(Ψ̂_i − Ψ_i) / (Ψ̂_i(0) − Ψ_i)``, so
    that every axis has one unit (a fraction, [–]; ``L`` in [J]) although the
    base parameters mix kg, kg·m and kg·m². Parameters the first estimate
    had right are left out (their fraction is undefined), and said so. A
    parameter the first estimate had nearly right has a fraction that can
    reach 10⁵; the axis shows ±:data:`FRACTION_FRAME` then, and the title
    says how many leave it.
    """
    truth, adaptation = estimation_frame(setup)
    arm = [n for n, r in trials if r.plant == "arm" and r.psi.ndim == 2 and r.psi.shape[1] > 0]
    shown = sorted({arm[0], number}) if arm else [number]
    start = trials.rollout(shown[0]).psi[0] - truth  # the error when the first trial began
    scale = np.maximum(np.abs(truth), 1e-12)
    wrong = np.flatnonzero(np.abs(start) > 1e-9 * scale)
    r = len(truth)
    few = r <= FEW_PARAMETERS
    colours = _parameter_colours(r)
    fig, axes = new_axes(estimates_grid(len(shown)))
    for ax in axes[0, 1:]:  # one fraction scale across; L keeps each trial's own decades
        ax.sharey(axes[0, 0])
    gamma = 1.0 / adaptation  # Γ, per base parameter
    initial = float(np.sqrt(np.sum(gamma * start**2))) or 1.0
    outside: set[int] = set()  # the parameters whose fraction leaves ±FRACTION_FRAME
    for column, trial in enumerate(shown):
        rollout = trials.rollout(trial)
        ax = axes[0, column]
        error = rollout.psi - truth
        with np.errstate(invalid="ignore"):
            far = np.nanmax(np.abs(error[:, wrong] / start[wrong]), axis=0, initial=0.0)
        outside.update(int(i) for i in wrong[far > FRACTION_FRAME])
        for i in wrong:
            label = _estimate_label(int(i)) if few else None
            ax.plot(rollout.t, error[:, i] / start[i], color=colours[i],
                    lw=1.2 if few else 0.6, alpha=0.85, label=label)  # fmt: skip
        weighted = np.sqrt(np.einsum("ki,ki->k", error, error * gamma)) / initial
        ax.plot(rollout.t, weighted, color="black", lw=2.2, label=ERROR_LABEL)
        ax.axhline(0.0, color="0.4", ls="--", lw=0.8)
        ax.set_ylabel(FRACTION_LABEL)
        ax.set_title(_trial_label(trials, trial), fontsize=10, y=1.0)
        ax.grid(True, alpha=0.25)
        _draw_lyapunov(axes[1, column], setup, rollout, truth, adaptation)
        axes[1, column].title.set_fontsize(LYAPUNOV_TITLE_SIZE)
        axes[1, column].set_xlabel("t [s]")
    legends = [axes[0, -1].legend(fontsize=LEGEND_SIZE, loc="center left",
                                  bbox_to_anchor=(1.0, 0.5))]  # fmt: skip
    legends += _lyapunov_legend(axes[1, -1])
    left = r - len(wrong)
    lines = [f"{setup.scenario.name}: how the estimates of the {r} base parameters adapt "
             f"(1: as wrong as at the start, 0: the truth)"]  # fmt: skip
    notes = [f"{left} the initial estimate had right are not drawn"] if left else []
    if outside:
        axes[0, 0].set_ylim(-FRACTION_FRAME, FRACTION_FRAME)
        notes.append(
            f"{len(outside)} whose first error was small leave the ±{FRACTION_FRAME:g} frame"
        )
    if notes:
        lines.append("; ".join(notes))
    fig.suptitle("\n".join(lines), fontsize=11)
    place(fig, top=0.4 + 0.2 * len(lines), gap=0.45, beside=legends)
    return fig


_FRAMES: dict[int, tuple[np.ndarray, np.ndarray]] = {}
""":func:`estimation_frame` of each setup alive, by its ``id``."""


def estimation_frame(setup: Setup) -> tuple[np.ndarray, np.ndarray]:
    """The plant's base parameters Ψ_b and the adaptation gain of each, once per setup.

    They need a controller, whose compiled functions take 0.08 s to load: the
    output process makes them while the trials run
    (:mod:`ilc_pin.app.output_workers`).
    """

    def make() -> tuple[np.ndarray, np.ndarray]:
        controller = setup.controller()
        truth = controller.reg.base.project(setup.true_arm.inertial_parameters())
        return truth, np.asarray(controller.adaptation, dtype=float)

    return kept(_FRAMES, setup, make)


def _positive(values: np.ndarray) -> np.ndarray:
    """``values`` with the samples a log axis cannot show (≤ 0, not finite) as NaN."""
    values = np.asarray(values, dtype=float)
    return np.where(np.isfinite(values) & (values > 0), values, np.nan)


def _parameter_colours(r: int) -> list[Any]:
    cmap = colormaps["tab10" if r <= 10 else "viridis"]
    return [cmap(i if r <= 10 else i / max(r - 1, 1)) for i in range(r)]


def lyapunov_of(setup: Setup, rollout: Rollout, truth: np.ndarray, adaptation: Any) -> Any:
    """A trial's ``[½ sᵀ M s, ½ Ψ̃ᵀ Γ Ψ̃]`` (K, 2): as recorded, or from its ``s``; None without."""
    if rollout.lyapunov.shape == (len(rollout.t), 2) and np.isfinite(rollout.lyapunov).all():
        return rollout.lyapunov
    s = rollout.s
    if s.ndim != 2 or s.shape != rollout.q.shape or s.shape[1] == 0:
        return None
    return lyapunov_terms(rollout, setup.true_arm, truth, adaptation)


def _draw_lyapunov(
    ax: Any, setup: Setup, rollout: Rollout, truth: np.ndarray, adaptation: Any
) -> None:
    terms = lyapunov_of(setup, rollout, truth, adaptation)
    ax.set_ylabel("L [J]")
    ax.set_title(LYAPUNOV_TITLE, y=1.0)
    ax.grid(True, which="both", alpha=0.25)
    log_scale(ax)
    if terms is None:
        note(ax, "L needs the sliding variable s, which this trial did not record")
        return
    total = terms.sum(axis=1)
    ax.plot(rollout.t, _positive(total), color="black", lw=3.0, alpha=0.6, label="L")
    ax.plot(rollout.t, _positive(terms[:, 0]), color="tab:blue", lw=1.1, label=KINETIC)
    ax.plot(rollout.t, _positive(terms[:, 1]), color="tab:orange", lw=1.1, label=ESTIMATE)
    values = _positive(terms)
    if np.isfinite(values).any():  # down to the smallest term, at most 6 decades below L
        top = float(np.nanmax(_positive(total)))
        ax.set_ylim(max(float(np.nanmin(values)), 1e-6 * top) / 2, 2 * top)


def _lyapunov_legend(ax: Any) -> list[Any]:
    """The legend of an L panel, beside it (none if it has no lines)."""
    if not ax.get_legend_handles_labels()[0]:
        return []
    return [ax.legend(fontsize=LEGEND_SIZE, loc="center left", bbox_to_anchor=(1.0, 0.5))]
