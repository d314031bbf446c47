"""Mirrored demonstrations at small data: does the cart-pole's reflection symmetry double what a demonstration teaches?

The paper sweep's plain closed form (``l1 = 0``, ridge 1e-2) of the first ``--sizes`` demonstrations of its data
(``runs/paper/data/train.npz``, collected if missing), against the same fit on those demonstrations and their
mirrors (:meth:`envs.demonstrations.Demonstrations.mirrored`: frames flipped left to right, states and forces
negated), scored on the sweep's 20 validation and 100 test starts. Beside it, how far a mirrored frame is from a
true render of the mirrored state (the renderer's anti-aliasing is not exactly symmetric), over frames of the
demonstrations themselves.

    python benchmarks/mirror_small_data.py
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import envs  # noqa: E402,F401  (before dm_control: see envs/__init__.py)
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from envs.demonstrations import Demonstrations  # noqa: E402
from envs.pixel_cartpole import PixelCartPole  # noqa: E402
from train.config import ExperimentConfig  # noqa: E402
from train.pipeline import (  # noqa: E402
    collect_training_data, evaluate_student, fit_student, load_training_data, teacher_gain)
# isort: on

SECTION = "## Mirrored demonstrations at small data (`benchmarks/mirror_small_data.py`)"


def mirror_render_gap(demos: Demonstrations, env, frames: int, seed: int = 0) -> dict:
    """Grey-level differences between a mirrored frame and the render of the mirrored true state, over
    ``frames`` frames drawn from ``demos``: mean per pixel, the largest, and pixels off by more than 2 per frame."""
    rng = np.random.default_rng(seed)
    picks = [(int(b), int(k)) for b, k in zip(rng.integers(0, len(demos), frames),
                                              rng.integers(0, demos.images.shape[1], frames), strict=True)]
    gaps = []
    with PixelCartPole(env, seed=0) as cart:
        for b, k in picks:
            rendered = cart.reset(-demos.true_states[b, k]).astype(np.int16)
            gaps.append(np.abs(rendered - demos.images[b, k, :, ::-1].astype(np.int16)))
    gaps = np.stack(gaps)
    return {"mean": float(gaps.mean()), "max": int(gaps.max()), "pixels_off": float((gaps > 2).sum((1, 2)).mean()),
            "lit": float((demos.images[[b for b, _ in picks], [k for _, k in picks]] > 2).sum((1, 2)).mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--ridge", type=float, default=1e-2)
    parser.add_argument("--frames", type=int, default=200, help="frames to measure the mirror's render gap on")
    parser.add_argument("--data", type=Path, default=Path("runs/paper/data/train.npz"))
    args = parser.parse_args()
    config = ExperimentConfig.preset("paper")
    collect_training_data(config, args.data)
    demos = load_training_data(args.data, config)
    env = config.env_config()
    gain = teacher_gain(env)
    gap = mirror_render_gap(demos.select(range(max(args.sizes))), env, args.frames)
    rows = []
    for size, mirror in tqdm([(s, m) for s in args.sizes for m in (False, True)], desc="fits", unit="fit"):
        started = time.perf_counter()
        student = fit_student(demos, size=size, variant="none", l1=0.0, ridge=args.ridge, form=config.form,
                              gain=gain, mirror=mirror)
        seconds = time.perf_counter() - started
        validation = evaluate_student(student, config, purpose="validation").score.summary()
        test = evaluate_student(student, config, purpose="test").score.summary()
        fitted_on = "demonstrations + mirrors" if mirror else "demonstrations"
        rows.append(f"| {size} | {fitted_on} | {size * (2 if mirror else 1)} | {seconds:.2f} | "
                    f"{validation['successes']}/{validation['rollouts']} | "
                    f"{test['successes']}/{test['rollouts']} | {test['error_median']:.4f} |")
        print(rows[-1], flush=True)
    lines = [f"Run {datetime.date.today().isoformat()}: the plain closed form (l1 0, ridge {args.ridge:g}) of the "
             "paper sweep's first demonstrations, alone and with their mirrors (frames flipped left to right, states "
             f"and forces negated); the sweep's {config.validation} validation and {config.test} test starts, scored "
             "as the sweep. Fit seconds on this machine, beside other work: not a timing.", "",
             "| demonstrations | fitted on | trajectories | fit (s) | validation | test | test error median |",
             "|---|---|---|---|---|---|---|", *rows, "",
             f"A mirrored frame against the render of the mirrored true state, over {args.frames} demonstration "
             f"frames: {gap['mean']:.3f} grey levels per pixel on average, {gap['pixels_off']:.0f} pixels off by "
             f"more than 2 per frame (of {gap['lit']:.0f} lit), the largest {gap['max']}."]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
