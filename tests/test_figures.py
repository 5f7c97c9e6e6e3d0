"""The figures of a results folder: every PNG drawn, not blank, with units, showing the run."""

from __future__ import annotations

import dataclasses
import io
import os
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from PIL import Image  # noqa: E402

from ilc_pin.app.figures import (  # noqa: E402
    key_label,
    learning_figure,
    sweep_figure,
    sweep_plot,
    write_figures,
)
from ilc_pin.app.figures_common import Trials, integer_ticks  # noqa: E402
from ilc_pin.app.figures_space import trajectories_figure  # noqa: E402
from ilc_pin.app.figures_time import (  # noqa: E402
    axes_figure,
    estimates_figure,
    estimates_grid,
    force_figure,
    impedance_figure,
)
from ilc_pin.app.output_workers import COST  # noqa: E402
from ilc_pin.experiment.run import RunResult, run  # noqa: E402
from ilc_pin.experiment.scenario import Scenario  # noqa: E402
from ilc_pin.learning.outcome import LearningHistory, TrialOutcome  # noqa: E402
from ilc_pin.sim.lyapunov import lyapunov_terms  # noqa: E402
from ilc_pin.sim.metrics import impedance_residual  # noqa: E402

ARM_FIGURES = [
    "trajectories.png",
    "axes.png",
    "force.png",
    "impedance_error.png",
    "estimates.png",
    "learning.png",
]


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """Four trials of the paper's Scenario 1 on the arm plant (it starts inside the field)."""
    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 4})
    return run(scenario, tmp_path_factory.mktemp("figures") / "arm")


@pytest.fixture(scope="module")
def written(arm_run: RunResult) -> list[Path]:
    return write_figures(arm_run.folder, arm_run.setup, arm_run.history)


def altered(history: LearningHistory, index: int, **changes) -> LearningHistory:
    """A copy of ``history`` whose trial ``index`` (from 0) has its rollout changed."""
    outcomes = list(history.outcomes)
    o = outcomes[index]
    assert o.rollout is not None
    rollout = dataclasses.replace(o.rollout, **changes)
    cost = None if rollout.failed else o.cost
    outcomes[index] = TrialOutcome(o.theta, cost, o.residual, rollout)
    return LearningHistory(outcomes)


def labelled(fig) -> list:
    """The axes that show data (not colourbars), each checked to give the units of its axes.

    Stacked axes share the time axis, labelled on the bottom one; the trial
    number (learning.png) has no unit.
    """
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.axison]
    for ax in axes:
        assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), ax.get_ylabel()
        assert "[" in ax.get_xlabel() or ax.get_xlabel() in ("", "trial"), ax.get_xlabel()
    assert any(ax.get_xlabel() for ax in axes)
    return axes


def test_every_figure_is_written_and_shows_something(written: list[Path]) -> None:
    assert [p.name for p in written] == ARM_FIGURES
    for path in written:
        pixels = np.asarray(Image.open(path).convert("RGB")).astype(float)
        assert pixels.std() > 10, path.name
        colours = np.unique(pixels.reshape(-1, 3)[::7], axis=0)
        assert len(colours) > 50, path.name  # lines, text and fills, not a flat image


