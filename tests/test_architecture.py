"""The house rules: layers that import only downwards, no cycles, small classes and modules.

Imports are read from the source (every ``import`` statement, including those
inside functions and under ``TYPE_CHECKING``), so a lazy import counts like
any other.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import ilc_pin

PACKAGE = Path(ilc_pin.__file__).resolve().parent

LAYERS = [
    {"errors", "version", "arrays", "atomic", "integrators", "threads", "trajectory", "cost"}
    | {"lazy"},
    {"model"},
    {"symbolic"},
    {"control"},
    {"environments"},
    {"sim"},
    {"hardware"},
    {"learning"},
    {"experiment"},
    {"app", "__main__"},
]
"""Bottom to top; a module may import from its own layer's modules and from lower layers."""


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in PACKAGE.rglob("*.py")}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Every ilc_pin module ``name`` imports, anywhere in its source."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("ilc_pin")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("ilc_pin"):
                continue
            for alias in node.names:  # `from . import x` may name a submodule
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in known else target)
    return found - {name}


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {name: imports_of(name, path, set(mods)) for name, path in mods.items()}


def layer_of(name: str) -> int:
    parts = name.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    for i, layer in enumerate(LAYERS):
        if top in layer:
            return i
    return len(LAYERS)  # the package's own __init__: the public API, above everything


def test_the_import_graph_is_read() -> None:
    g = graph()
    assert "ilc_pin.sim.engines" in g["ilc_pin.sim"]  # the package re-exports its engines
    assert "ilc_pin.control.controller" in g["ilc_pin.sim.trial"]
    assert len(g) > 40


def test_no_import_cycles() -> None:
    g = graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(g.get(node, ())):
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt) :] + [nxt]
                pytest.fail("import cycle: " + " → ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node)


def test_layers_import_only_downwards() -> None:
    upward = [
        f"{a} (layer {layer_of(a)}) imports {b} (layer {layer_of(b)})"
        for a, targets in graph().items()
        for b in targets
        if layer_of(b) > layer_of(a)
    ]
    assert not upward, "\n".join(upward)


def test_the_core_run_never_imports_figures_or_the_viewer() -> None:
    g = graph()
    seen, todo = set(), ["ilc_pin.experiment.run", "ilc_pin"]
    while todo:
        node = todo.pop()
        if node not in seen:
            seen.add(node)
            todo += g.get(node, ())
    assert not {m for m in seen if m.startswith("ilc_pin.app")}


def test_subpackages_import_their_siblings_by_module() -> None:
    """Inside the library, ``from ..sim.rollout import Rollout``, never ``from ..sim import``."""
    g = graph()
    packages = {name for name, path in modules().items() if path.name == "__init__.py"}
    offenders = [
        f"{a} imports the package {b}"
        for a, targets in g.items()
        for b in targets & packages
        if a != "ilc_pin" and b != "ilc_pin.environments"  # the registry needs the built-ins
    ]
    assert not offenders, "\n".join(offenders)


@pytest.mark.parametrize("limit", [300])
def test_no_class_over_300_lines(limit: int) -> None:
    big = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                size = node.end_lineno - node.lineno + 1  # type: ignore[operator]
                if size > limit:
                    big.append(f"{name}.{node.name}: {size} lines")
    assert not big, big


def test_no_module_over_500_lines() -> None:
    big = {name: n for name, p in modules().items() if (n := len(p.read_text().splitlines())) > 500}
    assert not big, big


def test_the_public_api() -> None:
    for name in (
        "Arm",
        "TargetImpedance",
        "ControllerGains",
        "AdaptiveImpedanceController",
        "DivergentField",
        "Wall",
        "SoftBody",
        "NoEnvironment",
        "ForceSensor",
        "simulate",
        "Rollout",
        "Scenario",
        "run",
        "regressors",
    ):
        assert name in ilc_pin.__all__ and hasattr(ilc_pin, name), name
    errors = {
        name
        for name in dir(ilc_pin.errors)
        if isinstance(getattr(ilc_pin.errors, name), type)
        and issubclass(getattr(ilc_pin.errors, name), Exception)
    }
    assert errors <= set(ilc_pin.__all__)
    for name in ("ModelError", "ConfigError", "ResultsError", "BuildError"):
        assert issubclass(getattr(ilc_pin, name), ilc_pin.IlcPinError)


def test_every_error_lives_in_errors() -> None:
    """No module but errors.py defines an exception class."""
    defined = []
    for name, path in modules().items():
        if name == "ilc_pin.errors":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                getattr(b, "id", getattr(b, "attr", "")).endswith(("Error", "Exception"))
                for b in node.bases
            ):
                defined.append(f"{name}.{node.name}")
    assert not defined, defined


def test_the_command_line_answers_help_without_the_heavy_libraries() -> None:
    """``ilc-pin --help`` builds the whole parser without NumPy, Pinocchio or CasADi.

    (They cost most of a second to import; each loads where it is used.) The
    parser is built and its help printed in a fresh interpreter, then its
    modules are read.
    """
    probe = (
        "import sys, contextlib, io\n"
        "from ilc_pin.app.cli import build_parser\n"
        "parser = build_parser()\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    parser.parse_args(['run', '--help'])\n"
        "print(' '.join(sorted(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    loaded = set(out.stdout.split())
    assert "ilc_pin.app.cli" in loaded and "argparse" in loaded  # the probe saw the parser
    assert not loaded & {"numpy", "pinocchio", "casadi", "scipy", "matplotlib", "mujoco"}


def test_the_lazy_package_still_reaches_its_subpackages_and_refuses_the_rest() -> None:
    import ilc_pin.sim.engines

    assert ilc_pin.sim.simulate is ilc_pin.simulate is ilc_pin.sim.engines.simulate
    assert ilc_pin.run.__module__ == "ilc_pin.experiment.run"  # the function, not its module
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        ilc_pin.nothing  # noqa: B018
