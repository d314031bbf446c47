"""Which occluded test rollouts fail: success against how much of the cart-pole's region the patch covers.

The plain closed-form observer of ``--size`` demonstrations (the robustness experiment's ``paper`` preset
data, collected if missing) runs the ``paper`` preset's 100 test starts under ``envs.image_ops.Occlusion``
(one black rectangle per episode at a random place). Each episode's rectangle is read back from its
image pipeline, and the episodes are grouped by the share of the *swept* pixels it covers: those whose
intensity varies over the demonstrations (standard deviation above 2 grey levels), where a linear observer's
gains sit. A second table groups them by the share of the pole's own pixels (and the cart's) the rectangle
hides in the episode's first frame: the camera sees the cart-pole white on black and the rectangle is black,
so a hidden part of the pole looks exactly like no pole.

    python benchmarks/occlusion_overlap.py
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.envs.image_ops import Occlusion  # noqa: E402
from p2t.envs.pixel_cartpole import PixelCartPole  # noqa: E402
from p2t.experiments.balance.pipeline import (  # noqa: E402
    collect_training_data, evaluate_student, fit_student, load_training_data, starts_and_seeds, teacher_gain)
from p2t.experiments.robustness.run import RobustnessConfig  # noqa: E402
# isort: on

SECTION = "## Which occluded rollouts fail (`benchmarks/occlusion_overlap.py`)"
BINS = ((0.0, 0.0), (0.0, 0.05), (0.05, 0.15), (0.15, 1.0))
BODY_BINS = ((0.0, 0.0), (0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))
BODIES = {"cart": 3, "pole_1": 4}  # geom ids in dm-control's cartpole.xml (floor and rails come first)


def episode_patches(config, env, shape: tuple[int, int], margin: int = 0) -> list[np.ndarray]:
    """Per test start: the mask ``shape`` of that episode's occlusion rectangles, grown by ``margin`` pixels."""
    starts, seeds = starts_and_seeds(config, "test", config.test)
    patches = []
    for start, seed in zip(starts, seeds, strict=True):
        with PixelCartPole(env, seed=seed) as cart:  # the first episode of this seed, as the closed loop's
            cart.reset(start)
            boxes = cart.pipeline._episode[0]["boxes"]
        patch = np.zeros(shape, dtype=bool)
        for top, left, height, width in boxes:
            patch[max(0, top - margin):top + height + margin, max(0, left - margin):left + width + margin] = True
        patches.append(patch)
    return patches


def plain_paper_student(data: Path, size: int):
    """``(config, demos, env, fit options, student)``: the robustness experiment's ``paper`` data (collected if
    missing) and the plain closed form (ridge 1e-2) of its first ``size`` demonstrations."""
    config = RobustnessConfig.preset("paper").experiment_config()
    collect_training_data(config, data)
    demos = load_training_data(data, config)
    env = config.env_config()
    fit = dict(size=size, variant="none", l1=0.0, ridge=1e-2, form=config.form, gain=teacher_gain(env))
    return config, demos, env, fit, fit_student(demos, **fit)


def covered_shares(config, env, swept: np.ndarray) -> np.ndarray:
    """Per test start: the share of ``swept`` pixels under that episode's occlusion rectangle."""
    return np.array([(patch & swept).sum() / max(int(swept.sum()), 1)
                     for patch in episode_patches(config, env, swept.shape)])


def body_shares(config, env, patches: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Per test start: the share of the cart's and of the pole's pixels in the first frame that its patch hides.

    A body's pixels are those at least 20 grey levels brighter with it drawn than with it hidden (its geom made
    transparent), in the raw render (before blur), at the start state.
    """
    starts, _ = starts_and_seeds(config, "test", config.test)
    shares = {name: [] for name in BODIES}
    with PixelCartPole(env.replace(image_ops=()), seed=0) as cart:
        colours = cart.renderer.model.geom_rgba
        for start, patch in zip(starts, patches, strict=True):
            full = cart.reset(start).astype(np.int16)
            for name, geom in BODIES.items():
                kept = colours[geom].copy()
                colours[geom] = 0.0
                body = full - cart.reset(start) > 20
                colours[geom] = kept
                shares[name].append((body & patch).sum() / max(int(body.sum()), 1))
    return {name: np.array(values) for name, values in shares.items()}


def binned(success: np.ndarray, shares: np.ndarray, bins) -> list[str]:
    """``successes/episodes`` for each ``(low, high]`` bin of ``shares`` (``(0, 0)``: exactly none)."""
    cells = []
    for low, high in bins:
        inside = shares == 0 if high == 0 else (shares > low) & (shares <= high)
        cells.append(f"{int(success[inside].sum())}/{int(inside.sum())}")
    return cells


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=150)
    parser.add_argument("--data", type=Path, default=Path("runs/robustness-paper/data/train.npz"))
    args = parser.parse_args()
    config, demos, env, _, student = plain_paper_student(args.data, args.size)
    swept = demos.images[:args.size].astype(np.float32).std(axis=(0, 1)) > 2.0
    gain = np.abs(student.observer.L.detach().numpy()).reshape(4, *swept.shape)
    on_swept = gain[1][swept].sum() / gain[1].sum()
    rows, body_rows = [], []
    for area in (0.1, 0.2):
        occluded = env.replace(image_ops=(Occlusion(area), *env.image_ops))
        success = evaluate_student(student, config, purpose="test", env=occluded).score.success
        cells = binned(success, covered_shares(config, occluded, swept), BINS)
        rows.append(f"| {area:.0%} | {int(success.sum())}/{len(success)} | " + " | ".join(cells) + " |")
        print(rows[-1], flush=True)
        bodies = body_shares(config, env, episode_patches(config, occluded, tuple(env.observation_shape)))
        for name, shares in bodies.items():
            body_rows.append(f"| {area:.0%} | {name.split('_')[0]} | " + " | ".join(binned(success, shares, BODY_BINS))
                             + " |")
    lines = [f"Run {datetime.date.today().isoformat()}: the plain closed form (ridge 1e-2) of {args.size} "
             "demonstrations, "
             f"the paper preset's {config.test} test starts. {int(swept.sum()):,} of {swept.size:,} pixels are swept "
             f"(std > 2 grey levels over the demonstrations); they hold {on_swept:.0%} of `Σ|L|` in the θ row. Cells: "
             "successes / episodes whose rectangle covers that share of the swept pixels.", "",
             "| occlusion | success | none covered | (0, 5%] | (5%, 15%] | > 15% |", "|---|---|---|---|---|---|",
             *rows, "",
             "By the share of the body's own pixels hidden in the first frame (successes / episodes):", "",
             "| occlusion | body | none hidden | (0, 25%] | (25, 50%] | (50, 75%] | > 75% |",
             "|---|---|---|---|---|---|---|", *body_rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