def assert_laid_out(fig) -> None:
    """Nothing drawn leaves the page, and no axis's labels, title or legend cover other axes.

    Checked on the drawn figure (aspect applied, ticks placed), in pixels.
    """
    fig.savefig(io.BytesIO(), format="png")
    renderer = fig.canvas.get_renderer()
    page = fig.bbox.padded(1.0)

    def on_page(box, what: str) -> None:
        assert page.x0 <= box.x0 and box.x1 <= page.x1, f"{what} leaves the page sideways"
        assert page.y0 <= box.y0 and box.y1 <= page.y1, f"{what} leaves the page at the top or foot"

    shown = [t for t in (fig._suptitle, *fig.texts) if t is not None and t.get_text()]
    for artist in [*shown, *fig.legends]:
        on_page(artist.get_window_extent(renderer), type(artist).__name__)
    areas = [ax.get_window_extent(renderer) for ax in fig.axes]
    for k, ax in enumerate(fig.axes):
        name = named(ax)
        on_page(ax.get_tightbbox(renderer), name)
        around = [ax.xaxis.get_tightbbox(renderer), ax.yaxis.get_tightbbox(renderer)]
        around += [t.get_window_extent(renderer) for t in (ax.title,) if t.get_text()]
        around += [ax.get_legend().get_window_extent(renderer)] if ax.get_legend() else []
        for j, area in enumerate(areas):
            if j == k or not fig.axes[j].axison:
                continue
            inner = area.padded(-1.0)
            covered = any(b is not None and b.overlaps(inner) for b in around)
            assert not covered, f"the labels of {name!r} cover {named(fig.axes[j])!r}"


def named(ax) -> str:
    return ax.get_ylabel() or ax.get_label()


def test_no_figure_cuts_off_a_label_or_covers_a_neighbour(arm_run: RunResult) -> None:
    trials = Trials.from_history(arm_run.history)
    setup = arm_run.setup
    assert trials.best is not None
    for fig in (
        trajectories_figure(setup, trials),
        axes_figure(setup, trials),
        force_figure(setup, trials),
        impedance_figure(setup, trials),
        estimates_figure(setup, trials, trials.best),
        learning_figure(setup, arm_run.history, trials),
    ):
        assert_laid_out(fig)


def test_figures_of_huge_numbers_keep_every_label_on_the_page(
    arm_run: RunResult, tmp_path: Path, monkeypatch
) -> None:
    """Forces of 10⁵ N, and a parameter the first estimate had right to 10⁻⁸ of its error.

    As a Doosan M1013 and a Gen3 drew them: seven-digit tick labels ran off
    the page and into the next panel, and an error fraction of −7×10⁵
    squashed every other estimate flat. The figures are captured as
    ``write_figures`` saves them.
    """
    import ilc_pin.app.figures as figures

    setup = arm_run.setup
    truth = setup.controller().reg.base.project(setup.true_arm.inertial_parameters())
    history = arm_run.history
    for i, outcome in enumerate(history.outcomes):
        r = outcome.rollout
        assert r is not None
        psi = r.psi.copy()
        if i == 0:  # parameter 1 starts 10⁻⁸ of its later error from the truth
            psi[:, 0] = truth[0] + (psi[:, 0] - psi[0, 0]) + 1e-8 * np.ptp(psi[:, 0])
        history = altered(history, i, f_ext=1e5 * r.f_ext, f_measured=1e5 * r.f_measured, psi=psi)
    drawn = {}
    monkeypatch.setattr(
        figures, "save", lambda fig, path: drawn.setdefault(path.name, fig) and path
    )
    write_figures(tmp_path, setup, history)
    assert sorted(drawn) == sorted(ARM_FIGURES)
    for name, fig in drawn.items():
        assert_laid_out(fig)
        for ax in fig.axes:
            labels = [t.get_text() for t in (*ax.get_yticklabels(), *ax.get_xticklabels())]
            assert max(map(len, labels), default=0) <= 6, (name, labels)
    estimates = drawn["estimates.png"]
    assert estimates.axes[0].get_ylim() == (-3.0, 3.0)
    trials = Trials.from_history(arm_run.history)
    before = estimates_figure(setup, trials, trials.best)._suptitle.get_text()
    found = re.search(r"(\d+) whose first error was small leave the ±3 frame", before)
    outside = int(found.group(1)) if found else 0
    title = estimates._suptitle.get_text()
    assert f"{outside + 1} whose first error was small leave the ±3 frame" in title, (before, title)


