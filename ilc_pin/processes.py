"""Worker processes forked from a server that has imported ilc-pin once.

The trial pools of a run and the local pools of a sweep start their workers
with multiprocessing's ``forkserver`` method. A server process is started
once per parent process, as a spawned process is: it holds none of the
parent's threads. It imports :data:`PRELOAD` once and forks each worker from
there. A worker then starts without the half second of importing NumPy,
CasADi, Pinocchio and ilc-pin: a pool of two trial workers running its first
two trials took 0.63 s spawned and takes 0.15 s forked, once the server
runs. Where there is no forkserver (Windows), workers are spawned.

A forked worker inherits the server's environment, not the parent's as it
is when the pool starts. The pools therefore send :func:`environment` to
their workers, which :func:`adopt_environment` first. Multiprocessing itself
carries the working directory and ``sys.path``, as for a spawned worker.
"""

from __future__ import annotations

import multiprocessing
import os
from multiprocessing.context import BaseContext

PRELOAD = ["ilc_pin.experiment.trials"]
"""What the server imports before it forks a worker: every layer a trial needs."""


def worker_context() -> BaseContext:
    """The start method of ilc-pin's worker processes: ``forkserver`` where there is one."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)  # read when the server starts, once per process
    return context


def environment() -> dict[str, str]:
    """This process's environment, for the workers of a pool it starts now."""
    return dict(os.environ)


def adopt_environment(environ: dict[str, str]) -> None:
    """Take the environment of the process that started this worker's pool."""
    os.environ.clear()
    os.environ.update(environ)
