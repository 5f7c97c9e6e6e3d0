"""Fault injection on Dask workers: a worker killed by its run fails that run only."""

from __future__ import annotations

import os
import signal
import time

import pytest

from ilc_pin.app import workers
from ilc_pin.app.workers import WORKER_DIED

pytest.importorskip("distributed")


def _die_on(key: str, folder: str) -> dict:
    """A run that kills its own worker process when asked to, as the OOM killer would."""
    if key == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.1)
    return {"success": True, "key": key}


def test_a_dask_worker_killed_by_its_run_fails_only_that_run() -> None:
    """The nanny restarts the worker; after its retries the scheduler gives up on that task."""
    tasks = [(k, (k, f"/runs/{k}")) for k in ("a", "die", "b", "c")]
    results = dict(workers.run_dask(iter(tasks), 1, None, _die_on))
    assert results.pop("die") == {"success": False, "error": WORKER_DIED}
    assert results == {k: {"success": True, "key": k} for k in "abc"}
