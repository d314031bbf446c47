"""Rows of an experiment (sweep cells, robustness candidates, swing-up students) as Ray tasks of their own, each
handing its own closed loops to Ray in turn (:mod:`~p2t.envs.ray_executor`), so that a cluster runs the rows side by
side and not only their loops. :func:`~p2t.experiments.rows.run_rows` is the caller.

A row's closed loops split into ``workers`` tasks, so one row keeps ``workers`` CPUs busy; rows side by side pay only
where the cluster has room for more than one: :func:`row_window` is ``CPUs // workers``. Measured on a local Ray of 2
CPUs with 2 workers (the README's main sweep, ``benchmarks/executor_speed.py --whole``): two rows side by side took
336 s against 299 s for the rows one after another (their fits and loops competing for the same 2 cores, and each
row task a worker process of its own to start).
"""

from __future__ import annotations

import copy

from p2t.envs.ray_executor import MAX_RETRIES, connect
from p2t.envs.worker_pool import use_executor

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int


def _row(threads: int, function, shared: tuple, args: tuple):
    """In a Ray worker: one row, ``function(*shared, *args)``, on the driver's torch threads (so that its fits
    are the driver's to the bit) and with its own closed loops handed to Ray. ``shared`` comes from the object
    store as read-only arrays: the row gets its own copy, which it may write."""
    import torch

    torch.set_num_threads(threads)
    use_executor("ray")
    return function(*copy.deepcopy(shared), *args)


def check_rows(function, shared, rows: list) -> None:
    """Refuse what is not a row function, shared inputs as a tuple, or a list of argument tuples (one a row)."""
    if not callable(function):
        raise OptionError(f"function: expected the function that computes a row, found {type(function).__name__}")
    if not isinstance(shared, tuple | list):
        raise OptionError(f"shared: expected a tuple of the inputs every row reads, found {type(shared).__name__}")
    if not isinstance(rows, list) or not all(isinstance(args, tuple | list) for args in rows):
        raise OptionError("rows: expected a list of argument tuples, one a row")


def row_window(workers: int) -> int:
    """How many rows of ``workers`` closed-loop tasks each the Ray cluster has CPUs for side by side (at least 1);
    connects to Ray first (:func:`~p2t.envs.ray_executor.connect`)."""
    check_int(workers, "workers", low=1)
    ray = connect(workers)
    return max(1, int(ray.cluster_resources().get("CPU", 1)) // workers)


def rows_as_tasks(function, shared: tuple, rows: list[tuple], workers: int, window: int):
    """An iterator of ``(index, function(*shared, *rows[index]))`` in the order the rows finish, each row a Ray task,
    at most ``window`` of them at a time (:func:`row_window`).

    ``shared`` (the demonstrations, the settings) goes to Ray's object store once, not once a row. A row's task
    holds no CPU of its own: it mostly waits on its closed loops, which are one-CPU tasks, and rows that held the
    CPUs while waiting on them would leave none for them (2 rows on 2 CPUs would never finish). What bounds the
    rows is the window (each row holds its own copy of ``shared`` and its fits' memory). A row whose
    worker dies is run again (``MAX_RETRIES``); an exception it raises is raised here.
    """
    import torch

    check_rows(function, shared, rows)
    check_int(workers, "workers", low=1)
    check_int(window, "window", low=1)
    ray = connect(workers)
    remote = ray.remote(num_cpus=0, max_retries=MAX_RETRIES, retry_exceptions=False)(_row)
    stored = ray.put(tuple(shared))
    threads = torch.get_num_threads()
    return _windowed(ray, lambda index: remote.remote(threads, function, stored, tuple(rows[index])), len(rows),
                     window)


def _windowed(ray, submit, count: int, window: int):
    """Yield ``(index, value)`` of ``count`` tasks ``submit(index)``, at most ``window`` in flight, as they finish."""
    pending, following = {}, 0
    while pending or following < count:
        while following < count and len(pending) < window:
            pending[submit(following)] = following
            following += 1
        ready, _ = ray.wait(list(pending), num_returns=1)
        index = pending.pop(ready[0])
        yield index, ray.get(ready[0])


__all__ = ["check_rows", "row_window", "rows_as_tasks"]
