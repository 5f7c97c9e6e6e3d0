"""Experiments: scenario files and their schema, what they build, trials, results folders, runs."""

from typing import TYPE_CHECKING

from ..lazy import lazy_exports

if TYPE_CHECKING:
    from .results import load_results, read_summary
    from .run import RunResult, run
    from .scenario import Scenario, load_scenario, scenario_names
    from .setup import Setup, build
    from .trials import trial_learner

__all__ = [
    "RunResult",
    "Scenario",
    "Setup",
    "build",
    "load_results",
    "load_scenario",
    "read_summary",
    "run",
    "scenario_names",
    "trial_learner",
]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "load_results": ".results",
        "read_summary": ".results",
        "RunResult": ".run",
        "run": ".run",
        "Scenario": ".scenario",
        "load_scenario": ".scenario",
        "scenario_names": ".scenario",
        "Setup": ".setup",
        "build": ".setup",
        "trial_learner": ".trials",
    },
)
