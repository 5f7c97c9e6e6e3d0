"""Every README snippet and every example runs; the docs, LICENSE and CHANGELOG stay in step."""

from __future__ import annotations

import importlib
import re
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


DOCS = ROOT / "docs"
GUIDES = ["getting_started", "your_arm", "library", "learning", "own_loop", "mujoco", "sweeps"]
"""The guides whose blocks run here (tutorial_trials.md: in tests/test_trials_elsewhere.py)."""


def blocks(path: Path, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", path.read_text(), flags=re.S)


def run_blocks(path: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> dict:
    """Every Python block of a page, in order in one namespace, from a fresh folder."""
    (tmp_path / "urdf").symlink_to(ROOT / "urdf")  # snippets name repository paths
    monkeypatch.chdir(tmp_path)  # and write files where the reader runs them
    namespace: dict = {}
    for block in blocks(path, "python"):  # snippets build on each other, as a reader runs them
        exec(compile(block, path.name, "exec"), namespace)
    return namespace


def test_readme_python_snippets_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    assert len(blocks(ROOT / "README.md", "python")) == 1  # the library in 20 lines
    namespace = run_blocks(ROOT / "README.md", monkeypatch, tmp_path)
    assert namespace["trial"].status == "ok"
    best = namespace["result"].summary["best"]
    assert best["V"] < namespace["result"].summary["trials"][0]["V"]  # learning lowered V
    body = blocks(ROOT / "README.md", "python")[0].strip().splitlines()
    assert len(body) <= 20


def test_readme_fits_its_budget_and_names_what_a_newcomer_needs() -> None:
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    for heading in ("## Install", "## The first run", "## Your own arm", "## Citing"):
        assert heading in text
    assert "Python ≥ 3.10" in text and "gcc" in text
    links = re.findall(r"\]\((docs/[\w/.-]+\.(?:md|png))\)", text)
    assert links and all((ROOT / link).is_file() for link in links), links
    for guide in GUIDES:
        assert f"docs/{guide}.md" in text, guide


@pytest.mark.parametrize("guide", [g for g in GUIDES if g not in ("mujoco", "own_loop")])
def test_guide_python_blocks_run(
    guide: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    run_blocks(DOCS / f"{guide}.md", monkeypatch, tmp_path)


def test_mujoco_guide_runs_both_plants(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    namespace = run_blocks(DOCS / "mujoco.md", monkeypatch, tmp_path)
    trials = namespace["trials"]
    assert [t.status for t in trials.values()] == ["ok", "ok"]
    assert trials["mujoco"].meta["engine"] == "mujoco"
    assert 0 < namespace["gap"] < 1e-3  # two simulators, one arm: the same path to < 1 mm


def test_own_loop_guide_follows_the_reference(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The guide's loop ends where its reference does: the arm tracks what step is given."""
    namespace = run_blocks(DOCS / "own_loop.md", monkeypatch, tmp_path)
    arm, q = namespace["arm"], namespace["q"]
    x = arm.task_position(q) - namespace["controller"].origin
    assert np.linalg.norm(x - namespace["task"](1.0)) < 0.05  # [m], after 1 s of the task
    assert namespace["rollout"].status == "ok"


def shell_commands() -> list[tuple[str, str]]:
    """Every ``ilc-pin`` line of the README's and the guides' sh blocks, with its page."""
    pages = [ROOT / "README.md", *(DOCS / f"{g}.md" for g in GUIDES), DOCS / "tutorial_trials.md"]
    found = []
    for page in pages:
        for block in blocks(page, "sh"):
            for line in block.splitlines():
                command = line.split("#")[0].strip()
                if command.startswith("ilc-pin "):
                    found.append((page.name, command))
    return found


def test_every_documented_command_is_one_the_parser_takes() -> None:
    """Each command the pages show parses: its subcommand, flags and their values exist."""
    import shlex

    from ilc_pin.app.cli import build_parser

    commands = shell_commands()
    assert len(commands) > 25
    parser = build_parser()
    for page, command in commands:
        try:
            parser.parse_args(shlex.split(command)[1:])
        except SystemExit:
            pytest.fail(f"{page}: {command!r} does not parse")


@pytest.mark.parametrize(
    "command",
    ["scenarios", "info two_link_planar --ee-frame ee --task xy --gravity 0 -9.81 0"],
)
def test_documented_commands_run(command: str) -> None:
    assert any(c == f"ilc-pin {command}" for _, c in shell_commands())
    result = subprocess.run(
        [sys.executable, "-m", "ilc_pin", *command.split()], capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr


def test_your_arm_example() -> None:
    module = runpy.run_path(str(ROOT / "examples" / "your_arm_regressors.py"))
    for _ in range(2):  # an example runs again as it ran the first time
        assert module["main"]("two_link_planar", "ee", "xy") < 1e-9
        assert module["main"]() < 1e-9


def test_examples_run_twice(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Each example, run twice from one folder, writes a new folder each time and says so."""
    monkeypatch.chdir(tmp_path)
    examples = ROOT / "examples"
    s1 = runpy.run_path(str(examples / "paper_scenario1.py"))
    panda = runpy.run_path(str(examples / "panda_wall.py"))
    own = runpy.run_path(str(examples / "your_own_arm.py"))
    learned = {}
    for again in (False, True):  # the second time, fewer trials and no figures: faster
        assert s1["main"](trials=4, plant="ideal", figures=not again) < 1.0  # V(θ₀) ≈ 14
        assert np.isfinite(panda["main"](trials=2))
        learned[again] = own["main"](trials=1 if again else 3)
    assert learned[False] < learned[True] < 1.0  # three trials end below the first one's V
    for name in ("example-s1", "example-panda-wall"):
        assert (tmp_path / "results" / name / "summary.json").is_file()
        assert (tmp_path / "results" / f"{name}-2" / "summary.json").is_file()
    assert (tmp_path / "results" / "example-s1" / "trajectories.png").is_file()  # as it says
    with pytest.raises(SystemExit, match="--overwrite"):
        s1["main"](trials=1, plant="ideal", out="results/example-s1", figures=False)
    rerun = s1["main"](
        trials=1, plant="ideal", out="results/example-s1", overwrite=True, figures=False
    )
    assert rerun < 20
    assert len(list((tmp_path / "results" / "example-s1" / "trials").iterdir())) == 1


def test_own_loop_example_rests_where_the_impedance_and_the_wall_balance() -> None:
    """examples/own_loop.py: at rest, G_D (x_r − x) = K (x − wall) on the wall's axis."""
    loop = runpy.run_path(str(ROOT / "examples" / "own_loop.py"))
    for scale in (0.8, 1.0):  # the loop runs twice, from a wrong and from the true estimate
        rest = loop["main"](scale)
        assert rest["ticks"] < 4000  # the late ticks were counted as late
        assert rest["speed"] < 5e-3  # [rad/s]: it has come to rest
        assert abs(rest["y"] - rest["expected"]) < (2e-4 if scale < 1 else 1e-5)  # [m]
    assert rest["expected"] == pytest.approx((30 * 0.10 + 30 * 0.05) / 60)


def test_citation_names_ilc_pin_and_the_paper() -> None:
    yaml = pytest.importorskip("yaml")
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    project = _toml(ROOT / "pyproject.toml")["project"]
    assert citation["cff-version"] == "1.2.0" and citation["title"] == "ilc-pin"
    assert citation["version"] == project["version"]
    assert citation["license"] == project["license"]
    assert citation["authors"] and citation["message"]
    paper = "Adaptive Impedance Control of Robots with Reference Trajectory Learning"
    assert f'"{paper}"' in " ".join(citation["message"].split())
    for page in ("README.md", "docs/index.md", "docs/method.md"):
        assert paper in " ".join((ROOT / page).read_text().split()), page


def test_every_test_the_reliability_table_names_exists() -> None:
    """Each row of docs/reliability.md names tests; each must be a test that runs."""
    text = (ROOT / "docs" / "reliability.md").read_text()
    named = set(re.findall(r"`(?:(test_\w+\.py)::)?(test_\w+)(?:\[[^\]]*\])?`", text))
    assert len(named) > 40
    sources = {p.name: p.read_text() for p in (ROOT / "tests").glob("test_*.py")}
    missing = []
    for file, test in sorted(named):
        candidates = [sources[file]] if file in sources else list(sources.values())
        if not any(re.search(rf"^def {test}\(", src, flags=re.M) for src in candidates):
            missing.append(f"{file}::{test}" if file else test)
    assert not missing, missing


def _toml(path: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads(path.read_text())


API = ROOT / "docs" / "api"


def test_every_module_is_in_the_api_reference() -> None:
    """Each module of ilc_pin has its ``automodule`` in docs/api (``make docs`` builds it)."""
    text = "".join(p.read_text() for p in sorted(API.glob("*.rst")))
    documented = set(re.findall(r"^\.\. automodule:: ([\w.]+)$", text, flags=re.M))
    modules = set()
    for path in (ROOT / "ilc_pin").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__main__":  # running it is the command, documented with the CLI
            continue
        modules.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    assert not modules - documented, f"add to docs/api/*.rst: {sorted(modules - documented)}"
    assert not documented - modules, f"no such module: {sorted(documented - modules)}"


def test_every_top_level_name_is_in_the_api_index() -> None:
    """docs/api/index.rst lists each name of ``ilc_pin.__all__`` where it is defined."""
    import ilc_pin

    entries = re.findall(r"^   ~(ilc_pin[\w.]*)$", (API / "index.rst").read_text(), flags=re.M)
    listed = {}
    for entry in entries:
        module, name = entry.rsplit(".", 1)
        listed[name] = getattr(importlib.import_module(module), name)
    missing = sorted(set(ilc_pin.__all__) - set(listed) - {"__version__"})
    assert not missing, f"add to docs/api/index.rst: {missing}"
    assert all(getattr(ilc_pin, name, None) is obj for name, obj in listed.items())


def test_license_is_bsd_3_clause_as_pyproject_declares() -> None:
    project = _toml(ROOT / "pyproject.toml")["project"]
    assert project["license"] == "BSD-3-Clause"
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License\n")
    assert "Copyright (c) 2026, the ilc-pin developers" in text
    assert "3. Neither the name of the copyright holder nor the names of its" in text
    assert "4. " not in text  # not the 4-clause license


def test_changelog_has_the_current_version() -> None:
    from ilc_pin.version import __version__

    assert _toml(ROOT / "pyproject.toml")["project"]["version"] == __version__
    text = (ROOT / "CHANGELOG.md").read_text()
    assert re.search(r"^## \[Unreleased\]$", text, flags=re.M)
    assert re.search(rf"^## \[{re.escape(__version__)}\] - \d{{4}}-\d\d-\d\d$", text, flags=re.M)


def test_version_and_help() -> None:
    from ilc_pin.version import __version__

    result = subprocess.run(
        [sys.executable, "-m", "ilc_pin", "--version"], capture_output=True, text=True
    )
    assert result.returncode == 0 and result.stdout.strip() == f"ilc-pin {__version__}"
    result = subprocess.run(
        [sys.executable, "-m", "ilc_pin", "--help"], capture_output=True, text=True
    )
    assert result.returncode == 0 and result.stdout.startswith("usage: ilc-pin")
