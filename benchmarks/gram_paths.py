"""The exact integer Gram of uint8 codes on each path, side by side, and what the path does to whole fits.

Every path of :func:`p2t_torch.linalg.integer_gram` gives the same exact integers (checked here, entry for
entry); they differ in speed (:mod:`p2t_torch.gram_path`). Each case times the float64 path, the float32 path
(centred codes in row blocks whose partial sums stay below ``2^24``) and, where this CPU's int8 product is exact
and not several times slower, the int8 path, in turns, best of ``--repeats``; *floor*: one float32 ``gram`` of
the same codes already in float32 (the product alone: what the float32 path costs without centring, blocking
and the float64 sum). Cases: the held-out random sparse problem (3,000 x 2,000, 5% lit), uniform random codes
(the widest spread: the most row blocks), sketched cart-pole frames (40 x 150 frames, the pixels that vary) and
the sample kernel ``Y Y^T`` of dense noisy sketches (3,000 x 20,000: what a wide fit forms). Then whole fits with
the path forced (``P2T_INTEGER_GRAM``): the held-out problem's L1 + ball fit and the sketches' ridge closed
form, in turns; their parameters are checked equal.

    python benchmarks/gram_paths.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import torch  # noqa: E402
from benchmarks.koopman_fit import cpu_facts  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import LinearObserver  # noqa: E402
from p2t_torch.gram_path import calibrated_path, int8_fault  # noqa: E402
from p2t_torch.linalg import gram, integer_gram  # noqa: E402
from p2t_torch.synthetic import image_like_demonstrations, random_sparse_demonstrations  # noqa: E402
# isort: on

SECTION = "## Exact Gram paths side by side (`benchmarks/gram_paths.py`)"


def cases() -> list[tuple[str, torch.Tensor]]:
    """``(label, codes (rows, columns) uint8)``: the Gram ``codes^T codes`` of each is timed."""
    _, sparse = random_sparse_demonstrations(num_trajectories=20, obs_dim=2000, seed=1)
    uniform = torch.randint(0, 256, (3000, 2000), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    _, sketch = image_like_demonstrations(num_trajectories=40, horizon=150, frames_dtype=torch.uint8)
    sketch = sketch.flatten(0, 1)
    sketch = sketch[:, (sketch != sketch[:1]).any(dim=0)]
    _, dense = image_like_demonstrations(num_trajectories=20, horizon=150, frames_dtype=torch.uint8, sensor_noise=4)
    return [("held-out random sparse", sparse[:, 1:].flatten(0, 1).contiguous()),
            ("uniform random codes", uniform),
            ("sketches, varying pixels", sketch.contiguous()),
            ("dense sketches, sample kernel Y Y^T", dense.flatten(0, 1).mT.contiguous())]


def best_times(runs: dict, repeats: int) -> dict[str, float]:
    """Best seconds of each of ``runs`` (name: callable), timed in turns."""
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(repeats):
        for name, run in runs.items():
            started = time.perf_counter()
            run()
            best[name] = min(best[name], time.perf_counter() - started)
    return best


def gram_rows(repeats: int, int8_usable: bool) -> list[str]:
    rows = []
    for label, codes in cases():
        paths = ["float64", "float32"] + (["int8"] if int8_usable else [])
        results = {path: integer_gram(codes, path=path) for path in paths}
        for path in paths[1:]:
            if not torch.equal(results[path], results["float64"]):
                raise AssertionError(f"{label}: the {path} Gram differs from the float64 one")
        singles = codes.to(torch.float32)
        runs = {path: (lambda path=path, codes=codes: integer_gram(codes, path=path)) for path in paths}
        runs["floor"] = lambda singles=singles: gram(singles)
        seconds = best_times(runs, repeats)
        int8 = f"{seconds['int8']:.3f} | {seconds['int8'] / seconds['float64']:.2f}x" if int8_usable else "— | —"
        rows.append(f"| {label} | {codes.shape[0]:,} x {codes.shape[1]:,} | {seconds['float64']:.3f} | "
                    f"{seconds['float32']:.3f} | {seconds['float32'] / seconds['float64']:.2f}x | {int8} | "
                    f"{seconds['floor']:.3f} | {seconds['float32'] / seconds['floor']:.2f}x | exact, equal |")
        print(rows[-1], flush=True)
    return rows


def fit_rows(repeats: int) -> list[str]:
    estimates, frames = random_sparse_demonstrations(num_trajectories=20, obs_dim=2000, seed=1)
    sketch_estimates, sketch_frames = image_like_demonstrations(num_trajectories=40, horizon=150,
                                                                frames_dtype=torch.uint8)
    fits = [("held-out random sparse, L1 1e-3 + ball 0.95 (ADMM)", estimates, frames, {"l1": 1e-3, "max_norm": 0.95}),
            ("sketches, 40 x 150 frames, ridge 1e-2 (closed form)", sketch_estimates, sketch_frames, {"ridge": 1e-2})]
    rows = []
    for label, states, images, options in fits:
        observers = {}

        def fit(path, states=states, images=images, options=options, observers=observers):
            os.environ["P2T_INTEGER_GRAM"] = path
            observer = LinearObserver(state_dim=states.shape[-1], obs_dim=images.shape[-1])
            observers[path] = observer.fit(states, None, images, **options)

        seconds = best_times({path: (lambda path=path: fit(path)) for path in ("float64", "float32")}, repeats)
        os.environ.pop("P2T_INTEGER_GRAM")
        first, second = (torch.cat([p.detach().flatten() for p in observers[path].parameters()])
                         for path in ("float64", "float32"))
        difference = float((first - second).norm() / first.norm())
        report = observers["float32"].fit_report
        rows.append(f"| {label} | {report.num_samples:,} x {report.kept_pixels:,} | {seconds['float64']:.3f} | "
                    f"{seconds['float32']:.3f} | {seconds['float32'] / seconds['float64']:.2f}x | "
                    f"{difference:.1e} |")
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    warnings.simplefilter("ignore", RuntimeWarning)
    os.environ.pop("P2T_INTEGER_GRAM", None)
    calibration = calibrated_path(torch.get_num_threads())
    # int8 is timed only where it is exact and the calibration did not find it several times behind float64
    int8_usable = int8_fault() is None and "int8" in calibration.reason and calibration.name == "int8"
    lines = [f"`python benchmarks/gram_paths.py --repeats {args.repeats}` on {os.cpu_count()} cores "
             f"({cpu_facts()}), {torch.get_num_threads()} threads. *floor*: one float32 `gram` of the codes "
             f"already as float32. Every path's Gram checked equal to float64's, entry for entry. This process's "
             f"calibration (what `auto` picks): **{calibration.name}** ({calibration.reason}).", "",
             "| codes | rows x columns | float64 (s) | float32 (s) | float32 / float64 | int8 (s) | int8 / float64 "
             "| floor (s) | float32 / floor | Grams |",
             "|---|---|---|---|---|---|---|---|---|---|",
             *gram_rows(args.repeats, int8_usable), "",
             "Whole fits with the path forced (`P2T_INTEGER_GRAM`), in turns, best of the same repeats; *parameters*: "
             "`||θ_float32 - θ_float64|| / ||θ_float64||` over every parameter.", "",
             "| fit | samples x kept pixels | float64 path (s) | float32 path (s) | float32 / float64 | parameters |",
             "|---|---|---|---|---|---|",
             *fit_rows(args.repeats)]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
