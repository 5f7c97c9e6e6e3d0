"""The ``ilc-pin`` command."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

from ..errors import ConfigError, IlcPinError
from ..model.structure import TASK_DIMENSIONS
from ..version import __version__
from . import streams
from .export_command import add_export_parser
from .info import show_info
from .options import add_scenario_options, parse_sets, resumed_scenario, scenario_from_args
from .trials_cli import add_trials_parser


def _progress(total: int):
    """A tqdm bar over trials that shows V and θ of the last one."""
    import numpy as np
    from tqdm import tqdm

    bar = tqdm(total=total, unit="trial", dynamic_ncols=True)

    def on_trial(index: int, outcome) -> None:
        theta = np.array2string(outcome.theta, precision=3, separator=", ")
        value = f"{outcome.value:.4g}" if outcome.feasible else "failed"
        bar.set_postfix_str(f"V={value} θ={theta}")
        bar.update(1)

    return bar, on_trial


def _default_folder(name: str) -> Path:
    """``results/<name>``, or ``results/<name>-2``, ... : the first that does not exist yet.

    The name is made a plain name (:func:`~ilc_pin.experiment.limits.plain_name`),
    one path component, so the folder is always inside ``results/``.
    """
    from ..experiment.limits import plain_name

    plain = plain_name(name, fallback="run")
    folder = Path("results") / plain
    k = 2
    while folder.exists():
        folder = Path("results") / f"{plain}-{k}"
        k += 1
    return folder


def _run(args: argparse.Namespace) -> int:
    from ..experiment.results import check_folder, claim_folder
    from ..experiment.run import check_resume, run, trial_workers
    from ..experiment.setup import build
    from ..sim.engines import wall_clock
    from .output_workers import drawn_beside
    from .run_report import arm_lines, print_run

    if args.resume:
        folder = Path(args.resume)
        scenario = resumed_scenario(args, check_resume(folder))  # before any progress bar
    else:
        scenario = scenario_from_args(args)
        folder = Path(args.out) if args.out else _default_folder(scenario.name)
        if args.realtime and scenario.learning.plant != "arm":
            raise ConfigError("--realtime runs the arm plant as a robot; leave out --plant ideal")
    trial_workers(scenario, args.workers)  # refused before the build's time is spent
    trials = scenario.learning.trials
    timed = " in real time" if wall_clock(scenario.plant.engine) else ""
    print(
        f"scenario {scenario.name}: {scenario.learning.learner} learner, "
        f"{trials} trials on the {scenario.learning.plant} plant{timed} → {folder}"
    )
    check_folder(folder, resume=bool(args.resume))
    setup = build(scenario)  # a bad scenario is one error line, before any progress bar
    print("\n".join(arm_lines(setup.choices())))
    with claim_folder(folder, resume=bool(args.resume)):  # held until the figures are written
        with contextlib.ExitStack() as stack:
            outputs = stack.enter_context(
                drawn_beside(setup, not args.no_plots, not args.no_viewer_html, folder)
            )  # made ready while the trials run
            bar, on_trial = _progress(trials)
            stack.callback(bar.close)
            if args.view:
                on_trial = _live_view(stack, setup, trials, on_trial)
            result = run(
                scenario,
                folder,
                resume=bool(args.resume),
                on_trial=on_trial,
                setup=setup,
                workers=args.workers,
            )
            written = outputs.write(result)
    return print_run(result, written)


def _live_view(stack: contextlib.ExitStack, setup, trials: int, on_trial):
    """Start a Meshcat server; every finished trial is drawn and animated there.

    The camera is framed on the workspace once, before the first trial, and
    then left where the person looking puts it.
    """
    from .viewer import RunScene, meshcat_server

    vis = stack.enter_context(meshcat_server())
    scene = RunScene(setup, vis)
    print(f"viewer: open {vis.url()} in a browser", flush=True)
    feasible = []

    def show(index: int, outcome) -> None:
        if outcome.rollout is not None:
            if not outcome.rollout.failed:
                feasible.append(outcome.rollout)
            scene.add_trial(index, outcome.rollout, trials)
            scene.animate(outcome.rollout, scaled_on=feasible)
        on_trial(index, outcome)

    return show


def _view(args: argparse.Namespace) -> int:
    from ..experiment.folders import check_outputs
    from ..experiment.results import load_results
    from ..experiment.setup import build
    from .scene_layout import pick_trial, trial_name

    check_outputs({"the page": args.html, "the GIF": args.gif, "the MP4": args.mp4})
    scenario, summary, rollouts = load_results(args.run_dir)
    if not rollouts:
        print(f"ilc-pin: error: {args.run_dir} has no finished trial to show", file=sys.stderr)
        return 2
    setup = build(scenario)
    trial = None if args.trial is None else args.trial - 1  # the run's table counts from 1
    chosen = pick_trial(setup, rollouts, trial)
    exports = [out for out in (args.gif, args.mp4) if out]
    if exports:
        from .animation_export import write_animation

        for out in exports:
            path = write_animation(setup, rollouts, out, chosen)
            print(f"wrote {path} ({trial_name(chosen)} animated)")
    if args.html:
        from .viewer import write_html

        path = write_html(setup, rollouts, args.html, chosen)
        print(f"wrote {path} (open it in a browser; no server needed)")
    if exports or args.html:
        return 0
    from .viewer import meshcat_server, replay

    with meshcat_server() as vis:  # stopped on Ctrl-C, SIGTERM and SIGHUP too
        replay(setup, vis, rollouts, chosen)
        print(
            f"viewer: open {vis.url()} in a browser ({trial_name(chosen)} animated); Ctrl-C ends",
            flush=True,
        )
        with contextlib.suppress(KeyboardInterrupt):
            while True:
                time.sleep(3600)
    return 0


def _scenarios(args: argparse.Namespace) -> int:
    from ..experiment.scenario import load_scenario, read_toml, scenario_names
    from .sweep import SWEEP_DIR, sweep_names

    for name in scenario_names():
        print(f"{name:<20} {load_scenario(name).get('description', '')}")
    print("\nsweeps (ilc-pin sweep NAME):")
    for name in sweep_names():
        print(f"{name:<20} {read_toml(SWEEP_DIR / f'{name}.toml').get('description', '')}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .sweep import Sweep
    from .sweep_runs import run_sweep

    sweep = Sweep.load(args.sweep, parse_sets(args.set))
    folder = Path(args.out or f"results/sweep-{sweep.name}")
    bars: list[tqdm] = []

    def on_start(finished: int, total: int) -> None:
        if finished:
            print(f"{finished} of {total} runs already finished in {folder}; not redone")
        bars.append(tqdm(total=total, initial=finished, unit="run", dynamic_ncols=True))

    def on_run(row: dict) -> None:
        outcome = f"V={row['V']:.4g}" if row["success"] else f"FAILED: {row['error']}"
        bars[0].set_postfix_str(f"{row['folder']}: {outcome}")
        bars[0].update(1)

    try:
        result = run_sweep(
            sweep,
            folder,
            backend=args.backend,
            workers=args.workers,
            scheduler=args.scheduler,
            plots=not args.no_plots,
            viewer=not args.no_viewer_html,
            on_run=on_run,
            on_start=on_start,
        )
    finally:
        for bar in bars:
            bar.close()
    print(
        f"{len(result.rows)} runs ({result.skipped} already finished), "
        f"{len(result.failed)} failed; table in {folder / 'sweep.csv'}"
    )
    for row in result.failed:
        print(f"  failed: {row['folder']}: {row['error']}")
    return 1 if result.failed else 0


def _reproduce(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .reproduce import CASES, LEARNERS, reproduce

    if args.workers > 1:  # runs end in other processes: a bar over runs
        bar = tqdm(total=len(CASES) * (len(LEARNERS) + 1), unit="run", dynamic_ncols=True)
    else:
        bar = tqdm(unit="trial", dynamic_ncols=True)

    def on_trial(label: str, index: int, outcome) -> None:
        value = f"{outcome.value:.4g}" if outcome.feasible else "failed"
        bar.set_postfix_str(f"{label} trial {index + 1}: V={value}")
        bar.update(1)

    def on_run(label: str) -> None:
        bar.set_postfix_str(f"{label} done")
        bar.update(1)

    try:
        path = reproduce(
            args.out,
            trials=args.trials,
            plant=args.plant,
            on_trial=on_trial,
            workers=args.workers,
            on_run=on_run,
            overrides=parse_sets(args.set),
        )
    finally:
        bar.close()
    print(path.read_text())
    print(f"report written to {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ilc-pin``."""
    parser = streams.OneLineParser(
        prog="ilc-pin",
        description="Adaptive impedance control with reference-trajectory learning.",
    )
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    parser.add_argument("--version", action="version", version=f"ilc-pin {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="describe an arm and self-check its regressors")
    info.add_argument("robot", help="URDF path, or a robot name (two_link_planar, panda, ur5...)")
    info.add_argument(
        "--ee-frame", help="end-effector frame (default: the tip of the arm's own chain)"
    )
    info.add_argument("--lock", nargs="+", default=(), metavar="JOINT", help="joints to lock")
    info.add_argument(
        "--package-dir", action="append", default=[], metavar="DIR", help="mesh package folder"
    )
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
    info.set_defaults(handler=show_info)

    run = sub.add_parser(
        "run",
        help="learn a reference trial after trial (default: paper-s1-ks100; with --urdf or "
        "--robot and no scenario: a scenario designed for that arm)",
    )
    run.add_argument(
        "scenario",
        nargs="?",
        help="shipped scenario name (see `ilc-pin scenarios`); default paper-s1-ks100",
    )
    run.add_argument("--config", help="a scenario TOML file instead of a shipped name")
    run.add_argument(
        "--urdf", help="an arm's URDF: alone, its generic scenario; with a scenario, its arm"
    )
    run.add_argument(
        "--robot", help="an example-robot-data or shipped robot name, as --urdf (panda, ur5...)"
    )
    run.add_argument("--ee-frame", help="end-effector frame of the arm")
    run.add_argument("--task", choices=list(TASK_DIMENSIONS), help="task space of the arm")
    run.add_argument("--trials", type=int, help="trial budget")
    run.add_argument("--learner", choices=["paper", "trust-region"], help="learning law")
    run.add_argument("--plant", choices=["arm", "ideal"], help="true arm or ideal impedance")
    run.add_argument(
        "--realtime",
        action="store_true",
        help="run every trial as on a robot: the true arm as a stand-in robot advancing by the "
        "wall clock in its own process, the controller in a loop at its rate (ilc_pin.hardware), "
        "one trial after another; summary.json counts each trial's deadline_misses "
        "(the same as --set plant.engine=realtime)",
    )
    add_scenario_options(run)
    run.add_argument(
        "--out",
        help="results folder (default: results/SCENARIO, or results/SCENARIO-2, -3, ... "
        "when that exists: a run never writes into another run's folder)",
    )
    run.add_argument("--resume", metavar="DIR", help="continue the run in DIR")
    run.add_argument(
        "--workers",
        type=positive_int,
        help="processes for the trials of one proposal (default: the cores, once trials are slow)",
    )
    run.add_argument("--view", action="store_true", help="animate each trial in a Meshcat viewer")
    run.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    run.add_argument(
        "--no-viewer-html", action="store_true", help="do not write viewer.html into the results"
    )
    run.set_defaults(handler=_run)
    add_export_parser(sub)

    view = sub.add_parser("view", help="replay a results folder in Meshcat, or write an HTML file")
    view.add_argument("run_dir", help="results folder of ilc-pin run")
    view.add_argument(
        "--trial",
        type=int,
        help="trial to animate, as numbered in the run's table (default: the best)",
    )
    view.add_argument("--html", metavar="OUT", help="write a self-contained HTML file and exit")
    view.add_argument("--gif", metavar="OUT", help="write the animation as a GIF and exit")
    view.add_argument(
        "--mp4", metavar="OUT", help="write the animation as an MP4 (needs imageio-ffmpeg) and exit"
    )
    view.set_defaults(handler=_view)

    scenarios = sub.add_parser("scenarios", help="list the shipped scenarios")
    scenarios.set_defaults(handler=_scenarios)

    reproduce = sub.add_parser(
        "reproduce",
        help="the paper's five cases, both learners (and the impedance learned too), a report",
    )
    reproduce.add_argument("--out", default="results/reproduce", help="output folder")
    reproduce.add_argument("--trials", type=int, help="trial budget per run")
    reproduce.add_argument("--plant", choices=["arm", "ideal"], help="plant for every run")
    reproduce.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="runs at once in separate processes (default 1: one at a time, a bar per trial)",
    )
    add_scenario_options(reproduce, arm=False)
    reproduce.set_defaults(handler=_reproduce)

    sweep = sub.add_parser(
        "sweep", help="many runs over scenario keys, on local cores or a Dask cluster"
    )
    sweep.add_argument("sweep", help="shipped sweep name (see `ilc-pin scenarios`) or TOML file")
    sweep.add_argument("--out", help="output folder (default: results/sweep-NAME)")
    sweep.add_argument("--backend", choices=["local", "dask"], default="local")
    sweep.add_argument(
        "--scheduler", help="address of a running Dask scheduler (default: start a LocalCluster)"
    )
    sweep.add_argument(
        "--workers",
        type=positive_int,
        help="processes or LocalCluster workers (default: the cores)",
    )
    sweep.add_argument("--no-plots", action="store_true", help="skip every PNG figure")
    sweep.add_argument("--no-viewer-html", action="store_true", help="skip each run's viewer.html")
    add_scenario_options(sweep, arm=False)
    sweep.set_defaults(handler=_sweep)
    add_trials_parser(sub)
    return parser