def test_trajectories_show_the_best_path_over_a_fitted_frame(arm_run: RunResult) -> None:
    trials = Trials.from_history(arm_run.history)
    fig = trajectories_figure(arm_run.setup, trials)
    (ax,) = labelled(fig)
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    best = trials.best
    assert best is not None
    (line,) = [li for li in ax.get_lines() if li.get_label().startswith(f"best: trial {best}, V")]
    assert np.array_equal(line.get_xdata(), trials.rollout(best).x[:, 0])
    assert line.get_linewidth() > 2
    references = [li for li in ax.get_lines() if li.get_linestyle() == "--" and li.get_lw() < 1]
    assert len(references) == len(trials)
    (low_x, high_x), (low_y, high_y) = ax.get_xlim(), ax.get_ylim()
    for number in trials.framing:
        x = trials.rollout(number).x
        assert low_x <= x[:, 0].min() and x[:, 0].max() <= high_x
        assert low_y <= x[:, 1].min() and x[:, 1].max() <= high_y
    (bar,) = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert [float(t) for t in bar.get_yticks()] == [1.0, 2.0, 3.0, 4.0]


def test_a_wild_trial_is_clipped_and_named_and_a_failed_one_dotted(arm_run: RunResult) -> None:
    first = arm_run.history.outcomes[0].rollout
    assert first is not None
    wild = altered(arm_run.history, 0, x=first.x * 30.0)
    history = altered(wild, 1, status="failed", reason="test")
    trials = Trials.from_history(history)
    assert 1 not in trials.framing and 2 not in trials.framing
    fig = trajectories_figure(arm_run.setup, trials)
    ax = fig.axes[0]
    assert ax.get_xlim()[1] < 30.0 * np.abs(first.x[:, 0]).max() / 5
    notes = [t.get_text() for t in ax.texts]
    assert any("trial 1: path leaves the frame" in t for t in notes), notes
    dotted = [li for li in ax.get_lines() if li.get_linestyle() == ":"]
    assert any(np.array_equal(li.get_xdata(), trials.rollout(2).x[:, 0]) for li in dotted)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "failed/degraded trials (dotted)" in legend
    assert any(t.startswith("best: trial") for t in legend)


@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """Two trials of the Panda's wall task (xyz) on the ideal plant."""
    scenario = Scenario.load("panda-wall").with_overrides(
        **{"learning.trials": 2, "learning.plant": "ideal"}
    )
    return run(scenario, tmp_path_factory.mktemp("figures") / "panda")


def test_a_spatial_task_has_three_views(spatial_run: RunResult, tmp_path: Path) -> None:
    result = spatial_run
    trials = Trials.from_history(result.history)
    fig = trajectories_figure(result.setup, trials)
    views = labelled(fig)
    assert {(ax.get_xlabel(), ax.get_ylabel()) for ax in views} == {
        ("x [m]", "z [m]"),
        ("y [m]", "z [m]"),
        ("x [m]", "y [m]"),
    }
    axes = axes_figure(result.setup, trials)
    assert [ax.get_ylabel() for ax in labelled(axes)] == ["x [m]", "y [m]", "z [m]"]
    for drawn in (fig, axes, force_figure(result.setup, trials)):
        assert_laid_out(drawn)
    names = [p.name for p in write_figures(tmp_path, result.setup, result.history)]
    assert names == ["trajectories.png", "axes.png", "force.png", "learning.png"]  # ideal plant


def test_axes_have_one_row_per_task_coordinate(arm_run: RunResult) -> None:
    trials = Trials.from_history(arm_run.history)
    fig = axes_figure(arm_run.setup, trials)
    rows = labelled(fig)
    assert [ax.get_ylabel() for ax in rows] == ["x [m]", "y [m]"]
    assert rows[-1].get_xlabel() == "t [s]"
    best = trials.rollout(trials.best)
    for k, ax in enumerate(rows):
        data = [li.get_ydata() for li in ax.get_lines()]
        assert any(np.array_equal(d, best.x[:, k]) for d in data)
        assert any(np.array_equal(d, best.x_r[:, k]) for d in data)
        assert any(np.array_equal(d, best.x_t[:, k]) for d in data)


