"""One pool of spawned processes per worker count, kept for the life of the process.

A spawned worker pays its start-up once: a fresh interpreter importing torch, MuJoCo and dm-control, several
seconds on two cores (``benchmarks/pool_reuse.py``). A sweep or a swing-up run calls the closed loops and the
collection dozens of times; with a pool per call each paid that start again. :func:`shared_pool` hands the same
executor to every call. A pool whose worker died (a crash in the renderer, a Ctrl-C that reached the workers)
is replaced on the next call instead of being handed out broken. ``use_executor("ray")`` hands out Ray
executors instead (:mod:`~p2t.envs.ray_executor`), for the same jobs.
"""

from __future__ import annotations

import atexit
import multiprocessing
from concurrent.futures import Executor, ProcessPoolExecutor

from p2t_torch.validation import check_choice

EXECUTORS = ("local", "ray")
_POOLS: dict[tuple[str, int], Executor] = {}
_KIND = ["local"]


def use_executor(kind: str) -> None:
    """Where this process's experiment work runs from now on: ``"local"`` spawned processes, or ``"ray"``
    (:class:`~p2t.envs.ray_executor.RayExecutor`; refused at once when Ray is not installed)."""
    check_choice(kind, EXECUTORS, "executor")
    if kind == "ray":
        from p2t.envs.ray_executor import ray_module

        ray_module()
    _KIND[0] = kind


def executor_kind() -> str:
    """The executor :func:`use_executor` chose (``"local"`` by default)."""
    return _KIND[0]


def make_executor(workers: int, initializer=None, initargs: tuple = ()) -> Executor:
    """A new executor of ``workers`` for the chosen kind, each worker process running ``initializer(*initargs)``
    once before its first job."""
    if _KIND[0] == "ray":
        from p2t.envs.ray_executor import RayExecutor

        return RayExecutor(workers, initializer, initargs)
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=initializer,
                               initargs=initargs)


def shared_pool(workers: int) -> Executor:
    """The executor of ``workers`` of this process for the chosen kind (:func:`use_executor`), started on first
    use: spawned processes, or Ray tasks."""
    key = (_KIND[0], workers)
    pool = _POOLS.get(key)
    if pool is None or getattr(pool, "_broken", False) or getattr(pool, "_shutdown_thread", False):
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        pool = make_executor(workers)
        _POOLS[key] = pool
    return pool


def shutdown_shared_pools() -> None:
    """Stop every shared pool's workers (at exit; or to hand their memory back sooner)."""
    while _POOLS:
        _, pool = _POOLS.popitem()
        pool.shutdown(wait=True, cancel_futures=True)


atexit.register(shutdown_shared_pools)

__all__ = ["EXECUTORS", "executor_kind", "make_executor", "shared_pool", "shutdown_shared_pools", "use_executor"]
