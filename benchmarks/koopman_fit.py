"""Koopman-observer fit time on swing-up-sized data (the aim: under 10 s with L1 on 2 cores).

Synthetic swing-ups: the pole of a sketched cart-pole (125x160, 8-bit) swept from hanging to upright over
90 samples, the cart moving, 20 trajectories with different noise; the estimates lift by the authors'
48-dimensional lifting (or the paper's 56). Varying pixels then outnumber samples (wide: the fit works
in the sample space). Each fit is timed in its own process turn, best of ``--repeats``.

    python benchmarks/koopman_fit.py
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.fit_speed import cpu_model  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import KoopmanObserver  # noqa: E402
from p2t_torch.lifting import authors_lifting, paper_lifting  # noqa: E402
from p2t_torch.solvers import admm  # noqa: E402
from p2t_torch.synthetic import sketch_cartpole  # noqa: E402

SECTION = "## Koopman fit on swing-up-sized data (`benchmarks/koopman_fit.py`)"


def swing_ups(trajectories: int, samples: int, seed: int = 0):
    """``(states (B, T, 4), inputs (B, T-1, 1), frames (B, T, 125*160) uint8)`` of sketched swing-ups."""
    generator = torch.Generator().manual_seed(seed)
    phase = torch.linspace(0.0, 1.0, samples, dtype=torch.float64)
    noise = lambda *shape: torch.randn(*shape, generator=generator, dtype=torch.float64)  # noqa: E731
    angle = math.pi * (1.0 - phase) * (1.0 + 0.05 * noise(trajectories, 1)) + 0.4 * torch.sin(
        3 * math.pi * phase) * (1 + 0.1 * noise(trajectories, 1))
    position = 0.5 * torch.sin(2 * math.pi * phase) * (1 + 0.2 * noise(trajectories, 1))
    dt = 1.0 / 30.0
    velocity = torch.gradient(position, spacing=dt, dim=1)[0]
    rate = torch.gradient(angle, spacing=dt, dim=1)[0]
    states = torch.stack([position, angle, velocity, rate], dim=2)
    frames = (sketch_cartpole(position, angle) * 255).round().to(torch.uint8).flatten(2)
    inputs = 3.0 * torch.sin(2 * math.pi * phase[:-1]).expand(trajectories, -1).unsqueeze(2) + 0.1 * noise(
        trajectories, samples - 1, 1)
    return states, inputs, frames


def recorded_swing_ups(path: Path, trajectories: int):
    """``(estimates, applied forces, frames uint8 (B, T, H*W))`` of the first ``trajectories`` recorded swing-ups
    (a ``p2t swingup`` run's ``data/train.npz``)."""
    saved = np.load(path)
    frames = saved["images"][:trajectories]
    return (torch.as_tensor(saved["estimates"][:trajectories]), torch.as_tensor(saved["applied"][:trajectories]),
            torch.as_tensor(frames.reshape(*frames.shape[:2], -1)))


def time_fit(lifting, data, options, repeats, *, plain=False):
    """Best-of-``repeats`` seconds of one fit and its report; ``plain`` keeps the plain sample-space ADMM
    (the eigenbasis path switched off, as before it existed), for the side-by-side baseline."""
    best, observer = math.inf, None
    applies = admm.eigen_basis_applies
    if plain:
        admm.eigen_basis_applies = lambda *args, **kwargs: False
    try:
        for _ in range(repeats):
            observer = KoopmanObserver(lifting=lifting, obs_dim=data[2].shape[-1], input_dim=1).double()
            started = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                observer.fit(*data, **options)
            best = min(best, time.perf_counter() - started)
    finally:
        admm.eigen_basis_applies = applies
    return best, observer.fit_report, int((observer.L != 0).sum())


def cpu_facts() -> str:
    """The CPU, torch's vector capability and any MKL / oneDNN cap in the environment."""
    caps = [f"{key}={os.environ[key]}" for key in ("MKL_ENABLE_INSTRUCTIONS", "ONEDNN_MAX_CPU_ISA")
            if key in os.environ]
    return (f"{cpu_model()}, torch CPU capability {torch.backends.cpu.get_cpu_capability()}"
            + (f", capped by {' '.join(caps)}" if caps else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trajectories", type=int, default=20)
    parser.add_argument("--samples", type=int, default=90)
    parser.add_argument("--repeats", type=int, default=2, help="best of this many, but for the plain ADMM")
    parser.add_argument("--label", default="", help="appended to the section title (e.g. a capped CPU run)")
    parser.add_argument("--demonstrations", type=Path, default=None,
                        help="fit the first --trajectories recorded swing-ups of this train.npz instead (its own "
                             "section; the plain ADMM stops at 2,000 steps)")
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    recorded = args.demonstrations is not None
    data = recorded_swing_ups(args.demonstrations, args.trajectories) if recorded else swing_ups(
        args.trajectories, args.samples)
    rows = []
    cases = [("authors (48)", authors_lifting, dict(ridge=1e-2)),
             ("authors (48)", authors_lifting, dict(l1=2e-3)),
             ("authors (48)", authors_lifting, dict(l1=2e-3, l1_dynamics=1e-3)),
             ("paper (56)", paper_lifting, dict(l1=2e-3, l1_dynamics=1e-3))][:3 if recorded else 4]
    for label, make, options in cases:
        described = ", ".join(f"{key}={value}" for key, value in options.items())
        paths = [("closed form", False)] if "l1" not in options else [("plain ADMM", True), ("eigenbasis ADMM", False)]
        baseline = None
        for path, plain in paths:
            stop = {"max_iter": 2000} if recorded and plain else {}
            seconds, report, nonzeros = time_fit(make(), data, {**options, **stop}, 1 if plain else args.repeats,
                                                 plain=plain)
            baseline = seconds if plain else baseline
            ratio = f"{baseline / seconds:.1f}x" if baseline is not None and not plain else ""
            gap = "" if report.gap is None else f"{report.gap / max(report.objective, 1e-300):.1e}"
            rows.append(f"| {label} | {described} | {path} | {seconds:.2f} | {ratio} | {report.iterations} | {gap} | "
                        f"{'yes' if report.converged else 'no'} | {report.objective:.6f} | {nonzeros:,} |")
            print(rows[-1], flush=True)
    samples = report.num_samples
    what = (f"the first {args.trajectories} recorded swing-ups of `{args.demonstrations}` (the plain ADMM stopped at "
            f"2,000 steps)" if recorded else f"{args.trajectories} sketched swing-ups x {args.samples} samples")
    lines = [f"`python benchmarks/koopman_fit.py{' --demonstrations ' + str(args.demonstrations) if recorded else ''}` "
             f"on {os.cpu_count()} cores (2 threads, {cpu_facts()}): "
             f"{what} = {samples} regression rows, 125x160 "
             f"8-bit frames, {report.kept_pixels} of 20,000 pixels varying (wide: the solve runs in the "
             f"{samples}-sample space). Time of `fit` (lifting, screening, assembly and solve): the plain ADMM "
             f"(the eigenbasis path switched off) once, the others best of {args.repeats}; relative duality gap at "
             "the stop (tol 1e-3); speed-up against the plain ADMM in the same run.", "",
             "| lifting | options | solver path | seconds | speed-up | iterations | gap | converged | objective | "
             "non-zero gains |", "|---|---|---|---|---|---|---|---|---|---|", *rows]
    publish(SECTION + (" on recorded swing-ups" if recorded else "") + args.label, lines)


if __name__ == "__main__":
    main()
