"""The Koopman observer's fit on the state rows it runs against the fit of every lifted row, side by side.

The observer re-lifts its estimate each step and keeps ``G z_{k+1}``, so only the state rows act. Today's fit
regresses only those (``x̂_{k+1}`` on the lifted regressors); the earlier fit regressed every lifted row
(``φ(x̂_{k+1})``, the authors' form). Both are timed here on the same data, in the same process, alternating,
best of ``--repeats``: the whole fit (lifting, screening, assembly and solve). The rows are separable, so
the every-row solution's state rows solve the state-row problem too: its objective there is reported beside
the state-row fit's.

    python benchmarks/koopman_state_rows.py [--demonstrations runs/swingup-paper/data/train.npz]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from benchmarks.koopman_fit import cpu_facts, recorded_swing_ups, swing_ups  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import KoopmanObserver  # noqa: E402
from p2t_torch.lifting import authors_lifting  # noqa: E402
from p2t_torch.regression import objective  # noqa: E402
from p2t_torch.solvers import solve  # noqa: E402

SECTION = "## The Koopman observer fitted on the rows it runs (`benchmarks/koopman_state_rows.py`)"


def every_row_fit(data, options):
    """The earlier fit: the same regression with every lifted row ``φ(x̂_{k+1})`` as targets; its solution."""
    observer = KoopmanObserver(lifting=authors_lifting(), obs_dim=data[2].shape[-1], input_dim=1).double()
    regression = observer.regression(*data, **options)
    states = data[0].to(torch.float64)
    lifted = observer.lifting(states[:, 1:]).reshape(-1, observer.lifted_dim)
    problem = dataclasses.replace(regression.problem, targets=lifted)
    solution, _ = solve(problem, "auto")
    return problem, solution


def state_row_fit(data, options):
    observer = KoopmanObserver(lifting=authors_lifting(), obs_dim=data[2].shape[-1], input_dim=1).double()
    observer.fit(*data, **options)
    return observer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trajectories", type=int, default=20)
    parser.add_argument("--samples", type=int, default=90)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--demonstrations", type=Path, default=None,
                        help="the first --trajectories recorded swing-ups of this train.npz (its own section)")
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    warnings.simplefilter("ignore", RuntimeWarning)
    recorded = args.demonstrations is not None
    data = recorded_swing_ups(args.demonstrations, args.trajectories) if recorded else swing_ups(
        args.trajectories, args.samples)
    rows = []
    for options in (dict(ridge=1e-2), dict(l1=2e-3), dict(l1=2e-3, l1_dynamics=1e-3)):
        every, state = math.inf, math.inf
        for _ in range(args.repeats):
            started = time.perf_counter()
            problem, solution = every_row_fit(data, options)
            every = min(every, time.perf_counter() - started)
            started = time.perf_counter()
            observer = state_row_fit(data, options)
            state = min(state, time.perf_counter() - started)
        n = observer.state_dim
        rows_only = dataclasses.replace(problem, targets=problem.targets[:, :n])
        kept = dataclasses.replace(solution, coefficients={k: v[:n] for k, v in solution.coefficients.items()},
                                   pixels=solution.pixels[:n])
        their = objective(rows_only, kept)
        mine = observer.fit_report.objective
        gap = "" if observer.fit_report.gap is None else f"{observer.fit_report.gap / mine:.1e}"
        described = ", ".join(f"{key}={value}" for key, value in options.items())
        parameters = sum(p.numel() for p in observer.parameters())
        rows.append(f"| {described} | {observer.fit_report.path} | {every:.2f} | {state:.2f} | {every / state:.1f}x | "
                    f"{their:.6f} | {mine:.6f} | {gap} | {observer.fit_report.iterations} | "
                    f"{problem.target_dim * parameters // n:,} | {parameters:,} |")
        print(rows[-1], flush=True)
    report = observer.fit_report
    what = (f"the first {args.trajectories} recorded swing-ups of `{args.demonstrations}`" if recorded
            else f"{args.trajectories} sketched swing-ups x {args.samples} samples (`benchmarks/koopman_fit.py`'s)")
    command = "python benchmarks/koopman_state_rows.py"
    command += f" --demonstrations {args.demonstrations}" if recorded else ""
    lines = [f"`{command}`"
             f" on {os.cpu_count()} cores (2 threads, {cpu_facts()}): {what} = {report.num_samples} regression "
             f"rows, {report.kept_pixels} of 20,000 pixels varying, the authors' 48-dim lifting. Seconds of the whole "
             f"fit, best of {args.repeats}, the two fits alternating in one process; *objective*: the state-row "
             "problem's, at the every-row fit's state rows and at the state-row fit (the rows are separable: "
             "the same optimum, each certified to its own tolerance 1e-3).", "",
             "| options | solver path (state rows) | every row (s) | state rows (s) | speed-up | objective, every-row "
             "fit | objective, state-row fit | gap | iterations | parameters, every row | parameters, state rows |",
             "|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    publish(SECTION + (" on recorded swing-ups" if recorded else ""), lines)


if __name__ == "__main__":
    main()
