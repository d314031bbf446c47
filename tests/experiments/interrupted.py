"""Helpers of the kill-and-resume tests: a ``p2t`` command SIGKILLed part-way, and metrics without their timings."""

from __future__ import annotations

import contextlib
import io
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

CHILD = "import sys; from p2t.experiments.cli import main; sys.exit(main(sys.argv[1:]))"


def kill_when(argv: list[str], ready: Callable[[], bool], timeout: float = 300.0) -> None:
    """Run ``p2t *argv`` in a child process and SIGKILL it once ``ready()`` (no handler, no finaliser runs);
    fails if the command ended first or ``ready`` never came. The child runs torch on this process's number
    of threads, as the uninterrupted run it is compared with did (BLAS sums in another order on another count)."""
    threads = str(torch.get_num_threads())
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    process = subprocess.Popen([sys.executable, "-c", CHILD, *argv], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, env=env)
    deadline = time.monotonic() + timeout
    while process.poll() is None and not ready() and time.monotonic() < deadline:
        time.sleep(0.02)
    still_running = process.poll() is None
    process.send_signal(signal.SIGKILL)
    _, stderr = process.communicate(timeout=60)
    assert still_running, f"the command ended before it could be killed: {stderr.decode()[-500:]}"
    assert process.returncode == -signal.SIGKILL


def finished_units(out: Path) -> dict[str, int]:
    """``{file name: mtime in ns}`` of the units a run kept in ``out/finished``."""
    return {path.name: path.stat().st_mtime_ns for path in (out / "finished").glob("*.pkl")}


def without_timings(value):
    """``value`` (JSON metrics) with every key that holds a wall-clock time (``*seconds*``, ``*latency*``) left out."""
    if isinstance(value, dict):
        return {key: without_timings(item) for key, item in value.items()
                if "seconds" not in key and "latency" not in key}
    if isinstance(value, list):
        return [without_timings(item) for item in value]
    return value


def assert_same_metrics(ours, theirs, rtol: float = 1e-6, where: str = "metrics") -> None:
    """Equal in every value but the timings: keys, lengths, integers and strings exactly, floats to ``rtol``
    (a unit computed in another process may run BLAS on another number of threads)."""
    ours, theirs = without_timings(ours), without_timings(theirs)
    if isinstance(theirs, dict):
        assert isinstance(ours, dict) and ours.keys() == theirs.keys(), where
        for key in theirs:
            assert_same_metrics(ours[key], theirs[key], rtol, f"{where}.{key}")
    elif isinstance(theirs, list):
        assert isinstance(ours, list) and len(ours) == len(theirs), where
        for index, (mine, other) in enumerate(zip(ours, theirs, strict=True)):
            assert_same_metrics(mine, other, rtol, f"{where}[{index}]")
    elif isinstance(theirs, float) and not isinstance(ours, bool):
        same = math.isclose(ours, theirs, rel_tol=rtol, abs_tol=1e-12) or (math.isnan(ours) and math.isnan(theirs))
        assert same, f"{where}: {ours} != {theirs}"
    else:
        assert ours == theirs, f"{where}: {ours!r} != {theirs!r}"


def run_keeping_output(argv: list[str], out: Path) -> Path:
    """``p2t *argv`` in this process, exit status 0 asserted, what it printed kept in ``out/printed.txt`` (for a
    module fixture, where ``capsys`` is not available); returns ``out``."""
    from p2t.experiments.cli import main

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(argv) == 0
    (out / "printed.txt").write_text(printed.getvalue())
    return out


def kill_and_resume(argv: list[str], out: Path, ready: Callable[[], bool]) -> tuple[dict[str, int], dict[str, int]]:
    """``p2t *argv`` killed once ``ready()`` (:func:`kill_when`), then resumed in this process with ``--resume``;
    asserts every unit the killed run finished was reused, not computed again. Returns the units kept by the
    killed run and those after the resume (:func:`finished_units`)."""
    from p2t.experiments.cli import main

    kill_when(argv, ready)
    kept = finished_units(out)
    assert main([*argv, "--resume"]) == 0
    resumed = finished_units(out)
    assert {name: resumed[name] for name in kept} == kept
    return kept, resumed
