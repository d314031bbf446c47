"""The constrained L1 fit on held-out random sparse problems, against cvxpy/SCS, on this CPU and capped to AVX2.

``random_sparse_demonstrations`` (20 x 151 frames, 2,000 pixels, 5% lit, every pixel varying: 3,000 regression
rows) at seeds that no default was tuned on, ``l1 = 1e-3``, ``||A||_2 <= 0.95``, the folded observer. ADMM at its
default tolerance (a certified relative duality gap of 1e-3), with plain steps and with its default Anderson
acceleration; SCS (``fit(solver='cvxpy-scs')``, the kept pixels) at ``eps`` 1e-4, 1e-5 and 1e-6. The speed-up is
the fastest SCS run whose objective is within 1e-3 (relative) of the best of the row over ADMM's time. The whole
set runs twice in subprocesses: as the CPU is (its calibrated Gram path), and with oneDNN and MKL capped to AVX2 and
the float64 Gram path forced (the plain path of any CPU; an AVX2-only AMD EPYC calibrates to float32).

    python benchmarks/held_out_sparse.py
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.markdown import publish  # noqa: E402

SECTION = "## The constrained L1 fit on held-out sparse problems against SCS (`benchmarks/held_out_sparse.py`)"
AVX2 = {"ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "P2T_INTEGER_GRAM": "float64"}
OPTIONS = {"l1": 1e-3, "max_norm": 0.95}
SCS_EPS = (1e-4, 1e-5, 1e-6)
AGREE = 1e-3  # relative objective difference that counts as the same optimum


def measure(seeds: list[int], repeats: int) -> list[dict]:
    """Every fit of every seed in this process: ``[{seed, solver, seconds, objective, iterations, gram}]``."""
    import torch

    from p2t_torch import LinearObserver
    from p2t_torch.synthetic import random_sparse_demonstrations

    torch.set_num_threads(min(2, os.cpu_count() or 1))
    warnings.simplefilter("ignore", RuntimeWarning)

    def fit(estimates, frames, **options):
        observer = LinearObserver(state_dim=estimates.shape[-1], obs_dim=frames.shape[-1])
        started = time.perf_counter()
        observer.fit(estimates, None, frames, **OPTIONS, **options)
        return time.perf_counter() - started, observer.fit_report

    tiny = random_sparse_demonstrations(num_trajectories=2, obs_dim=48, seed=99)
    for solver in ("admm", "cvxpy-scs"):  # lazy set-up of either solver is no part of its time
        fit(*tiny, solver=solver)
    rows = []
    for seed in seeds:
        estimates, frames = random_sparse_demonstrations(num_trajectories=20, obs_dim=2000, seed=seed)
        cases = [("ADMM, plain steps", {"solver": "admm", "acceleration": 0}),
                 ("ADMM, Anderson (default)", {"solver": "admm"}),
                 *((f"SCS, eps {eps:g}", {"solver": "cvxpy-scs", "tol": eps}) for eps in SCS_EPS)]
        for label, options in cases:
            runs = [fit(estimates, frames, **options) for _ in range(repeats if options["solver"] == "admm" else 1)]
            seconds, report = min(runs, key=lambda run: run[0])
            rows.append({"seed": seed, "solver": label, "seconds": seconds, "objective": report.objective,
                         "iterations": report.iterations, "gram": getattr(report, "gram_path", "") or ""})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def run_child(seeds: list[int], repeats: int, env: dict) -> list[dict]:
    command = [sys.executable, __file__, "--child", "--repeats", str(repeats), "--seeds", *map(str, seeds)]
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, **env}, check=False)
    if done.returncode:
        raise RuntimeError(done.stderr[-2000:])
    return json.loads(done.stdout.strip().splitlines()[-1])


def table(rows: list[dict], cpu: str) -> list[str]:
    lines = []
    for seed in sorted({row["seed"] for row in rows}):
        group = [row for row in rows if row["seed"] == seed]
        best = min(row["objective"] for row in group)
        equal_scs = [row["seconds"] for row in group
                     if row["solver"].startswith("SCS") and row["objective"] <= best * (1 + AGREE)]
        for row in group:
            speedup = ""
            if row["solver"].startswith("ADMM") and equal_scs:
                speedup = f"{min(equal_scs) / row['seconds']:.0f}x"
            elif row["solver"].startswith("ADMM"):
                speedup = "no SCS run within 1e-3"
            lines.append(f"| {cpu} | {seed} | {row['solver']} | {row['gram'] or '-'} | {row['iterations']} | "
                         f"{row['seconds']:.2f} | "
                         f"{row['objective']:.7f} | {row['objective'] / best - 1:.1e} | {speedup} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--repeats", type=int, default=2, help="ADMM runs per case (the best is kept)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args.seeds, args.repeats)))
        return
    import torch

    native = run_child(args.seeds, args.repeats, {})
    capped = run_child(args.seeds, args.repeats, AVX2)
    lines = [f"`python benchmarks/held_out_sparse.py` on {os.cpu_count()} cores (torch CPU capability "
             f"{torch.backends.cpu.get_cpu_capability()}): `random_sparse_demonstrations(seed=s)` for seeds "
             f"{', '.join(map(str, args.seeds))} (20 x 151 frames, 2,000 pixels, 5% lit, 3,000 regression rows; the "
             "defaults were tuned on seed 0), folded observer, `l1 = 1e-3`, `max_norm = 0.95`. ADMM at its default "
             f"tolerance (best of {args.repeats} runs), SCS once per `eps`. *vs best*: objective over the seed's "
             "lowest, minus 1; *vs SCS*: the fastest SCS run within 1e-3 of the lowest over this row's time. "
             "*AVX2 cap*: a subprocess with `ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2 "
             "P2T_INTEGER_GRAM=float64`, SCS included.", "",
             "| CPU | seed | solver | Gram path | steps | time (s) | objective | vs best | vs SCS |",
             "|---|---|---|---|---|---|---|---|---|", *table(native, "as is"), *table(capped, "AVX2 cap")]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
