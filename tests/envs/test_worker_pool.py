"""The process's shared worker pool: one per worker count, reused, and replaced once broken."""

import os
from concurrent.futures.process import BrokenProcessPool

import pytest
from p2t.envs.worker_pool import shared_pool, shutdown_shared_pools


def test_the_shared_pool_is_reused_and_a_broken_one_replaced():
    first = shared_pool(1)
    assert shared_pool(1) is first and shared_pool(2) is not first
    with pytest.raises(BrokenProcessPool):
        first.submit(os._exit, 1).result(timeout=120)  # a worker that dies, as in a renderer crash
    second = shared_pool(1)
    assert second is not first and second.submit(abs, -3).result(timeout=120) == 3
    shutdown_shared_pools()
    assert shared_pool(1) is not second
    shutdown_shared_pools()
