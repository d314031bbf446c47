"""The Koopman observer's fit on the state rows it runs against the fit of every lifted row, side by side.

The observer re-lifts its estimate each step and keeps ``G z_{k+1}``, so only the state rows act. Today's fit
regresses only those (``x̂_{k+1}`` on the lifted regressors); the earlier fit regressed every lifted row
(``φ(x̂_{k+1})``, the authors' form). Both are timed here on the same data, in the same process, alternating,
best of ``--repeats``: the whole fit (lifting, screening, assembly and solve). The rows are separable, so
the every-row solution's state rows solve the state-row problem too: its objective there is reported beside
the state-row fit's.

``--base REV`` also times the observer's own fit at an earlier revision (default: the last one that fitted
every lifted row), in fresh processes of a git worktree taking turns with this checkout's, on the same data:
the fit a user had then against the one they have now.

    python benchmarks/koopman_state_rows.py [--demonstrations runs/swingup-paper/data/train.npz] [--base fb8ff31]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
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
BASE = "fb8ff31"  # the last revision whose KoopmanObserver fitted every lifted row

# The observer's own fit in a fresh process of a checkout (``sys.argv``: data file, options, repeats, threads,
# where to save the fitted parameters); prints its best seconds and iterations.
FIT_SCRIPT = """
import json, sys, time, warnings
import torch
torch.set_num_threads(int(sys.argv[4]))
warnings.simplefilter("ignore")
from p2t_torch import KoopmanObserver
from p2t_torch.lifting import authors_lifting
states, inputs, frames = torch.load(sys.argv[1])
best = float("inf")
for _ in range(int(sys.argv[3])):
    observer = KoopmanObserver(lifting=authors_lifting(), obs_dim=frames.shape[-1], input_dim=1).double()
    started = time.perf_counter()
    observer.fit(states, inputs, frames, **json.loads(sys.argv[2]))
    best = min(best, time.perf_counter() - started)
torch.save(observer.state_dict(), sys.argv[5])
import p2t_torch
print(json.dumps({"seconds": best, "iterations": observer.fit_report.iterations, "module": p2t_torch.__file__}))
"""


def fit_in(checkout: Path, data_file: Path, options: dict, repeats: int, saved: Path) -> dict:
    """The observer's fit in a fresh process of ``checkout``: its best seconds and iterations."""
    env = {"PYTHONPATH": str(checkout), "PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}
    out = subprocess.run([sys.executable, "-c", FIT_SCRIPT, str(data_file), json.dumps(options), str(repeats),
                          str(min(2, os.cpu_count() or 1)), str(saved)],
                         cwd=checkout, env=env, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(result["module"]).resolve().is_relative_to(checkout.resolve()):
        raise RuntimeError(f"the fit at {checkout} imported p2t_torch from {result['module']}")
    return result


def state_row_objective(observer, data, options) -> float:
    """``Σ_k |x̂_{k+1} - A φ(x̂_k) - B u_k - C (u_k φ(x̂_k)) - L y_{k+1} - d|^2`` plus the L1 terms of ``options``,
    over the state rows of ``observer`` (its parameters as loaded: any revision's observer reads the same way)."""
    states, inputs, frames = (t.to(torch.float64) for t in data)
    lifted = observer.lifting(states[:, :-1])
    regressors = torch.cat([lifted, inputs, inputs * lifted], dim=-1)
    pixels = frames[:, 1:] / 255.0
    dynamics = torch.cat([observer.A, observer.B, observer.C], dim=1).detach().double()
    prediction = regressors @ dynamics.mT + pixels @ observer.L.detach().double().mT + observer.d.detach().double()
    value = float((states[:, 1:] - prediction).square().sum())
    value += options.get("l1", 0.0) * float(observer.L.detach().abs().sum())
    value += options.get("ridge", 0.0) * float(observer.L.detach().square().sum())
    value += options.get("l1_dynamics", 0.0) * float(dynamics.abs().sum() + observer.d.detach().abs().sum())
    return value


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


def time_base(base: str, data, turns: int) -> dict:
    """Per option: the observer's own fit at ``base`` and at this checkout, in fresh processes taking turns on
    the same data, best of ``turns`` each; ``base``'s state rows scored by :func:`state_row_objective`."""
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        worktree = folder / "base"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(worktree), base], cwd=ROOT, check=True)
        try:
            torch.save(data, folder / "data.pt")
            for options in (dict(ridge=1e-2), dict(l1=2e-3), dict(l1=2e-3, l1_dynamics=1e-3)):
                then, now = [], []
                for _ in range(turns):
                    then.append(fit_in(worktree, folder / "data.pt", options, 1, folder / "base.pt"))
                    now.append(fit_in(ROOT, folder / "data.pt", options, 1, folder / "head.pt"))
                observer = KoopmanObserver(lifting=authors_lifting(), obs_dim=data[2].shape[-1], input_dim=1).double()
                observer.load_state_dict(torch.load(folder / "base.pt"))
                described = ", ".join(f"{key}={value}" for key, value in options.items())
                results[described] = (dict(min(then, key=lambda r: r["seconds"]),
                                           objective=state_row_objective(observer, data, options)),
                                      min(now, key=lambda r: r["seconds"]))
                print(described, results[described], flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=ROOT, check=False)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trajectories", type=int, default=20)
    parser.add_argument("--samples", type=int, default=90)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--demonstrations", type=Path, default=None,
                        help="the first --trajectories recorded swing-ups of this train.npz (its own section)")
    parser.add_argument("--base", default=BASE, help="the earlier revision whose own fit is timed too ('' for none)")
    parser.add_argument("--turns", type=int, default=2, help="fresh processes per revision and option, in turns")
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    warnings.simplefilter("ignore", RuntimeWarning)
    recorded = args.demonstrations is not None
    data = recorded_swing_ups(args.demonstrations, args.trajectories) if recorded else swing_ups(
        args.trajectories, args.samples)
    rows, before = [], {}
    if args.base:
        before = time_base(args.base, data, args.turns)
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
        row = (f"| {described} | {observer.fit_report.path} | {every:.2f} | {state:.2f} | {every / state:.1f}x | "
               f"{their:.6f} | {mine:.6f} | {gap} | {observer.fit_report.iterations} | "
               f"{problem.target_dim * parameters // n:,} | {parameters:,} |")
        if before:
            then, now = before[described]
            row += (f" {then['seconds']:.2f} | {now['seconds']:.2f} | {then['seconds'] / now['seconds']:.1f}x | "
                    f"{then['objective']:.6f} | {then['iterations']} |")
        rows.append(row)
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
             "the same optimum, each certified to its own tolerance 1e-3)."
             + (f" *{args.base}'s fit*: the observer's own fit at revision {args.base} (it regressed every lifted "
                f"row), and *this fit* the same call on this checkout, each in a fresh process, {args.turns} turns "
                "each in alternation on the same data, the best of each; its state rows scored on the state-row "
                "problem." if before else ""), "",
             "| options | solver path (state rows) | every row (s) | state rows (s) | speed-up | objective, every-row "
             "fit | objective, state-row fit | gap | iterations | parameters, every row | parameters, state rows |"
             + (f" {args.base}'s fit, every row (s) | this fit, fresh process (s) | speed-up on {args.base} | "
                f"objective, {args.base}'s state rows | {args.base}'s iterations |" if before else ""),
             "|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|---|---|---|" if before else ""), *rows]
    publish(SECTION + (" on recorded swing-ups" if recorded else ""), lines)


if __name__ == "__main__":
    main()
