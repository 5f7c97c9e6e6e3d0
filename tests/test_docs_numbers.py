"""The README's and the guides' numbers of ``make run`` are those of a fresh run.

``docs/regenerate.py`` writes them from one; this test runs the default
scenario again (as ``ilc-pin run`` does, without the figures) and fails when
the best trial, its V or any trial's V that the pages print differ, so that
a change which moves them is seen and the pages are regenerated.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ilc_pin.experiment.run import run

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "docs" / "getting_started.md"]


def printed(page: Path) -> str:
    """The ``make run`` output a page shows, between its markers."""
    match = re.search(
        r"<!-- make-run output -->\n```text\n(.*?)```\n<!-- /make-run output -->",
        page.read_text(),
        flags=re.S,
    )
    assert match is not None, f"{page.name} has no make-run output"
    return match.group(1)


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The summary of a fresh run of the scenario ``ilc-pin run`` runs by default."""
    from ilc_pin.app.cli import build_parser
    from ilc_pin.app.options import scenario_from_args

    scenario = scenario_from_args(build_parser().parse_args(["run"]))  # what ilc-pin run runs
    assert scenario.name == "paper-s1-ks100"
    return run(scenario, tmp_path_factory.mktemp("numbers") / "run").summary


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_the_best_trial_and_its_v_are_those_of_a_fresh_run(page: Path, fresh: dict) -> None:
    text = printed(page)
    claim = re.search(r"^best: trial (\d+), V = ([0-9.e+-]+)", text, flags=re.M)
    assert claim is not None
    best = fresh["best"]
    stale = "; run `make numbers` (docs/regenerate.py) to bring the pages in step"
    assert int(claim.group(1)) == best["trial"], f"{page.name}: best trial{stale}"
    assert claim.group(2) == f"{best['V']:.5g}", f"{page.name}: best V{stale}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_printed_trial_is_that_of_a_fresh_run(page: Path, fresh: dict) -> None:
    rows = re.findall(r"^ +(\d+)  (\w+) +([0-9.e+-]+) ", printed(page), flags=re.M)
    assert [int(n) for n, _, _ in rows] == [row["trial"] for row in fresh["trials"]]
    for (number, status, value), row in zip(rows, fresh["trials"], strict=True):
        assert (status, value) == (row["status"], f"{row['V']:.5g}"), f"{page.name}: {number}"
