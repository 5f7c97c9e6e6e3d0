"""Sphinx configuration: the user guide (Markdown, via MyST) and the API reference (autodoc).

Build with ``make docs``; the pages land in ``docs/_build/html``.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent))  # the checkout, whether or not it is installed
sys.path.insert(0, str(DOCS / "_ext"))

from sphinx.ext import autosummary  # noqa: E402
from sphinx.ext.napoleon.docstring import GoogleDocstring  # noqa: E402

from ilc_pin.version import __version__  # noqa: E402

project = "ilc-pin"
author = "the ilc-pin developers"
copyright = "2026, the ilc-pin developers"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "myst_parser",
    "clihelp",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_ext"]

# Markdown: the README's "#speed" links need anchors on its headings.
myst_heading_anchors = 3

# The project writes Google-style docstrings.
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True

# An attribute's or property's docstring here never starts with its type (the annotation
# gives it), so "The task origin: ..." is prose; Google style would read "The task origin"
# as a type. Without this private hook (a future Sphinx may rename it) that reading returns.
if hasattr(GoogleDocstring, "_consume_inline_attribute"):

    def _untyped_inline_attribute(self: GoogleDocstring) -> tuple[str, list[str]]:
        lines = [self._lines.next(), *self._dedent(self._consume_to_end())]
        return "", self.__class__(lines, self._config).lines()

    GoogleDocstring._consume_inline_attribute = _untyped_inline_attribute  # type: ignore[method-assign]

autodoc_default_options = {
    "members": True,
    "member-order": "bysource",
    "show-inheritance": True,
}
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented_params"
autodoc_class_signature = "separated"
autosummary_generate = False  # the tables link to the pages below; nothing is generated
# A summary is the first sentence, and "(eq. 45)" does not end one.
if isinstance(getattr(autosummary, "WELL_KNOWN_ABBREVIATIONS", None), tuple):
    autosummary.WELL_KNOWN_ABBREVIATIONS += ("eq.", "eqs.")

# Every cross-reference to ilc-pin must resolve (``make docs`` runs with -n -W). The builds
# are offline, so the libraries underneath have no inventory to link to: their names, and
# the type variables of generic helpers, are left as plain text.
nitpicky = True
_EXTERNAL = (
    "numpy np scipy cKDTree casadi ca pinocchio pin meshcat matplotlib distributed dask "
    "collections abc argparse contextlib concurrent inspect io logging os pathlib threading "
    "types typing xml"
).split()
nitpick_ignore_regex = [
    ("py:.*", r"(" + "|".join(_EXTERNAL) + r")(\..*)?"),
    ("py:class", r"ilc_pin(\.\w+)*\.(T|E|V|Key|State)"),  # TypeVars
]

html_title = f"ilc-pin {release}"
html_theme = "furo" if importlib.util.find_spec("furo") else "alabaster"
html_static_path: list[str] = []


def _skip_foreign(app, what, name, obj, skip, options):
    """Skip a class or function a module only re-exports from another library (in its ``__all__``)."""
    if what != "module" or not (inspect.isclass(obj) or inspect.isroutine(obj)):
        return None
    foreign = getattr(obj, "__module__", "ilc_pin").split(".")[0] != "ilc_pin"
    if foreign and name == getattr(obj, "__name__", None):  # an alias of its own name is kept
        return True
    return None


def _link_reexport(app, env, node, contnode):
    """Link a re-exported name (``ilc_pin.Arm``) to where it is defined and documented."""
    target = node.get("reftarget", "")
    if node.get("refdomain") != "py" or not target.startswith("ilc_pin."):
        return None
    module, _, name = target.rpartition(".")
    try:
        obj = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None
    defined = f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}"
    if defined == target:
        return None
    return env.get_domain("py").resolve_xref(
        env, node["refdoc"], app.builder, node["reftype"], defined, node, contnode
    )


def setup(app):
    """Connect the hooks above."""
    app.connect("autodoc-skip-member", _skip_foreign)
    app.connect("missing-reference", _link_reexport)
