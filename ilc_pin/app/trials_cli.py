"""``ilc-pin trials start|tell|status``: a learning run whose trials happen elsewhere.

See :mod:`ilc_pin.experiment.elsewhere` for the folder and its ``next/``
files, :mod:`ilc_pin.experiment.logs` for the logs ``tell`` reads.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..model.structure import TASK_DIMENSIONS
from .options import add_scenario_options, scenario_from_args
from .run_report import best_trial_lines, trial_table


def add_trials_parser(sub: argparse._SubParsersAction) -> None:
    """The ``trials`` command and its ``start``, ``tell`` and ``status``."""
    trials = sub.add_parser(
        "trials", help="learn with trials run elsewhere (a robot): start, tell LOG, status"
    )
    commands = trials.add_subparsers(dest="trials_command", required=True)
    begin = commands.add_parser("start", help="start a run: writes RUN/next/reference.csv")
    begin.add_argument("scenario", nargs="?", help="shipped scenario name (see ilc-pin scenarios)")
    begin.add_argument("--out", required=True, help="the run's results folder (new or empty)")
    begin.add_argument("--config", help="a scenario TOML file instead of a shipped name")
    begin.add_argument("--urdf", help="an arm's URDF (with no scenario: its generic scenario)")
    begin.add_argument("--robot", help="a robot name, as --urdf")
    begin.add_argument("--ee-frame", help="end-effector frame of the arm")
    begin.add_argument("--task", choices=list(TASK_DIMENSIONS), help="task space of the arm")
    begin.add_argument("--trials", type=int, help="trial budget")
    add_scenario_options(begin)
    begin.set_defaults(handler=_start, learner=None, plant=None)

    told = commands.add_parser("tell", help="record a measured trial, write the next reference")
    told.add_argument("run_dir", help="the run's results folder")
    told.add_argument("log", help="the trial's log: .csv, .npz or .mcap (a ROS 2 bag)")
    told.add_argument("--trial", type=int, help="the trial number the log is of (checked)")
    told.add_argument("--joint-topic", default="/joint_states", help="bag: sensor_msgs/JointState")
    told.add_argument(
        "--wrench-topic", default="/wrench", help="bag: geometry_msgs/WrenchStamped (task force)"
    )
    told.add_argument("--no-plots", action="store_true", help="no PNG figures at the end")
    told.add_argument("--no-viewer-html", action="store_true", help="no viewer.html at the end")
    told.set_defaults(handler=_tell)

    status = commands.add_parser("status", help="the run's trials and its next trial")
    status.add_argument("run_dir", help="the run's results folder")
    status.set_defaults(handler=_status)


def _start(args: argparse.Namespace) -> int:
    from ..experiment.elsewhere import start

    run = start(scenario_from_args(args), Path(args.out))
    print(f"trials of {run.setup.scenario.name} run elsewhere → {run.folder}")
    _print_next(run.folder)
    return 0


def _tell(args: argparse.Namespace) -> int:
    from ..experiment.elsewhere import open_run, tell
    from ..experiment.logs import read_log
    from ..experiment.results import claim_folder, read_summary
    from ..experiment.run import RunResult

    folder = Path(args.run_dir)
    with claim_folder(folder, resume=True, what="trials-tell"):  # held until the figures are
        run = open_run(folder)
        log = read_log(
            args.log, run.setup, joint_topic=args.joint_topic, wrench_topic=args.wrench_topic
        )
        outcome = tell(run, log, args.trial)
        summary = read_summary(folder)
        lines = trial_table(summary)
        print(f"{lines[0]}\n{lines[-1]}")
        assert outcome.rollout is not None
        if outcome.rollout.meta.get("resampled"):
            print(f"the log was {outcome.rollout.meta['resampled']}")
        if outcome.rollout.failed:
            print(f"trial {len(run.outcomes)} failed: {outcome.rollout.reason}")
        if run.theta is not None:
            _print_next(folder)
            return 0
        from .outputs import write_outputs

        result = RunResult(folder, run.history, summary, run.setup)
        written = write_outputs(result, plots=not args.no_plots, viewer=not args.no_viewer_html)
    print("\n".join(best_trial_lines(summary, 1.0 / run.setup.gains.rate)))
    print(f"the run is finished; results in {folder}/ ({', '.join(p.name for p in written)})")
    return 0


def _status(args: argparse.Namespace) -> int:
    from ..experiment.elsewhere import (
        REFERENCE,
        next_missing,
        open_run,
        read_next,
        read_trials_summary,
        stale,
        write_next,
    )
    from ..experiment.results import claim_folder

    folder = Path(args.run_dir)
    summary = read_trials_summary(folder)
    print(f"{summary['scenario']}: {summary['trials_used']} of "
          f"{summary['config']['learning']['trials']} trials recorded")  # fmt: skip
    if summary["trials"]:
        print("\n".join(trial_table(summary)))
        print("\n".join(best_trial_lines(summary, 1.0)[:1]))
    with claim_folder(folder, resume=True, what="trials-status"):  # a stale next/ is rewritten
        run = open_run(folder)
        missing = next_missing(run)
        if missing:
            write_next(run)
            names = ", ".join(str(p.relative_to(folder)) for p in missing)
            print(f"{folder}: {names} missing; rewritten")
        elif stale(run, read_next(folder)):
            write_next(run)
            print(f"{folder / 'next'} was of a recorded trial (a tell was interrupted); rewritten")
    trial = read_next(folder)
    if trial.get("finished"):
        print(f"finished: {trial.get('why', '')}")
    else:
        print(f"next: trial {trial['trial']} at θ = {trial['theta']}, reference in "
              f"{folder / REFERENCE}; then ilc-pin trials tell {folder} LOG")  # fmt: skip
    return 0


def _print_next(folder: Path) -> None:
    from ..experiment.elsewhere import REFERENCE, read_next

    trial = read_next(folder)
    predicted = trial["predicted"]
    value = "?" if predicted["V"] is None else f"{predicted['V']:.5g}"
    peak = "?" if predicted["peak_force"] is None else f"{predicted['peak_force']:.3g} N"
    print(
        f"next: trial {trial['trial']} at θ = {[round(v, 6) for v in trial['theta']]}, "
        f"predicted V = {value}, peak force {peak}"
        + (f" ({predicted['note']})" if predicted["note"] else "")
    )
    print(f"run {folder / REFERENCE}, then: ilc-pin trials tell {folder} LOG")
