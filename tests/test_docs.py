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


def python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_snippets_run(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    (tmp_path / "urdf").symlink_to(ROOT / "urdf")  # snippets name repository paths
    monkeypatch.chdir(tmp_path)  # and write files where the reader runs them
    namespace: dict = {}
    blocks = python_blocks()
    assert len(blocks) >= 3
    for block in blocks:  # snippets build on each other, as a reader runs them
        exec(compile(block, "README.md", "exec"), namespace)


def test_readme_shell_commands_run() -> None:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Command line\n\n```sh\n(.*?)```", text, flags=re.S)
    assert block is not None
    for line in block.group(1).splitlines()[:2]:  # the others name files or run long
        args = line.split()[1:]
        result = subprocess.run(
            [sys.executable, "-m", "ilc_pin", *args], capture_output=True, text=True
        )
        assert result.returncode == 0, result.stderr


def test_your_arm_example() -> None:
    module = runpy.run_path(str(ROOT / "examples" / "your_arm_regressors.py"))
    assert module["main"]("two_link_planar", "ee", "xy") < 1e-9
    assert module["main"]() < 1e-9


def test_examples_run_in_short_mode(tmp_path: Path) -> None:
    examples = ROOT / "examples"
    s1 = runpy.run_path(str(examples / "paper_scenario1.py"))
    assert s1["main"](trials=4, plant="ideal", out=str(tmp_path / "s1")) < 1.0  # V(θ₀) ≈ 14
    panda = runpy.run_path(str(examples / "panda_wall.py"))
    assert np.isfinite(panda["main"](trials=2, out=str(tmp_path / "panda")))
    own = runpy.run_path(str(examples / "your_own_arm.py"))
    assert own["main"](trials=3) < 1.0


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
