"""One pool of spawned processes per worker count, kept for the life of the process.

A spawned worker pays its start-up once: a fresh interpreter importing torch, MuJoCo and dm-control, several
seconds on two cores (``benchmarks/pool_reuse.py``). A sweep or a swing-up run calls the closed loops and the
collection dozens of times; with a pool per call each paid that start again. :func:`shared_pool` hands the same
executor to every call. A pool whose worker died (a crash in the renderer, a Ctrl-C that reached the workers)
is replaced on the next call instead of being handed out broken.
"""

from __future__ import annotations

import atexit
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

_POOLS: dict[int, ProcessPoolExecutor] = {}


def shared_pool(workers: int) -> ProcessPoolExecutor:
    """The pool of ``workers`` spawned processes of this process, started on first use."""
    pool = _POOLS.get(workers)
    if pool is None or getattr(pool, "_broken", False) or getattr(pool, "_shutdown_thread", False):
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        _POOLS[workers] = pool
    return pool


def shutdown_shared_pools() -> None:
    """Stop every shared pool's workers (at exit; or to hand their memory back sooner)."""
    while _POOLS:
        _, pool = _POOLS.popitem()
        pool.shutdown(wait=True, cancel_futures=True)


atexit.register(shutdown_shared_pools)

__all__ = ["shared_pool", "shutdown_shared_pools"]
