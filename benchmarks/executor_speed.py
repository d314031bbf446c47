"""The sweep's closed loops on a local Ray against local spawned processes, and 2 workers against 1, side by side.

The paper sweep's time goes to closed loops (its evaluation and robustness phases; fitting is seconds). Each call
here is one of its test evaluations: a student's closed loops from ``--starts`` of the paper's test starts, 601
states each (10 s at 60 Hz), pixels rendered and read at every step. The student: the paper's linear observer
fitted (ridge 1e-2) on ``--demonstrations`` teacher demonstrations of the paper preset, collected first. Rows:
1 local process, 2 local processes (the shared pool), 2 Ray tasks (a local Ray of 2 CPUs); each executor makes
a first call (its workers start) and then ``--calls`` more back to back, the best kept; their closed loops are
checked equal.

``--whole PRESET`` times whole ``p2t sweep --preset PRESET`` runs instead (collection, fits, closed loops,
robustness, plots), each in its own process and folder: 1 local process, 2 local processes, 2 Ray tasks, in that
order; their metrics are checked equal in every value but the timings (its own section).

    python benchmarks/executor_speed.py [--whole main]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from benchmarks.koopman_fit import cpu_facts  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402

SECTION = "## The sweep's closed loops on Ray (`benchmarks/executor_speed.py`)"
WHOLE_SECTION = "## Whole sweeps on Ray (`benchmarks/executor_speed.py --whole`)"
CASES = [("local processes", 1), ("local processes", 2), ("Ray tasks", 2)]


def without_timings(value):
    """``value`` (a metrics tree) without its timing entries: keys naming seconds or latency."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if "seconds" not in k and "latency" not in k}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def differences(mine, theirs, where: str = "") -> list[str]:
    """Where two metrics trees differ (floats beyond 1e-6 relative), as paths."""
    if isinstance(mine, dict) and isinstance(theirs, dict):
        keys = set(mine) | set(theirs)
        return [d for k in sorted(keys, key=str) for d in differences(mine.get(k), theirs.get(k), f"{where}/{k}")]
    if isinstance(mine, list) and isinstance(theirs, list) and len(mine) == len(theirs):
        return [d for i, (a, b) in enumerate(zip(mine, theirs, strict=True)) for d in differences(a, b, f"{where}/{i}")]
    if isinstance(mine, float) and isinstance(theirs, float):
        same = math.isclose(mine, theirs, rel_tol=1e-6, abs_tol=1e-12) or (math.isnan(mine) and math.isnan(theirs))
        return [] if same else [where]
    return [] if mine == theirs else [where]


