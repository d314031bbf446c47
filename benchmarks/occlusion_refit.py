"""Would knowing the occluder be enough? The plain closed form refitted without the pixels each episode's patch covers.

The plain closed-form observer of ``--size`` demonstrations (the robustness experiment's ``paper`` preset
data) runs the ``paper`` preset's test starts under one black rectangle covering ``--area`` of the image.
For every episode it loses, the rectangle is read back from its image pipeline (an oracle: no detector
can know more), grown by ``--margin`` pixels for the camera's blur, and the same closed form is refitted
with those pixels held constant in every demonstration (so its gains there are 0). The episode is then
rerun with that observer. Its successes bound from above what an occlusion-aware linear read-out (detect
the patch, re-solve the gain on the visible pixels) can rescue.

    python benchmarks/occlusion_refit.py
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
from benchmarks.occlusion_overlap import episode_patches, plain_paper_student  # noqa: E402
from envs.closed_loop import run_closed_loops  # noqa: E402
from envs.image_ops import Occlusion  # noqa: E402
from train.pipeline import evaluate_student, fit_student, starts_and_seeds  # noqa: E402
# isort: on

SECTION = "## Refitting without the occluded pixels (`benchmarks/occlusion_refit.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=150)
    parser.add_argument("--area", type=float, default=0.1)
    parser.add_argument("--margin", type=int, default=6, help="pixels the patch is grown by (the blur's reach)")
    parser.add_argument("--data", type=Path, default=Path("runs/robustness-paper/data/train.npz"))
    args = parser.parse_args()
    config, demos, env, fit, plain = plain_paper_student(args.data, args.size)
    occluded = env.replace(image_ops=(Occlusion(args.area), *env.image_ops))
    success = evaluate_student(plain, config, purpose="test", env=occluded).score.success
    patches = episode_patches(config, occluded, tuple(env.observation_shape), margin=args.margin)
    starts, seeds = starts_and_seeds(config, "test", config.test)
    failures = np.flatnonzero(~success)
    rescued, seconds = 0, []
    for index in tqdm(failures, desc="oracle refits", unit="episode"):
        masked = demos.select(range(args.size))
        masked.images = masked.images.copy()
        masked.images[:, :, patches[index]] = 0  # constant: screened out of the fit
        started = time.perf_counter()
        refit = fit_student(masked, **fit)
        seconds.append(time.perf_counter() - started)
        loop = run_closed_loops(refit.policy(), starts[index:index + 1], seeds[index:index + 1], config=occluded,
                                horizon=config.test_horizon, observe="pixels", workers=1)
        rescued += bool(loop.score.success[0])
    total = len(success)
    lines = [f"Run {datetime.date.today().isoformat()}: the plain closed form (ridge 1e-2) of {args.size} "
             f"demonstrations on the paper preset's {total} test starts, under one black rectangle of {args.area:.0%} "
             f"of the image. Oracle refit: each lost episode's rectangle, grown by {args.margin} px, held constant "
             f"in the demonstrations; the closed form refitted ({np.median(seconds) if seconds else 0:.1f} s median) "
             "and the episode rerun.", "",
             "| occlusion | plain | lost | rescued by the oracle refit | at most |", "|---|---|---|---|---|",
             f"| {args.area:.0%} | {int(success.sum())}/{total} | {len(failures)} | {rescued}/{len(failures)} | "
             f"{int(success.sum()) + rescued}/{total} |"]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
