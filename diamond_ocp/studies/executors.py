"""Where tasks run: in this process, in local worker processes, or on a Dask distributed
cluster. Each executor calls ``fn(*task)`` for every task (a tuple of arguments) and yields
the results as tasks finish, in any order; ``crashed(task, why)`` makes the result of a task
whose worker died every time it was tried. Nothing here knows what a task is.

- serial: this process (``--workers 1``).
- local processes (default, one per core): concurrent.futures with the "spawn" start method
  (no fork of a process that holds CasADi/BLAS threads). Workers ignore SIGINT, so Ctrl-C
  reaches only the main process, which stops cleanly. A worker that dies (killed, out of
  memory) takes the tasks it held with it: the pool is restarted and those tasks are
  retried, up to MAX_ATTEMPTS times each before they become rows with status "crashed".
- Dask (``--scheduler ADDRESS``): the same function submitted to a running
  ``dask.distributed`` scheduler; Dask itself reschedules the tasks of a lost worker and
  gives up after its ``allowed-failures`` (a row with status "crashed").

Workers are long-lived, so what a task builds once per process (a sweep task's solver) is
built at a worker's first task and reused.
"""

from __future__ import annotations

import signal
from collections import deque
from typing import Iterable, Iterator

from ..errors import ConfigError, DiamondError

MAX_ATTEMPTS = 2          # tries of a task whose worker died before it is a "crashed" row
IN_FLIGHT_PER_WORKER = 4  # tasks queued per worker: keeps workers busy, memory bounded
CONNECT_TIMEOUT = "10s"   # to reach a Dask scheduler


class SweepError(DiamondError):
    """The sweep cannot run at all (its workers cannot start); exit status 1."""


def run_serial(fn, tasks: Iterable) -> Iterator:
    for task in tasks:
        yield fn(*task)


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_processes(fn, tasks: Iterable, workers: int, crashed) -> Iterator:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    pending = deque(enumerate(tasks))
    attempts: dict[int, int] = {}  # by position in the task list

    def new_pool():
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_ignore_sigint)

    pool = new_pool()
    running: dict = {}
    finished = 0
    try:
        while pending or running:
            while pending and len(running) < IN_FLIGHT_PER_WORKER * workers:
                index, task = pending.popleft()
                running[pool.submit(fn, *task)] = (index, task)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                index, task = running.pop(fut)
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
                        yield crashed(task, f"the worker process died {attempts[index]} "
                                      "times while this task was queued or running")
                    else:
                        pending.appendleft((index, task))
                else:
                    finished += 1
                    yield row
            if broken:  # every other queued task of the dead pool is lost as well
                for fut, (index, task) in running.items():
                    fut.cancel()
                    pending.appendleft((index, task))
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


def run_dask(fn, tasks: Iterable, client, crashed) -> Iterator:
    from distributed import as_completed

    pending = deque(tasks)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    limit = IN_FLIGHT_PER_WORKER * n_workers
    running: dict = {}

    def submit(task):
        fut = client.submit(fn, *task, pure=False)
        running[fut.key] = (fut, task)
        return fut

    queue = as_completed([submit(pending.popleft()) for _ in range(min(limit, len(pending)))])
    try:
        for fut in queue:
            _, task = running.pop(fut.key)
            if fut.status == "error":
                exc = fut.exception()
                yield crashed(task, f"Dask gave up on the task: {type(exc).__name__}: {exc}")
            else:
                yield fut.result()
            fut.release()
            if pending:
                queue.add(submit(pending.popleft()))
    finally:
        queue.clear()
        if running:
            client.cancel([f for f, _ in running.values()])