def test_force_components_and_the_start_burst_left_out_of_the_range(arm_run: RunResult) -> None:
    trials = Trials.from_history(arm_run.history)
    fig = force_figure(arm_run.setup, trials)
    rows = labelled(fig)
    assert [ax.get_ylabel() for ax in rows] == ["$f_x$ [N]", "$f_y$ [N]", "|$f_{ext}$| [N]"]
    magnitude = rows[-1]
    start = max(np.linalg.norm(r.f_ext[0]) for r in trials.rollouts)
    later = max(np.linalg.norm(r.f_ext[r.t > 0.5], axis=1).max() for r in trials.rollouts)
    assert start > 1.5 * later  # Scenario 1 starts inside the field
    low, high = magnitude.get_ylim()
    assert later <= high < start
    assert "after the start burst" in fig.get_suptitle()


def test_impedance_error_and_residual_with_saturation_shaded(arm_run: RunResult) -> None:
    rollout = arm_run.history.outcomes[0].rollout
    assert rollout is not None
    saturated = np.zeros(len(rollout.t), dtype=bool)
    saturated[500:800] = True
    history = altered(arm_run.history, 0, saturated=saturated)
    trials = Trials.from_history(history)
    fig = impedance_figure(arm_run.setup, trials)
    panels = labelled(fig)
    assert [ax.get_ylabel() for ax in panels] == [
        "ε x [m/s]",
        "residual x [N]",
        "ε y [m/s]",
        "residual y [N]",
    ]
    residual = impedance_residual(trials.rollout(1), arm_run.setup.impedance)
    assert any(np.array_equal(li.get_ydata(), residual[:, 1]) for li in panels[3].get_lines())
    eps = trials.rollout(1).eps
    assert any(np.array_equal(li.get_ydata(), eps[:, 0]) for li in panels[0].get_lines())
    shaded = [c for c in panels[0].collections if "torque saturated" in str(c.get_label())]
    assert shaded and "the torque saturated in trial 1" in fig.get_suptitle()


def test_estimates_show_the_first_trial_beside_the_best_one_unit_per_axis(
    arm_run: RunResult,
) -> None:
    """The first trial (where Ψ̂ adapts) beside the best; errors as fractions of the first's."""
    trials = Trials.from_history(arm_run.history)
    best = trials.best
    assert best is not None and best != 1
    fig = estimates_figure(arm_run.setup, trials, best)
    first_errors, best_errors, first_l, best_l = labelled(fig)
    assert [first_errors.get_title(), best_errors.get_title()] == ["trial 1", f"best trial {best}"]
    controller = arm_run.setup.controller()
    truth = controller.reg.base.project(arm_run.setup.true_arm.inertial_parameters())
    start = trials.rollout(1).psi[0] - truth
    for ax, number in ((first_errors, 1), (best_errors, best)):
        assert ax.get_ylabel().endswith("[–]")
        rollout = trials.rollout(number)
        fractions = [li.get_ydata() for li in ax.get_lines() if li.get_label().startswith("$\\hat")]
        i = int(np.argmax(np.abs(start)))  # the most wrong parameter, drawn as a fraction
        assert any(np.allclose(f, (rollout.psi[:, i] - truth[i]) / start[i]) for f in fractions)
    (norm,) = [li for li in first_errors.get_lines() if "(all)" in str(li.get_label())]
    assert norm.get_ydata()[0] == pytest.approx(1.0)  # as wrong as at the start
    assert abs(norm.get_ydata()[-1]) < 0.5  # the first trial's adaptation: most of the way
    for ax, number in ((first_l, 1), (best_l, best)):
        assert ax.get_yscale() == "log" and ax.get_ylabel() == "L [J]"
        rollout = trials.rollout(number)
        terms = lyapunov_terms(rollout, arm_run.setup.true_arm, truth, controller.adaptation)
        (total,) = [li for li in ax.get_lines() if li.get_label() == "L"]
        assert np.allclose(total.get_ydata(), terms.sum(axis=1))


