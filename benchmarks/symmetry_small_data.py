"""Symmetries of the scene at small data: how much do mirrored and moved copies of a demonstration teach?

The paper sweep's plain closed form (``l1 = 0``, ridge 1e-2) of the first ``--sizes`` demonstrations of its data
(``runs/paper/data/train.npz``, collected if missing), fitted on the demonstrations alone, with their mirrors
(:meth:`~p2t.envs.demonstrations.Demonstrations.mirrored`: frames flipped left to right, states and forces negated),
with copies moved along the rail (:meth:`~p2t.envs.demonstrations.Demonstrations.translated`: frames shifted by whole
pixels, ``x`` moved by the camera's metres per pixel), and with both; scored on the sweep's 20 validation and 100
test starts. Beside it, how far a mirrored or shifted frame is from a true render of the mirrored or moved state
(anti-aliasing is not exactly symmetric, and perspective shows the bodies' sides), over frames of the
demonstrations themselves.

    python benchmarks/symmetry_small_data.py
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.envs.demonstrations import Demonstrations  # noqa: E402
from p2t.envs.pixel_cartpole import PixelCartPole  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import (  # noqa: E402
    collect_training_data, evaluate_student, fit_student, load_training_data, teacher_gain)
# isort: on

SECTION = "## Symmetries of the scene at small data (`benchmarks/symmetry_small_data.py`)"
FITS = ((False, 0), (True, 0), (False, 2), (True, 1), (True, 2))  # (mirror, translate)


def render_gap(demos: Demonstrations, env, frames: int, *, mirror: bool = False, pixels: int = 0,
               seed: int = 0) -> dict:
    """Grey-level differences between a transformed frame (mirrored, then shifted ``pixels`` to the right) and
    the render of the same transform of the true state, over ``frames`` frames drawn from ``demos``: mean per
    pixel, the largest, and pixels off by more than 2 per frame."""
    rng = np.random.default_rng(seed)
    picks = [(int(b), int(k)) for b, k in zip(rng.integers(0, len(demos), frames),
                                              rng.integers(0, demos.images.shape[1], frames), strict=True)]
    gaps = []
    with PixelCartPole(env, seed=0) as cart:
        move = np.array([pixels * cart.metres_per_pixel(), 0.0, 0.0, 0.0])
        for b, k in picks:
            state, frame = demos.true_states[b, k], demos.images[b, k]
            if mirror:
                state, frame = -state, frame[:, ::-1]
            rendered = cart.reset(state + move).astype(np.int16)
            gaps.append(np.abs(rendered - np.roll(frame, pixels, axis=1).astype(np.int16)))
    gaps = np.stack(gaps)
    return {"mean": float(gaps.mean()), "max": int(gaps.max()), "pixels_off": float((gaps > 2).sum((1, 2)).mean()),
            "lit": float((demos.images[[b for b, _ in picks], [k for _, k in picks]] > 2).sum((1, 2)).mean())}


def fitted_on(mirror: bool, translate: int) -> str:
    parts = ["demonstrations"] + (["mirrors"] if mirror else []) + ([f"moves ±{translate} px"] if translate else [])
    return " + ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--ridge", type=float, default=1e-2)
    parser.add_argument("--frames", type=int, default=200, help="frames to measure each transform's render gap on")
    parser.add_argument("--data", type=Path, default=Path("runs/paper/data/train.npz"))
    args = parser.parse_args()
    config = ExperimentConfig.preset("paper")
    collect_training_data(config, args.data)
    demos = load_training_data(args.data, config)
    env = config.env_config()
    gain = teacher_gain(env)
    sample = demos.select(range(max(args.sizes)))
    gaps = {name: render_gap(sample, env, args.frames, **kwargs) for name, kwargs in (
        ("mirrored", {"mirror": True}), ("shifted 1 px", {"pixels": 1}), ("shifted 2 px", {"pixels": 2}),
        ("shifted -2 px", {"pixels": -2}), ("mirrored and shifted 2 px", {"mirror": True, "pixels": 2}))}
    rows = []
    for size, (mirror, translate) in tqdm([(s, f) for s in args.sizes for f in FITS], desc="fits", unit="fit"):
        started = time.perf_counter()
        student = fit_student(demos, size=size, variant="none", l1=0.0, ridge=args.ridge, form=config.form,
                              gain=gain, mirror=mirror, translate=translate)
        seconds = time.perf_counter() - started
        validation = evaluate_student(student, config, purpose="validation").score.summary()
        test = evaluate_student(student, config, purpose="test").score.summary()
        trajectories = size * (2 if mirror else 1) * (2 * translate + 1)
        rows.append(f"| {size} | {fitted_on(mirror, translate)} | {trajectories} | {seconds:.2f} | "
                    f"{validation['successes']}/{validation['rollouts']} | "
                    f"{test['successes']}/{test['rollouts']} | {test['error_median']:.4f} |")
        print(rows[-1], flush=True)
    lines = [f"Run {datetime.date.today().isoformat()}: the plain closed form (l1 0, ridge {args.ridge:g}) of the "
             "paper sweep's first demonstrations, alone, with their mirrors (frames flipped left to right, states "
             "and forces negated), with copies moved along the rail by each whole pixel up to ±2 (frames shifted, "
             "x moved by the camera's metres per pixel), and with both; the sweep's "
             f"{config.validation} validation and {config.test} test starts, scored as the sweep. Fit seconds on "
             "this machine: building the copies and the fit.", "",
             "| demonstrations | fitted on | trajectories | fit (s) | validation | test | test error median |",
             "|---|---|---|---|---|---|---|", *rows, "",
             f"Transformed frames against the render of the transformed true state, over {args.frames} demonstration "
             "frames each:", "",
             "| transform | grey levels per pixel, mean | pixels off by more than 2, per frame | largest |",
             "|---|---|---|---|",
             *[f"| {name} | {gap['mean']:.3f} | {gap['pixels_off']:.0f} of {gap['lit']:.0f} lit | {gap['max']} |"
               for name, gap in gaps.items()]]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
