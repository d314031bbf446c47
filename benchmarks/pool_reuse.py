"""Closed loops in the process's shared worker pool against a pool spawned per call, side by side.

A run calls the closed loops many times (the main sweep: a validation per candidate, a test per cell, the teacher,
every robustness case). Each call here is what a validation costs: ``--starts`` rollouts of the teacher, rendered
at every step (``record_images``), ``--horizon`` states, over ``--workers`` processes. *spawned per call*: a
``ProcessPoolExecutor`` made and shut down around each call (what every call did before); *shared*:
:func:`p2t.envs.worker_pool.shared_pool`, started by the first call. The two run in turns, ``--calls`` each, and
their results are checked equal.

    python benchmarks/pool_reuse.py
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402

SECTION = "## Closed loops in a shared worker pool (`benchmarks/pool_reuse.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--calls", type=int, default=6)
    parser.add_argument("--starts", type=int, default=10)
    parser.add_argument("--horizon", type=int, default=601)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    from p2t.envs.closed_loop import run_closed_loops
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig
    from p2t.envs.teachers import lqg_teacher
    from p2t.envs.worker_pool import shutdown_shared_pools

    config = PixelCartPoleConfig()
    starts = np.random.default_rng(0).uniform(-0.05, 0.05, size=(args.starts, 4))
    seeds = list(range(args.starts))

    def call(pool):
        return run_closed_loops(lqg_teacher(dt=config.dt, substeps=config.substeps), starts, seeds, config=config,
                                horizon=args.horizon, observe="encoders", record_images=True,
                                workers=args.workers, pool=pool)

    def spawned_per_call():
        with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            return call(pool)

    shutdown_shared_pools()
    seconds = {"spawned per call": [], "shared": []}
    results = {}
    for _ in range(args.calls):
        for label, run in (("spawned per call", spawned_per_call), ("shared", lambda: call(None))):
            started = time.perf_counter()
            results[label] = run()
            seconds[label].append(time.perf_counter() - started)
    same = bool(np.array_equal(results["shared"].states, results["spawned per call"].states))
    frames = args.starts * args.horizon
    rows = []
    for label, times in seconds.items():
        total = sum(times)
        rows.append(f"| {label} | {times[0]:.2f} | {np.median(times[1:]):.2f} | {total:.1f} | "
                    f"{1e3 * total / (args.calls * frames) * args.workers:.2f} | "
                    f"{sum(seconds['spawned per call']) / total:.2f}x |")
    lines = [f"`python benchmarks/pool_reuse.py` on {os.cpu_count()} cores: {args.calls} calls of {args.starts} "
             f"teacher rollouts x {args.horizon} states, every frame rendered (125 x 160, clean look), over "
             f"{args.workers} workers; the two kinds of call in turns. *first*: the first call (the shared pool "
             f"starts there); *later, median*: the others; *ms per frame per worker*: all calls' time x workers "
             f"over the frames. Same states from both: {same}.", "",
             "| pool | first call (s) | later call, median (s) | all calls (s) | ms per frame per worker | "
             "speed-up over spawned |",
             "|---|---|---|---|---|---|", *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
