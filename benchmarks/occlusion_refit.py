"""Would knowing the occluder be enough? The plain closed form refitted without the pixels each episode's patch covers.

The plain closed-form observer of ``--size`` demonstrations (the robustness experiment's ``paper`` preset
data) runs the ``paper`` preset's test starts under one black rectangle covering ``--area`` of the image.
For every episode it loses, the rectangle is read back from its image pipeline (an oracle: no detector
can know more), grown by ``--margin`` pixels for the camera's blur, and the same closed form is refitted
with those pixels held constant in every demonstration (so its gains there are 0). The episode is then
rerun with that observer. Its successes bound from above what an occlusion-aware linear read-out (detect
the patch, re-solve the gain on the visible pixels) can rescue.

A second oracle keeps the observer and fills the hidden pixels instead: every frame, the pixels under the
(grown) rectangle are replaced by a clean render of the cart-pole at the observer's one-step prediction of
the position, ``(x̂, θ̂) + dt (x̂', θ̂')``, which is what a Kalman filter does with a missing measurement (zero
innovation) given a perfect image model. All test starts are rerun this way.

A third line asks whether the cart's motion alone carries the pole's angle, as it does in the linearised
model (the cart's position alone makes it observable): the paper's LQG teacher on the clean plant from the
same test starts, its pole encoder's variance raised to 1e8 so that its Kalman filter reads only the cart's.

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
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from benchmarks.occlusion_overlap import episode_patches, plain_paper_student  # noqa: E402
from p2t.envs.closed_loop import run_closed_loop, run_closed_loops  # noqa: E402
from p2t.envs.image_ops import Occlusion  # noqa: E402
from p2t.envs.pixel_cartpole import PixelCartPole  # noqa: E402
from p2t.envs.rendering import to_float  # noqa: E402
from p2t.envs.teachers import lqg_teacher  # noqa: E402
from p2t.experiments.balance.pipeline import evaluate_student, fit_student, starts_and_seeds  # noqa: E402
# isort: on

SECTION = "## Refitting without the occluded pixels (`benchmarks/occlusion_refit.py`)"


class PredictedFill:
    """A policy that fills ``masks (B, p)`` of each image from a render at the inner policy's predicted position."""

    def __init__(self, inner, masks: np.ndarray, clean_env, dt: float):
        self.inner, self.masks, self.dt = inner, torch.from_numpy(masks), dt
        self.cart = PixelCartPole(clean_env, seed=0)

    @property
    def estimate(self) -> torch.Tensor:
        return self.inner.estimate

    def reset(self, initial_estimate: torch.Tensor) -> torch.Tensor:
        return self.inner.reset(initial_estimate)

    def step(self, image: torch.Tensor) -> torch.Tensor:
        estimate = self.inner.estimate.detach().double().numpy()
        position = estimate[:, :2] + self.dt * estimate[:, 2:]
        renders = np.stack([self.cart.reset(np.array([x, theta, 0.0, 0.0])) for x, theta in position])
        predicted = torch.from_numpy(to_float(renders).reshape(len(renders), -1)).to(image.dtype)
        image = torch.where(self.masks, predicted, image)
        return self.inner.step(image)

    def close(self) -> None:
        self.cart.close()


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
    fill = PredictedFill(plain.policy(), np.stack([patch.reshape(-1) for patch in patches]), env, env.dt)
    try:
        filled = run_closed_loop(fill, starts, seeds, config=occluded, horizon=config.test_horizon,
                                 observe="pixels", progress=True).score.success
    finally:
        fill.close()
    cart_only = run_closed_loops(lqg_teacher(dt=env.dt, measurement_cov=(2.0, 1e8)), starts, seeds, config=env,
                                 horizon=config.test_horizon, observe="encoders", workers=config.workers).score.success
    total = len(success)
    lines = [f"Run {datetime.date.today().isoformat()}: the plain closed form (ridge 1e-2) of {args.size} "
             f"demonstrations on the paper preset's {total} test starts, under one black rectangle of {args.area:.0%} "
             f"of the image. Oracle refit: each lost episode's rectangle, grown by {args.margin} px, held constant "
             f"in the demonstrations; the closed form refitted ({np.median(seconds) if seconds else 0:.1f} s median) "
             "and the episode rerun.", "",
             "| occlusion | plain | lost | rescued by the oracle refit | at most |", "|---|---|---|---|---|",
             f"| {args.area:.0%} | {int(success.sum())}/{total} | {len(failures)} | {rescued}/{len(failures)} | "
             f"{int(success.sum()) + rescued}/{total} |", "",
             "Filling the hidden pixels from a clean render at the observer's predicted position (same rectangles):",
             "", "| occlusion | plain | filled | rescued | lost |", "|---|---|---|---|---|",
             f"| {args.area:.0%} | {int(success.sum())}/{total} | {int(filled.sum())}/{total} | "
             f"{int((filled & ~success).sum())} | {int((success & ~filled).sum())} |", "",
             f"The LQG teacher reading only the cart's encoder (no occlusion): {int(cart_only.sum())}/{total}."]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
