"""Fault injection on Dask workers: a worker killed by its run fails that run only."""

from __future__ import annotations

import os
import signal

import pytest
from worker_tasks import die_on_dask  # a run that kills its worker process

from ilc_pin.app import workers
from ilc_pin.app.workers import WORKER_DIED

pytest.importorskip("distributed")


def test_a_dask_worker_killed_by_its_run_fails_it_and_the_sweep_goes_on() -> None:
    """The nanny restarts the worker; after its retries the scheduler gives up on that task.

    Dask also counts a death against the tasks queued on that worker at the
    time, so a run queued beside the dying one may be blamed as well; the run
    submitted after it is over always succeeds, and the sweep goes on.
    """
    tasks = [(k, (k, f"/runs/{k}")) for k in ("a", "die", "b", "c")]
    results = dict(workers.run_dask(iter(tasks), 1, None, die_on_dask))
    died = {"success": False, "error": WORKER_DIED}
    assert sorted(results) == ["a", "b", "c", "die"] and results.pop("die") == died
    assert results.pop("c") == {"success": True, "key": "c"}
    assert all(r in (died, {"success": True, "key": k}) for k, r in results.items())


def test_a_trial_worker_killed_mid_run_is_one_line() -> None:
    """A trial pool whose process is SIGKILLed: a WorkerError line, not BrokenProcessPool."""
    import numpy as np

    from ilc_pin.errors import WorkerError
    from ilc_pin.experiment.scenario import Scenario
    from ilc_pin.experiment.trials import TrialPool

    scenario = Scenario.load("paper-s1-ks100").with_overrides(**{"learning.trials": 3})
    pool = TrialPool(scenario, "arm", 2)
    try:
        first = list(pool.trials(np.array([[0.6, 0.4]]), None))  # the processes are up
        assert first[0].status in ("ok", "degraded", "failed")
        victim = next(iter(pool._executor._processes.values()))
        os.kill(victim.pid, signal.SIGKILL)
        victim.join(timeout=30)
        with pytest.raises(WorkerError) as error:
            list(pool.trials(np.array([[0.6, 0.4], [0.5, 0.3]]), None))
    finally:
        pool.close()
    message = str(error.value)
    assert "worker process died" in message and "--resume" in message and "\n" not in message


def test_a_dask_cluster_without_workers_fails_the_sweep_instead_of_hanging(monkeypatch) -> None:
    """A scheduler whose workers are all gone: a WorkerError after NO_WORKERS, not a hang."""
    import time

    from distributed import LocalCluster

    from ilc_pin.errors import WorkerError

    monkeypatch.setattr(workers, "POLL", 0.2)
    monkeypatch.setattr(workers, "NO_WORKERS", 1.0)
    with LocalCluster(n_workers=0, processes=True, dashboard_address=None) as cluster:
        start = time.monotonic()
        runs = workers.run_dask(iter([(("a",), (0, "/tmp/x"))]), 1, cluster.scheduler_address, len)
        with pytest.raises(WorkerError, match="has had no workers for 1 s with 1 runs left"):
            list(runs)
        assert time.monotonic() - start < 30
