"""The rows of an experiment (sweep cells, robustness candidates and conditions, swing-up students): independent
units, one after another here or side by side as Ray tasks, each kept in ``out/finished/`` the moment it is done.

Locally (``--executor local``) the rows run in this process one after another, each spreading its closed loops
over the shared pool of ``workers`` processes. With ``--executor ray`` on a cluster with CPUs for more than one
row's ``workers`` loops, the unfinished rows are Ray tasks of their own (:func:`~p2t.envs.ray_rows.rows_as_tasks`,
``CPUs // workers`` at a time) whose closed loops are Ray tasks in turn, so the cluster runs the rows side by side
as well as their loops; else they run here one after another, their loops on Ray. A row is
``function(*shared, *args)``: a module-level function of the shared inputs (sent to Ray once) and its own
arguments, depending on nothing else, so a row's result does not depend on where it ran, and ``--resume`` reuses
finished rows on either executor.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from p2t.envs.ray_rows import check_rows, row_window, rows_as_tasks
from p2t.envs.worker_pool import executor_kind
from p2t.experiments.finished import FinishedWork
from tqdm import tqdm

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int

T = TypeVar("T")


def run_rows(finished: FinishedWork, function: Callable[..., T], shared: tuple, rows: dict[str, tuple], *,
             workers: int = 1, desc: str = "rows", unit: str = "row", progress: bool = True,
             each: Callable[[dict[str, T]], None] | None = None) -> dict[str, T]:
    """``{key: function(*shared, *rows[key])}`` in the order of ``rows``: finished rows reused, the rest computed
    here one after another, or as concurrent Ray tasks when the executor is Ray and its cluster has CPUs for more
    than one row (:func:`~p2t.envs.ray_rows.row_window`; a local Ray of ``workers`` CPUs when none runs).
    The bar counts rows as they finish; ``each(done)`` is called after every computed row with the rows done so
    far, in the order of ``rows`` (to write partial results)."""
    if not isinstance(rows, dict):
        raise OptionError(f"rows: expected {{key: arguments tuple}}, found {type(rows).__name__}")
    for key, args in rows.items():
        if not isinstance(args, tuple | list):
            raise OptionError(f"rows: the arguments of row {key!r} must be a tuple, found {type(args).__name__}")
    check_rows(function, shared, list(rows.values()))
    check_int(workers, "workers", low=1)
    for key in rows:
        finished.path(key)  # refuse a bad key before any work
    results = {key: finished.load(key) for key in rows if finished.has(key)}
    pending = [key for key in rows if key not in results]
    bar = tqdm(total=len(rows), initial=len(results), desc=desc, unit=unit, disable=not progress)
    window = row_window(workers) if executor_kind() == "ray" and len(pending) > 1 else 1
    if window > 1:
        computed = ((pending[index], value) for index, value in
                    rows_as_tasks(function, shared, [rows[key] for key in pending], workers, window))
    else:
        computed = ((key, function(*shared, *rows[key])) for key in pending)
    try:
        for key, value in computed:
            results[key] = finished.save(key, value)
            bar.update()
            if each is not None:
                each({key: results[key] for key in rows if key in results})
    finally:
        bar.close()
    return {key: results[key] for key in rows}


__all__ = ["run_rows"]
