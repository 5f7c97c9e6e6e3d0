"""Regenerate the numbers and the figure that the README and the guides show of ``make run``.

Usage:
    python docs/regenerate.py          # rewrite them from a fresh run
    python docs/regenerate.py --check  # exit 1 if they differ from a fresh run

It runs ``ilc-pin run`` (the default scenario, as ``make run`` does) in a
fresh folder, then writes what it printed between the markers
``<!-- make-run output -->`` and ``<!-- /make-run output -->`` of every page
that has them, and the run's ``trajectories.png`` to
``docs/paper-s1-ks100-trajectories.png``. ``tests/test_docs_numbers.py``
fails when the README's best trial and V differ from a fresh run, so that a
change which moves them is seen, and this script brings the pages back in
step.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "docs" / "getting_started.md"]
FIGURE = ROOT / "docs" / "paper-s1-ks100-trajectories.png"
BLOCK = re.compile(
    r"(<!-- make-run output -->\n```text\n)(.*?)(```\n<!-- /make-run output -->)", re.S
)


def fresh_output(keep: Path | None = None) -> str:
    """What ``ilc-pin run`` prints, run in an empty folder; its figure is copied to ``keep``."""
    with tempfile.TemporaryDirectory() as folder:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        result = subprocess.run(
            [sys.executable, "-m", "ilc_pin", "run"],
            cwd=folder,
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        if result.returncode != 0:
            sys.exit(f"regenerate: ilc-pin run failed:\n{result.stderr}")
        if keep is not None:
            shutil.copyfile(Path(folder) / "results" / "paper-s1-ks100" / "trajectories.png", keep)
    return "$ ilc-pin run\n" + result.stdout


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or with ``--check`` compare) the pages' ``make run`` output and figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 on a change")
    args = parser.parse_args(argv)
    output = fresh_output(None if args.check else FIGURE)
    stale = []
    for page in PAGES:
        text = page.read_text()
        if not BLOCK.search(text):
            sys.exit(f"regenerate: {page.relative_to(ROOT)} has no make-run output markers")
        new = BLOCK.sub(lambda m: m.group(1) + output + m.group(3), text)
        if new != text:
            stale.append(page.relative_to(ROOT))
            if not args.check:
                page.write_text(new)
    verb = "differ from a fresh run" if args.check else "rewritten"
    print(f"{', '.join(map(str, stale)) or 'no page'}: {verb}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
