"""Where the tasks of a sweep run: in this process, in local worker processes, or on a Dask
distributed cluster. Each executor yields the rows of sweep.run_task as tasks finish, in any
order; the rows are the same whichever executor computed them.

- serial: this process (``--workers 1``).
- local processes (default, one per core): concurrent.futures with the "spawn" start method
  (no fork of a process that holds CasADi/BLAS threads). Workers ignore SIGINT, so Ctrl-C
  reaches only the main process, which stops cleanly. A worker that dies (killed, out of
  memory) takes the tasks it held with it: the pool is restarted and those tasks are
  retried, up to MAX_ATTEMPTS times each before they become rows with status "crashed".
- Dask (``--scheduler ADDRESS``): the same function submitted to a running
  ``dask.distributed`` scheduler; Dask itself reschedules the tasks of a lost worker and
  gives up after its ``allowed-failures`` (a row with status "crashed").

Workers are long-lived, so each builds its solver for a given (method, N) once, at its first
task, and reuses it (the cache in solvers.py lives in the worker process).
"""

from __future__ import annotations

import signal
from collections import deque
from typing import Iterable, Iterator

from .errors import ConfigError, DiamondError
from .sweep import CRASHED, blank_row, run_task

MAX_ATTEMPTS = 2          # tries of a task whose worker died before it is a "crashed" row
IN_FLIGHT_PER_WORKER = 4  # tasks queued per worker: keeps workers busy, memory bounded
CONNECT_TIMEOUT = "10s"   # to reach a Dask scheduler


class SweepError(DiamondError):
    """The sweep cannot run at all (its workers cannot start); exit status 1."""


def _crashed_row(index, values, method, N, why):
    return blank_row(index, values, method, N, status=CRASHED, message=why)


def run_serial(base, tasks: Iterable, method, N) -> Iterator[dict]:
    for index, values in tasks:
        yield run_task(base, index, values, method, N)


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_processes(base, tasks: Iterable, method, N, workers: int) -> Iterator[dict]:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    pending = deque(tasks)
    attempts: dict[int, int] = {}

    def new_pool():
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_ignore_sigint)

    pool = new_pool()
    running: dict = {}
    finished = 0
    try:
        while pending or running:
            while pending and len(running) < IN_FLIGHT_PER_WORKER * workers:
                index, values = pending.popleft()
                running[pool.submit(run_task, base, index, values, method, N)] = (index, values)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                index, values = running.pop(fut)
                try:
                    row = fut.result()
                except BrokenProcessPool as exc:
                    if not finished:
                        raise SweepError(
                            "the worker processes died before finishing any task (a Python "
                            "script that runs a sweep needs its code under "
                            "`if __name__ == '__main__':`, the rule of multiprocessing's "
                            f"spawn start method; or try --workers 1): {exc}") from None
                    broken = True
                    attempts[index] = attempts.get(index, 0) + 1
                    if attempts[index] >= MAX_ATTEMPTS:
                        yield _crashed_row(index, values, method, N,
                                           f"the worker process died {attempts[index]} times "
                                           "while this task was queued or running")
                    else:
                        pending.appendleft((index, values))
                else:
                    finished += 1
                    yield row
            if broken:  # every other queued task of the dead pool is lost as well
                for fut, (index, values) in running.items():
                    fut.cancel()
                    pending.appendleft((index, values))
                running.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = new_pool()
    finally:
        for fut in running:
            fut.cancel()
        pool.shutdown(wait=True, cancel_futures=True)


def connect(address: str):
    """A dask.distributed Client of the scheduler at ``address``; ConfigError if Dask is not
    installed or nothing answers there."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--scheduler: needs dask.distributed (pip install "
                          "'diamond_ocp[cluster]')") from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"--scheduler {address}: cannot connect to a Dask scheduler "
                          f"({exc})") from None


def run_dask(base, tasks: Iterable, method, N, client) -> Iterator[dict]:
    from distributed import as_completed

    pending = deque(tasks)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    limit = IN_FLIGHT_PER_WORKER * n_workers
    running: dict = {}

    def submit(index, values):
        fut = client.submit(run_task, base, index, values, method, N, pure=False)
        running[fut.key] = (fut, index, values)
        return fut

    queue = as_completed([submit(*pending.popleft()) for _ in range(min(limit, len(pending)))])
    try:
        for fut in queue:
            _, index, values = running.pop(fut.key)
            if fut.status == "error":
                exc = fut.exception()
                yield _crashed_row(index, values, method, N,
                                   f"Dask gave up on the task: {type(exc).__name__}: {exc}")
            else:
                yield fut.result()
            fut.release()
            if pending:
                queue.add(submit(*pending.popleft()))
    finally:
        queue.clear()
        if running:
            client.cancel([f for f, _, _ in running.values()])
