"""Every README snippet and every example runs."""

from __future__ import annotations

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