def whole_sweeps(preset: str) -> None:
    """Time whole ``p2t sweep`` runs of ``preset`` on each executor (see the module)."""
    seconds, metrics = {}, {}
    with tempfile.TemporaryDirectory() as folder:
        for kind, workers in CASES:
            out = Path(folder) / f"{kind.split()[0]}-{workers}"
            command = [sys.executable, "-m", "p2t.experiments.cli", "sweep", "--preset", preset, "--out", str(out),
                       "--workers", str(workers), "--executor", "ray" if kind == "Ray tasks" else "local",
                       "--quiet"]
            started = time.perf_counter()
            subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
            seconds[(kind, workers)] = time.perf_counter() - started
            metrics[(kind, workers)] = json.loads((out / "metrics.json").read_text())
            print(f"{kind}, {workers}: {seconds[(kind, workers)]:.1f} s", flush=True)
    reference = without_timings(metrics[CASES[0]])
    for case in CASES[1:]:
        differing = differences(without_timings(metrics[case]), reference)
        if differing:
            raise SystemExit(f"{case}: metrics differ from 1 local process's at {differing[:5]}")
    one, two, on_ray = (seconds[case] for case in CASES)
    phases = {case: metrics[case].get("seconds", {}) for case in CASES}
    names = sorted({name for phase in phases.values() for name in phase})
    rows = [f"| {kind} | {workers} | {seconds[(kind, workers)]:.0f} | {seconds[(kind, workers)] / one:.2f}x | "
            f"{seconds[(kind, workers)] / two:.2f}x | "
            + " | ".join(f"{phases[(kind, workers)].get(name, 0.0):.0f}" for name in names) + " |"
            for kind, workers in CASES]
    lines = [f"`python benchmarks/executor_speed.py --whole {preset}` on {os.cpu_count()} cores ({cpu_facts()}): "
             f"whole `p2t sweep --preset {preset}` runs, each in its own process from a fresh folder (collection, "
             "fits, closed loops, robustness, plots, the interpreter's start included), one after another in the "
             "order below; their metrics equal in every value but the timings (floats to 1e-6). Phases: the run's "
             "own `seconds` in metrics.json.", "",
             "| executor | workers | wall (s) | vs 1 process | vs 2 processes | "
             + " | ".join(f"{name} (s)" for name in names) + " |",
             "|---|---|---|---|---|" + "---|" * len(names), *rows, "",
             f"2 Ray tasks against 2 local processes: {on_ray / two:.2f}x (bar: at most 1.1x); 2 local processes "
             f"against 1: {two / one:.2f}x, 2 Ray tasks against 1 process: {on_ray / one:.2f}x (bar: at most 0.6x)."]
    publish(WHOLE_SECTION + f" ({preset})", lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--calls", type=int, default=3)
    parser.add_argument("--starts", type=int, default=40)
    parser.add_argument("--demonstrations", type=int, default=20)
    parser.add_argument("--whole", metavar="PRESET", default=None, help="time whole sweeps of this preset instead")
    args = parser.parse_args()
    if args.whole is not None:
        whole_sweeps(args.whole)
        return
    import ray
    from p2t.envs import worker_pool
    from p2t.envs.closed_loop import run_closed_loops
    from p2t.experiments.balance.config import ExperimentConfig
    from p2t.experiments.balance.pipeline import collect_training_data, fit_student, starts_and_seeds, teacher_gain

    config = ExperimentConfig.preset("paper")
    env = config.env_config()
    with tempfile.TemporaryDirectory() as folder:
        small = ExperimentConfig.from_mapping({"sizes": [args.demonstrations]}, base=config)
        demos = collect_training_data(small, Path(folder) / "train.npz", progress=False)
    student = fit_student(demos, size=args.demonstrations, variant="none", l1=0.0, ridge=1e-2, form=config.form,
                          gain=teacher_gain(env))
    starts, seeds = starts_and_seeds(config, "test", args.starts)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    cases = CASES
    best, first, loops = {case: float("inf") for case in cases}, {}, {}
    for kind, workers in cases:  # each executor's calls back to back, as a run makes them
        worker_pool.use_executor("ray" if kind == "Ray tasks" else "local")
        for call in range(args.calls + 1):
            started = time.perf_counter()
            loops[(kind, workers)] = run_closed_loops(student.policy(), starts, seeds, config=env,
                                                      horizon=config.test_horizon, observe="pixels", workers=workers)
            seconds = time.perf_counter() - started
            if call == 0:  # a run's first call: the workers start (and import torch and MuJoCo) in it
                first[(kind, workers)] = seconds
            else:
                best[(kind, workers)] = min(best[(kind, workers)], seconds)
        worker_pool.shutdown_shared_pools()
    worker_pool.use_executor("local")
    reference = loops[cases[0]]
    for case in cases[1:]:
        np.testing.assert_allclose(loops[case].states, reference.states, rtol=0, atol=1e-9)
    one, two, on_ray = (best[case] for case in cases)
    steps = int(reference.steps.sum())
    rows = [f"| {kind} | {workers} | {first[(kind, workers)]:.1f} | {best[(kind, workers)]:.1f} | "
            f"{steps / best[(kind, workers)]:,.0f} | {best[(kind, workers)] / one:.2f}x | "
            f"{best[(kind, workers)] / two:.2f}x |" for kind, workers in cases]
    lines = [f"`python benchmarks/executor_speed.py` on {os.cpu_count()} cores ({cpu_facts()}): the paper preset's "
             f"linear observer fitted on {args.demonstrations} demonstrations, closed loops from {args.starts} of its "
             f"test starts ({steps:,} steps rendered and read). Each executor makes its calls back to back, as a run "
             f"does: the first (its workers start in it) timed alone, then the best of {args.calls}; every row's "
             "closed loops equal the first row's to 1e-9.", "",
             "| executor | workers | first call (s) | seconds | steps/s | vs 1 process | vs 2 processes |",
             "|---|---|---|---|---|---|---|",
             *rows, "", f"2 Ray tasks against 2 local processes: {on_ray / two:.2f}x (bar: at most 1.1x); 2 local "
             f"processes against 1: {two / one:.2f}x, 2 Ray tasks against 1 process: {on_ray / one:.2f}x (bar: at "
             "most 0.6x)."]
    ray.shutdown()
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
