"""Worker processes for sweeps: a local pool that survives a dead worker, or a Dask cluster.

A worker process that dies (killed, or out of memory) fails the task it was
running, recorded as :data:`WORKER_DIED`; the tasks in flight beside it go to
a new pool. Each worker tells the parent which task it starts, and the pool's
processes' exit codes say which one died (a process the pool stopped itself
ends with SIGTERM). If pools die :data:`MAX_BROKEN_POOLS` times in a row with
no task to blame (a worker dying at start, or between tasks), the run stops
with a :class:`~ilc_pin.errors.WorkerError`. A Dask scheduler given
by address is checked first (its form, then a TCP connection within
:data:`CONNECT_TIMEOUT` seconds).
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import re
import signal
import socket
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, TypeVar

from ..errors import ConfigError, WorkerError
from ..experiment.schema import show

Key = TypeVar("Key")
WORKER_DIED = "worker process died (killed or out of memory)"
"""The error recorded for a run whose worker process died."""
MAX_BROKEN_POOLS = 3
"""Pools that may die in a row with no run to blame (none was running) before a sweep stops."""
CONNECT_TIMEOUT = 5.0
"""Seconds to wait for a Dask scheduler to answer."""
IN_FLIGHT = 2
"""Runs handed out per worker at a time."""
MAX_WORKERS = 256
"""Most worker processes of a local pool or LocalCluster (each holds a built scenario)."""


def check_workers(workers: int | None) -> None:
    """Refuse a worker count below 1 or above :data:`MAX_WORKERS`."""
    if workers is None:
        return
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"workers must be at least 1, got {show(workers)}")
    if workers > MAX_WORKERS:
        raise ConfigError(
            f"workers = {workers} is above the maximum of {MAX_WORKERS} processes (each loads "
            f"ilc-pin and an arm); this machine has {multiprocessing.cpu_count()} cores"
        )


_STARTED: Any = None  # a worker's queue of (pid, token) of the runs it starts


def _start_worker(started: Any) -> None:
    global _STARTED
    _STARTED = started


def _tracked_point(token: int, function: Callable[..., dict], args: tuple) -> dict[str, Any]:
    """``function(*args)`` in a pool worker, after telling the parent which run it starts."""
    if _STARTED is not None:
        _STARTED.put((os.getpid(), token))
    return function(*args)


def run_local(
    source: Iterator[tuple[Key, tuple]],
    n: int,
    function: Callable[..., dict[str, Any]],
) -> Iterator[tuple[Key, dict]]:
    """Run ``function`` on each task in a local process pool, replaced when a worker dies.

    A task whose worker died is yielded as failed with :data:`WORKER_DIED`; the
    tasks beside it run again in the new pool.

    Args:
        source: ``(key, arguments)`` pairs.
        n: Worker processes.
        function: What runs a task (an importable function, e.g.
            :func:`ilc_pin.app.sweep_runs.run_point`).

    Raises:
        WorkerError: Pools died :data:`MAX_BROKEN_POOLS` times in a row with no task to blame.
    """
    context = multiprocessing.get_context("spawn")  # no fork of a process holding threads
    retry: list[tuple[int, Key, tuple]] = []
    tokens = itertools.count()
    broken_in_a_row = 0
    while True:
        started = context.SimpleQueue()  # written at once: a worker killed right after still told
        pool = ProcessPoolExecutor(
            max_workers=n, mp_context=context, initializer=_start_worker, initargs=(started,)
        )
        flight: dict[Future, tuple[int, Key, tuple]] = {}

        def refill(pool: ProcessPoolExecutor, flight: dict) -> None:
            while len(flight) < IN_FLIGHT * n:
                if retry:
                    item = retry.pop(0)
                else:
                    task = next(source, None)
                    if task is None:
                        return
                    item = (next(tokens), *task)
                flight[pool.submit(_tracked_point, item[0], function, item[2])] = item

        try:
            refill(pool, flight)
            broken = False
            while flight and not broken:
                done, _ = wait(list(flight), return_when=FIRST_COMPLETED)
                for future in done:
                    token, key, args = flight.pop(future)
                    try:
                        metrics = future.result()
                    except BrokenProcessPool:
                        broken = True
                        flight[future] = (token, key, args)  # sorted out below
                        continue
                    broken_in_a_row = 0
                    yield key, metrics
                if not broken:
                    refill(pool, flight)
            if not broken:
                return
            processes = dict(getattr(pool, "_processes", None) or {})
            wait(list(flight))  # every run in flight ends with the pool
            pool.shutdown(wait=True)
            last = _drain(started)
            blamed = {last.get(pid) for pid in _died(processes)} - {None}
            for token, key, args in sorted(flight.values(), key=lambda item: item[0]):
                if token in blamed:
                    yield key, {"success": False, "error": WORKER_DIED}
                else:
                    retry.append((token, key, args))  # beside the one that died: run again
            # a pool that died with a run to blame made progress; one with none did not
            broken_in_a_row = 0 if blamed else broken_in_a_row + 1
            if broken_in_a_row >= MAX_BROKEN_POOLS:
                raise WorkerError(
                    f"worker processes died {broken_in_a_row} times in a row with no run to "
                    "blame (killed or out of memory, at start or between runs; fewer --workers "
                    "leave each run more memory)"
                )
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            started.close()


def _died(processes: dict[int, Any]) -> set[int]:
    """The pids of the pool's processes that died on their own (not stopped by the pool)."""
    dead = set()
    for pid, process in processes.items():
        code = getattr(process, "exitcode", None)
        if code not in (None, 0, -signal.SIGTERM):
            dead.add(pid)
    return dead