def test_learning_has_integer_trial_ticks_and_marks_failed_trials(arm_run: RunResult) -> None:
    history = altered(arm_run.history, 2, status="degraded", reason="test")
    trials = Trials.from_history(history)
    fig = learning_figure(arm_run.setup, history, trials)
    top, bottom = labelled(fig)
    assert bottom.get_xlabel() == "trial"
    assert [float(t) for t in bottom.get_xticks()] == [1.0, 2.0, 3.0, 4.0]
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert "failed/degraded trial" in legend
    assert any(t.startswith("best: trial") for t in legend)
    (failed,) = [li for li in top.get_lines() if li.get_label() == "failed/degraded trial"]
    assert list(failed.get_xdata()) == [3]
    assert [t.get_text() for t in bottom.get_legend().get_texts()] == ["P₁ x [m]", "P₁ y [m]"]


def test_trial_ticks_are_integers() -> None:
    assert integer_ticks(1) == [1]
    assert integer_ticks(12) == list(range(1, 13))
    assert integer_ticks(20) == list(range(1, 21, 2))
    assert integer_ticks(50) == [1, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    for count in (13, 99, 101, 2000):
        ticks = integer_ticks(count)
        assert all(isinstance(t, int) and 1 <= t <= count for t in ticks) and len(ticks) <= 11


def test_sweep_axes_name_their_units(tmp_path: Path) -> None:
    rows = [
        {
            "success": True,
            "environment.stiffness": k,
            "cost.Q": q,
            "seed": s,
            "V": k * q + s,
            "rms_distance": 0.01 * k,
        }  # fmt: skip
        for k in (10.0, 100.0, 500.0)
        for q in (1.0, 100.0)
        for s in (0, 1)
    ]
    swept = ["environment.stiffness", "cost.Q", "seed"]
    fig = sweep_plot("test", swept, set(), rows)
    assert fig is not None
    xlabels = [ax.get_xlabel() for ax in fig.axes]
    assert xlabels == ["environment.stiffness [N/m]"] * 2 + ["cost.Q"] * 2
    assert key_label("impedance.C_D") == "impedance.C_D [N·s/m]" and key_label("seed") == "seed"
    path = sweep_figure(tmp_path / "sweep.png", "test", swept, set(), rows)
    assert path is not None and path.stat().st_size > 20_000
    assert sweep_figure(tmp_path / "none.png", "test", ["seed"], set(), rows) is None


def test_a_trial_without_its_sliding_variable_says_why_l_is_missing(arm_run: RunResult) -> None:
    rollout = arm_run.history.outcomes[0].rollout
    assert rollout is not None
    history = altered(
        arm_run.history, 0, s=np.zeros((0, 0)), lyapunov=np.full((len(rollout.t), 2), np.nan)
    )
    fig = estimates_figure(arm_run.setup, Trials.from_history(history), 1)
    lyapunov = labelled(fig)[-1]
    assert not lyapunov.get_lines()
    assert any("did not record" in t.get_text() for t in lyapunov.texts)


def test_figures_prepared_while_the_trials_run_are_the_figures_made_then(
    arm_run: RunResult, spatial_run: RunResult, tmp_path: Path
) -> None:
    """The output process makes the likely axes and parses the formulas ahead: the same pixels.

    Every figure of a planar arm run, and the trajectories' three views and
    the figures with rows per task coordinate of a spatial ideal one (three
    rows; a 4-row ``force.png`` grid is made and not asked for), each drawn
    once as they are made then, and once on axes made ahead (with their
    ticks) with their formulas parsed ahead, in this process: the second
    drawing parses no formula.
    """
    from matplotlib.mathtext import MathTextParser

    from ilc_pin.app import figures_canvas
    from ilc_pin.app.figures import prepare

    parsed = MathTextParser._parse_cached
    spatial = ["trajectories.png", "axes.png", "force.png"]
    for result, names in ((arm_run, ARM_FIGURES), (spatial_run, spatial)):
        folders = {kind: tmp_path / result.setup.scenario.name / kind for kind in ("new", "ahead")}
        for folder in folders.values():
            folder.mkdir(parents=True)
        parsed.cache_clear()
        fresh = write_figures(folders["new"], result.setup, result.history, only=names)
        parsed.cache_clear()
        prepare(result.setup, names)
        before = parsed.cache_info()
        ahead = write_figures(folders["ahead"], result.setup, result.history, only=names)
        after = parsed.cache_info()
        unused = sum(len(v) for v in figures_canvas._AHEAD.values())
        figures_canvas._AHEAD.clear()
        assert [p.name for p in ahead] == names
        assert unused == 1  # the force grid of the row count that did not act
        assert after.misses == before.misses  # every formula was parsed ahead
        assert after.hits > before.hits  # and the figures wrote some
        for a, b in zip(fresh, ahead, strict=True):
            assert a.read_bytes() == b.read_bytes(), a.name


@pytest.mark.skipif(not hasattr(os, "fork"), reason="the output processes are forked")
def test_a_forked_process_parses_its_formulas_again_with_fonts_of_its_own() -> None:
    """A formula parsed before a fork is parsed again in the child, not drawn from the parent's.

    A parsed formula holds the open font files it was parsed with; a child
    drawing from the parent's would read those files at the offset the two
    share, and the output processes draw side by side (a glyph read while
    the other process moved the offset came out wrong: FreeType's "too many
    hints"). The child's drawing parses the formula once, as a new process
    would, and the parent's cache is left as it was.
    """
    from matplotlib.mathtext import MathTextParser

    from ilc_pin.app.figures_canvas import new_figure, parse_ahead

    formula = r"$\hat\Psi_{b,7} + \frac{1}{2} s^T M s$"
    parse_ahead([(formula, 10)])
    parsed = MathTextParser._parse_cached
    reader, writer = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: draw the formula, say how many parses that took
        try:
            before = parsed.cache_info().misses
            fig = new_figure(4.0, 1.0, layout=None)
            fig.text(0.05, 0.5, formula, fontsize=10)
            fig.savefig(io.BytesIO(), format="png")
            os.write(writer, str(parsed.cache_info().misses - before).encode())
        finally:
            os._exit(0)
    os.close(writer)
    answer = os.read(reader, 100)
    os.close(reader)
    os.waitpid(pid, 0)
    assert answer == b"1"
    before = parsed.cache_info().misses
    parse_ahead([(formula, 10)])  # the parent's is still there
    assert parsed.cache_info().misses == before


def test_a_preparation_stopped_when_the_run_ends_leaves_the_rest_to_the_figures(
    arm_run: RunResult, tmp_path: Path
) -> None:
    """The output process stops preparing when the run ends: the costliest figure's part first.

    Stopped after its first step, only ``estimates.png``'s axes are made
    (the figure the output process draws itself); that figure and one whose
    part was left undone (``force.png``) are the same bytes as prepared in
    full.
    """
    names = ["force.png", "estimates.png"]
    from ilc_pin.app import figures_canvas
    from ilc_pin.app.figures import prepare

    figures_canvas._AHEAD.clear()
    steps = iter([True])
    costliest_first = sorted(ARM_FIGURES, key=lambda name: -COST[name])  # the warm-up's order
    prepare(arm_run.setup, costliest_first, lambda: next(steps, False))
    made = {shape: len(figs) for shape, figs in figures_canvas._AHEAD.items()}
    assert made == {estimates_grid(2): 1}
    for kind in ("stopped", "full"):
        (tmp_path / kind).mkdir()
    stopped = write_figures(tmp_path / "stopped", arm_run.setup, arm_run.history, only=names)
    figures_canvas._AHEAD.clear()
    prepare(arm_run.setup, costliest_first)
    full = write_figures(tmp_path / "full", arm_run.setup, arm_run.history, only=names)
    figures_canvas._AHEAD.clear()
    for a, b in zip(stopped, full, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
