"""Where an ADMM fit's time goes on tall problems, with the physical floor of each part beside it.

A tall L1 + ball fit (more samples than kept pixels) runs in pixel space (:mod:`p2t_torch.solvers.admm`): one
pixel Gram, a Cholesky factor (and, after enough solves, the inverse) of ``2 Y^T Π Y + τ I`` per ``ρ``, then per
step one product of the ``n x q`` gains with that ``q x q`` factor, a ``n x n`` SVD for the ball, and every
tenth step a duality-gap check (a product with the Gram). Each fit runs under cProfile; its time is split by the
functions that do these jobs. The floors are the same operations timed alone on the same matrices: one Gram,
one Cholesky, and the step's one ``(n, q) x (q, q)`` product, whose cost is reading the ``q x q`` float64
matrix from memory.

    python benchmarks/admm_step_profile.py
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import torch  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import LinearObserver  # noqa: E402
from p2t_torch.pixels import as_intensities, pixel_gram  # noqa: E402
from p2t_torch.synthetic import random_sparse_demonstrations  # noqa: E402
# isort: on

SECTION = "## Where a tall ADMM fit's time goes (`benchmarks/admm_step_profile.py`)"
# (label, function-name predicate) in the order of the table; "other" is the rest of the fit
PARTS = (("pixel Gram", lambda file, name: file.endswith("linalg.py") and name in ("_product", "gram", "integer_gram")),
         ("factorisations", lambda file, name: "linalg_cholesky" in name or "cholesky_inverse" in name),
         ("step solves", lambda file, name: (file.endswith("admm.py") and name == "apply")
          or "linalg_solve_triangular" in name),
         ("gap checks", lambda file, name: name == "pixel_gram_apply"),
         ("ball (SVD)", lambda file, name: "linalg_svd" in name))


def timed(function, repeats: int = 7) -> float:
    """Median seconds of ``function()``."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def profile_fit(estimates: torch.Tensor, frames: torch.Tensor, options: dict) -> tuple[LinearObserver, dict, float]:
    """One fit under cProfile: the observer, seconds per part (:data:`PARTS`, plus ``"other"``), the fit's seconds."""
    observer = LinearObserver(state_dim=estimates.shape[-1], obs_dim=frames.shape[-1]).double()
    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.runcall(observer.fit, estimates, None, frames, **options)
    total = time.perf_counter() - started
    parts = dict.fromkeys([label for label, _ in PARTS], 0.0)
    for (file, _, name), (_, _, own, _, _) in pstats.Stats(profiler).stats.items():
        for label, belongs in PARTS:
            if belongs(file, name):
                parts[label] += own
                break
    parts["other"] = max(total - sum(parts.values()), 0.0)
    return observer, parts, total


def floors(frames: torch.Tensor, state_dim: int) -> dict:
    """The parts' floors on these frames: one Gram, one Cholesky, one step's product (median seconds)."""
    future = frames[:, 1:].reshape(-1, frames.shape[-1])
    values = as_intensities(future, torch.float64)
    codes = future if future.dtype == torch.uint8 else None
    gram = pixel_gram(values, codes)
    system = 2.0 * gram + 1e-3 * float(gram.diagonal().mean()) * torch.eye(gram.shape[0], dtype=torch.float64)
    inverse = torch.cholesky_inverse(torch.linalg.cholesky(system))
    rows = torch.randn(state_dim, gram.shape[0], dtype=torch.float64)
    return {"gram": timed(lambda: pixel_gram(values, codes), 3),
            "cholesky": timed(lambda: torch.linalg.cholesky(system), 3), "product": timed(lambda: rows @ inverse, 51)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[2, 0],
                        help="seeds of the random sparse 3,000 x 2,000 problem (2: the ball binds)")
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    warnings.simplefilter("ignore", RuntimeWarning)
    options = {"l1": 1e-3, "max_norm": 0.95}
    rows = []
    for seed, memory in ((seed, memory) for seed in args.seeds for memory in (0, 10)):
        estimates, frames = random_sparse_demonstrations(num_trajectories=20, obs_dim=2000, seed=seed)
        case = {**options, "acceleration": memory}
        profile_fit(estimates, frames, case)  # warm-up (the Gram path's calibration, allocations)
        observer, parts, total = profile_fit(estimates, frames, case)
        floor = floors(frames, estimates.shape[-1])
        steps = observer.fit_report.iterations
        per_step = (parts["step solves"] + parts["ball (SVD)"]) / max(steps, 1)
        floor_total = floor["gram"] + floor["cholesky"] + steps * floor["product"]
        described = " | ".join(f"{parts[label]:.2f}" for label, _ in (*PARTS, ("other", None)))
        accelerated = f"Anderson, memory {memory}" if memory else "plain"
        rows.append(f"| random sparse, seed {seed} | {accelerated} | {steps} | {total:.2f} | "
                    f"{described} | "
                    f"{1e3 * per_step:.2f} | {1e3 * floor['product']:.2f} | {floor['gram']:.2f} | "
                    f"{floor['cholesky']:.2f} | {floor_total:.2f} | {total / floor_total:.1f}x |")
        print(rows[-1], flush=True)
    lines = [f"`python benchmarks/admm_step_profile.py` on {os.cpu_count()} cores ({torch.get_num_threads()} threads, "
             f"torch CPU capability {torch.backends.cpu.get_cpu_capability()}): `random_sparse_demonstrations` "
             "(20 x 151 "
             "frames, 2,000 pixels, 5% lit: 3,000 regression rows), the folded observer, `l1 = 1e-3`, "
             "`max_norm = 0.95`, ADMM (`admm/pixel-space`) at its default tolerance, with plain steps and with its "
             "default Anderson acceleration. Seconds of one fit under cProfile (after a warm-up "
             "fit), split by the functions doing each part; *per step*: the step solves and the ball's SVD over the "
             "steps; *floors*: one step's `(4, q) x (q, q)` float64 product, one pixel Gram, one Cholesky, each timed "
             "alone (median); *fit floor*: one Gram + one Cholesky + steps x one product.", "",
             "| problem | steps taken as | steps | fit (s) | pixel Gram | factorisations | step solves | gap checks "
             "| ball (SVD) | other | per step (ms) | floor per step (ms) | Gram floor (s) | Cholesky floor (s) "
             "| fit floor (s) | fit / floor |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