def positive_int(text: str) -> int:
    """An argument that must be a whole number of at least 1 (a count of processes)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _refuse_empty(args: argparse.Namespace) -> None:
    """An option or argument given as an empty string is refused, not read as "not given".

    (``--resume ""`` would otherwise start a new run, and ``--config ""`` the default scenario.)
    """
    for key, value in vars(args).items():
        if key != "scheduler" and isinstance(value, str) and not value.strip():  # its own line
            raise ConfigError(
                f'{key.replace("_", "-")} is empty (""); give a value or leave it out'
            )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ilc-pin`` console script."""
    with streams.standard_streams() as usable:  # a closed stdout: said in one line, exit 2
        if not usable:
            return 2
        if short := streams.address_space_refusal():  # before numpy loads: it could hang there
            streams.say(f"ilc-pin: error: {short}")
            return 2
        return _main(argv)


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    notes = logging.getLogger("ilc_pin.build")
    if not notes.handlers:
        notes.addHandler(streams.BuildNotes())
        notes.setLevel(logging.INFO)
    try:
        _refuse_empty(args)
        with warnings.catch_warnings(), streams.terminating_signals_raise():
            warnings.showwarning = streams.show_warning
            warnings.filterwarnings("ignore", category=DeprecationWarning)  # libraries' own
            code = int(args.handler(args))
            sys.stdout.flush()  # a full stdout is an error here, not at exit
            return code
    except KeyboardInterrupt as e:
        if args.debug:
            raise
        return _stopped(args, e.signum if isinstance(e, streams.Terminated) else None)
    except BrokenPipeError:  # the reader left (e.g. `ilc-pin scenarios | head -1`): quietly
        streams.quiet_stdout()
        return 141  # 128 + SIGPIPE, like any other Unix tool whose reader left
    except MemoryError as e:
        if args.debug:
            raise
        return streams.say_stream_or_memory_error(e)
    except IlcPinError as e:
        if args.debug:
            raise
        streams.say(f"ilc-pin: error: {e}")
        return 2
    except OSError as e:  # the world, not ilc-pin: a full disk, a read-only folder, permissions
        if args.debug:
            raise
        if streams.from_stdout(e):  # a full stdout, not a file of the command's
            return streams.say_stream_or_memory_error(e)
        where = f" {e.filename}" if e.filename else ""
        streams.say(
            f"ilc-pin: error: cannot read or write{where}: {e.strerror or e}; free space or fix "
            "the permissions (finished trials are kept; --resume continues a run)"
        )
        return 2
    except Exception as e:  # noqa: BLE001 - a bug of ours: one line, the traceback on --debug
        if args.debug:
            raise
        if (signum := streams.terminated_by()) is not None:  # SIGTERM in a ctypes call's arguments
            return _stopped(args, signum)
        streams.say(
            f"ilc-pin: internal error: {type(e).__name__}: {e} (this is a bug in ilc-pin; "
            "rerun with --debug for the traceback and report it)"
        )
        return 3


def _stopped(args: argparse.Namespace, signum: int | None) -> int:
    """Say that the command was stopped by ``signum`` (None: Ctrl-C) and what is kept; its code."""
    kept = {
        "run": " (finished trials are kept; --resume continues)",
        "sweep": " (finished runs are kept; rerun the sweep into its folder to go on)",
    }
    how = "interrupted" if signum is None else "terminated"
    streams.say(f"ilc-pin: {how}{kept.get(args.command, '')}")
    return 130 if signum is None else 128 + signum


if __name__ == "__main__":
    sys.exit(main())
