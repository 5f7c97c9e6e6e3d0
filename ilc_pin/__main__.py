"""``python -m ilc_pin``: the ``ilc-pin`` command."""

import sys

from .app.cli import main

sys.exit(main())
