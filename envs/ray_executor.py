"""Experiment work on Ray: a ``concurrent.futures.Executor`` whose calls are Ray tasks (``pip install -e '.[ray]'``).

The closed loops, collections and trainings hand their jobs to an executor (:mod:`~p2t.envs.worker_pool`);
with ``--executor ray`` that executor is :class:`RayExecutor`: each call a Ray task of one CPU, on the cluster
that Ray's own ``RAY_ADDRESS`` names, or on a local Ray of ``workers`` CPUs started here. The jobs are the same
ones the local processes get (each depends only on its starts and seeds), so the results are too. A task whose
worker process dies (killed, out of memory) is run again by Ray (``MAX_RETRIES``); an exception a task raises
is not retried but reported, as in the local pool. ``initializer(*initargs)`` runs once in each Ray worker
process before its first call, as a process pool's initializer does.

Rows of an experiment (sweep cells, robustness candidates) go further with
:func:`~p2t.envs.ray_rows.rows_as_tasks`: each row a task of its own that hands its closed loops to Ray in turn.
"""

from __future__ import annotations

import os
import uuid
from concurrent.futures import Executor, Future

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int

MAX_RETRIES = 3  # re-runs of a task whose worker died
_INITIALISED: set[str] = set()  # in a Ray worker: the executors whose initializer ran in this process


def _call(token: str | None, initializer, initargs: tuple, fn, args: tuple, kwargs: dict):
    """In a Ray worker: the executor's initializer once per process, then ``fn(*args, **kwargs)``."""
    if initializer is not None and token not in _INITIALISED:
        initializer(*initargs)
        _INITIALISED.add(token)
    return fn(*args, **kwargs)


def ray_module():
    """The ``ray`` module, or a one-line error saying how to install it."""
    try:
        import ray
    except ImportError:
        raise OptionError("executor: 'ray' needs Ray installed: pip install -e '.[ray]'") from None
    return ray


def connect(workers: int):
    """The ``ray`` module, connected: to ``RAY_ADDRESS``'s cluster, or to a local Ray of ``workers`` CPUs started
    here (nothing to do inside a Ray worker, or when this process is connected already)."""
    ray = ray_module()
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        options = dict(address=address) if address else dict(num_cpus=max(1, int(workers)))
        ray.init(**options, include_dashboard=False, log_to_driver=False, configure_logging=False)
    return ray


class RayExecutor(Executor):
    """Calls as Ray tasks of one CPU each (see the module); ``workers``: the CPUs of a local Ray started here."""

    def __init__(self, workers: int, initializer=None, initargs: tuple = ()):
        check_int(workers, "workers", low=1)
        if initializer is not None and not callable(initializer):
            raise OptionError(f"initializer: expected a callable or None, found {type(initializer).__name__}")
        if not isinstance(initargs, tuple | list):
            raise OptionError(f"initargs: expected a tuple of the initializer's arguments, found "
                              f"{type(initargs).__name__}")
        ray = connect(workers)
        self.workers = workers
        self._token = uuid.uuid4().hex
        self._initializer, self._initargs = initializer, tuple(initargs)
        self._remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_call)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        reference = self._remote.remote(self._token, self._initializer, self._initargs, fn, args, kwargs)
        return reference.future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Nothing to stop here: the Ray workers belong to Ray (``ray.shutdown()`` stops a local one)."""


__all__ = ["MAX_RETRIES", "RayExecutor", "connect", "ray_module"]