def _drain(started: Any) -> dict[int, int]:
    """The run (token) each worker process started last, from the workers' queue."""
    last: dict[int, int] = {}
    try:
        while not started.empty():
            pid, token = started.get()
            last[pid] = token
    except (OSError, EOFError, ValueError):  # a message cut short by the kill: the rest is lost
        pass
    return last


_ADDRESS = re.compile(
    r"(?:(?P<scheme>[a-z][a-z0-9+.-]*)://)?(?P<host>[^\s:/]+|\[[0-9a-fA-F:]+\]):(?P<port>\d+)/?"
)
_HOW = (
    "start one with `dask scheduler` (and `dask worker ADDRESS` on each machine), or drop "
    "--scheduler to run on a LocalCluster started for the sweep"
)


def check_scheduler(address: Any) -> tuple[str, int]:
    """The (host, port) of a Dask scheduler address, after checking that something listens there.

    Raises:
        WorkerError: A malformed address, or nothing answering there within
            :data:`CONNECT_TIMEOUT` seconds; says how to start a scheduler.
    """
    text = address if isinstance(address, str) else ""
    match = _ADDRESS.fullmatch(text.strip())
    if match is None or match.group("scheme") not in (None, "tcp", "tls"):
        raise WorkerError(
            f"could not connect to the Dask scheduler at {show(address)}: not an address of "
            f"the form tcp://HOST:PORT; {_HOW}"
        )
    host, port = match.group("host").strip("[]"), int(match.group("port"))
    if not 0 < port < 65536:
        raise WorkerError(
            f"could not connect to the Dask scheduler at {show(address)}: port {port} is not "
            f"from 1 to 65535; {_HOW}"
        )
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT):
            pass
    except OSError as e:
        reason = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        raise WorkerError(
            f"could not connect to the Dask scheduler at {show(address)} ({reason}); {_HOW}"
        ) from e
    return host, port


POLL = 5.0
"""How often a Dask sweep with nothing finished checks that its cluster still has workers [s]."""
NO_WORKERS = 60.0
"""A Dask sweep whose cluster has had no workers this long fails instead of waiting forever [s]."""


def _worker_count(client: Any) -> int:
    """Workers the client's scheduler knows of (0 when it cannot tell)."""
    try:
        return len(client.nthreads())
    except Exception:  # noqa: BLE001 - a scheduler that does not answer has no workers for us
        return 0


def run_dask(
    source: Iterator[tuple[Key, tuple]],
    n: int,
    scheduler: str | None,
    function: Callable[..., dict[str, Any]],
) -> Iterator[tuple[Key, dict]]:
    """Run ``function`` on each task on a Dask cluster (a scheduler's, or a LocalCluster)."""
    try:
        import dask
        from distributed import Client, KilledWorker, LocalCluster
        from distributed import wait as dask_wait
    except ImportError as e:
        raise ConfigError(
            f"the dask backend needs distributed ({e}): pip install 'ilc-pin[dask]'"
        ) from e

    timeout = f"{CONNECT_TIMEOUT:g}s"
    cluster = client = None
    try:
        with dask.config.set({"distributed.comm.timeouts.connect": timeout}):
            if scheduler is None:
                cluster = LocalCluster(
                    n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
                )
                client = Client(cluster, timeout=timeout)
            else:
                check_scheduler(scheduler)
                client = Client(scheduler, timeout=timeout)
    except WorkerError:
        raise
    except Exception as e:  # noqa: BLE001 - any failure to start or reach the cluster
        where = f"at {show(scheduler)}" if scheduler else "(a LocalCluster)"
        raise WorkerError(
            f"could not connect to the Dask scheduler {where} ({type(e).__name__}: "
            f"{' '.join(str(e).split()) or 'no answer'}); {_HOW}"
        ) from e
    try:
        try:
            slots = max(1, sum(client.nthreads().values())) if scheduler else n
        except Exception:  # noqa: BLE001 - the count only sizes the batches
            slots = n
        keys: dict[Any, Key] = {}
        count = itertools.count()

        def submit(task: tuple[Key, tuple]) -> Any:
            key, args = task
            i = next(count)
            future = client.submit(
                function, *args, pure=False, key=f"ilc-pin-{i}-{Path(args[1]).name}"
            )
            keys[future] = key
            return future

        pending = {submit(t) for t in itertools.islice(source, IN_FLIGHT * slots)}
        without_workers: float | None = None  # since when the cluster has had none
        while pending:
            try:
                done, pending = dask_wait(pending, timeout=POLL, return_when="FIRST_COMPLETED")
            except TimeoutError:  # nothing finished: a long run, or nobody left to run it
                if _worker_count(client):
                    without_workers = None
                    continue
                without_workers = without_workers or time.monotonic()
                if time.monotonic() - without_workers > NO_WORKERS:
                    raise WorkerError(
                        f"the Dask cluster {show(scheduler) if scheduler else ''} has had no "
                        f"workers for {NO_WORKERS:.0f} s with {len(pending)} runs left; "
                        f"{_HOW}"
                    ) from None
                continue
            for future in done:
                key = keys.pop(future)
                try:
                    metrics = future.result()
                except KilledWorker:
                    metrics = {"success": False, "error": WORKER_DIED}
                except Exception as e:  # noqa: BLE001 - the scheduler or its comms went away
                    raise WorkerError(
                        f"lost the Dask scheduler {show(scheduler) if scheduler else ''} "
                        f"({type(e).__name__}: {' '.join(str(e).split())})"
                    ) from e
                yield key, metrics
                task = next(source, None)
                if task is not None:
                    pending.add(submit(task))
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
