"""``.. ilc-pin-help:: [COMMAND]``: the ``--help`` text of the ``ilc-pin`` command, at build time.

The text comes from the command's own parser, so the page cannot fall behind the command.
"""

from __future__ import annotations

import argparse
import os

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective

WIDTH = "88"  # argparse wraps to $COLUMNS


def _parser(command: str | None) -> argparse.ArgumentParser:
    from ilc_pin.app.cli import build_parser

    parser = build_parser()
    if command is None:
        return parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            if command in action.choices:
                return action.choices[command]
            raise ValueError(f"ilc-pin has no command {command!r}: {sorted(action.choices)}")
    raise ValueError("ilc-pin has no subcommands")


class IlcPinHelp(SphinxDirective):
    """Insert ``ilc-pin [COMMAND] --help`` as a literal block."""

    optional_arguments = 1
    has_content = False

    def run(self) -> list[nodes.Node]:
        """Format the help of the command named by the argument (none: the top level)."""
        command = self.arguments[0] if self.arguments else None
        previous = os.environ.get("COLUMNS")
        os.environ["COLUMNS"] = WIDTH
        try:
            text = _parser(command).format_help()
        except ValueError as error:
            raise self.error(str(error)) from None
        finally:
            if previous is None:
                del os.environ["COLUMNS"]
            else:
                os.environ["COLUMNS"] = previous
        block = nodes.literal_block(text, text)
        block["language"] = "text"
        return [block]


def setup(app: Sphinx) -> dict[str, object]:
    """Register the directive."""
    app.add_directive("ilc-pin-help", IlcPinHelp)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
