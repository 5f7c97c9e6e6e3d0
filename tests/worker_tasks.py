"""Runs for the worker-pool fault tests, in a module of their own.

Pool and Dask worker processes import the module of the function they run.
Here that is this module, which imports only the standard library, rather
than a test module that brings in ilc-pin, pytest and hypothesis: each
replacement worker (these tests kill many) starts that much sooner.
"""

from __future__ import annotations

import os
import signal
import time


def die_on(key: str) -> dict:
    """A run for the pool tests: ``"die"`` kills its own process, as the OOM killer would."""
    if key == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.2)
    return {"success": True, "key": key}


def always_die(key: str) -> dict:
    os.kill(os.getpid(), signal.SIGKILL)
    return {}


def die_on_dask(key: str, folder: str) -> dict:
    """A Dask run that kills its own worker process when asked to, as the OOM killer would."""
    if key == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.1)
    return {"success": True, "key": key}
