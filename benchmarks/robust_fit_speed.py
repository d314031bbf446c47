"""The marginalised robust fit's cost against the plain closed form's, on the main job's demonstrations.

Each row fits the raw-pixel linear observer (ridge 1e-2, ``l1 = 0``) on the first ``size`` stabilisation
demonstrations, clean or under a disturbance model of :mod:`p2t_torch.robust`; the median of ``repeats``
wall-clock times, and its ratio to the plain fit's measured in the same run. Needs
``runs/main/data/train.npz`` (written by ``p2t sweep --preset main``; collected here when missing).

    python benchmarks/robust_fit_speed.py [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402
from p2t.envs.augment import Augmentation  # noqa: E402
from p2t.envs.image_ops import Occlusion  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import collect_training_data, load_training_data  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import LinearObserver  # noqa: E402
from p2t_torch.robust import DropoutModel, NoiseModel, OcclusionModel  # noqa: E402

SECTION = "## Robust (marginalised) fit against the plain fit (`benchmarks/robust_fit_speed.py`)"


def seconds(fit, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        fit()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def fit(data, disturbances=None, ridge: float = 1e-2) -> LinearObserver:
    states, inputs, images = data
    observer = LinearObserver(state_dim=4, obs_dim=images.shape[-1], input_dim=1).double()
    return observer.fit(states, inputs, images, ridge=ridge, disturbances=disturbances)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="one repeat (a smoke run)")
    args = parser.parse_args()
    torch.set_num_threads(2)
    path = ROOT / "runs" / "main" / "data" / "train.npz"
    config = ExperimentConfig.preset("main")
    demos = load_training_data(path, config) if path.is_file() else collect_training_data(config, path)
    height, width = config.env_config().observation_shape
    repeats = 1 if args.quick else 15
    models = [("noise σ=10", [NoiseModel(10.0)]), ("dropout 10%", [DropoutModel(0.1)]),
              ("occlusion 10%", [OcclusionModel(0.1, height, width)]),
              ("occlusion 10% + noise σ=10", [OcclusionModel(0.1, height, width), NoiseModel(10.0)])]
    rows = []
    for size in (20, len(demos)):
        part = demos.select(range(size))
        states, inputs = torch.from_numpy(part.estimates), torch.from_numpy(part.commanded)
        data = (states, inputs, torch.from_numpy(part.observation_codes()))
        kept = fit(data).fit_report.kept_pixels
        plain = seconds(lambda data=data: fit(data), repeats)
        rows.append((size, kept, "plain (clean)", plain, 1.0))
        for label, disturbances in models:
            taken = seconds(lambda data=data, d=disturbances: fit(data, d), repeats)
            rows.append((size, kept, label, taken, taken / plain))
        marginal = fit(data, [OcclusionModel(0.1, height, width)]).L.detach()
        for copies in (4, 16):  # sampled augmentation by envs.image_ops, fitted plainly: the Monte Carlo reference
            augmentation = Augmentation((Occlusion(0.1),), copies=copies, seed=0)
            started = time.perf_counter()
            frames = augmentation.images(part.images)
            augmented = (torch.from_numpy(augmentation.repeat(part.estimates)),
                         torch.from_numpy(augmentation.repeat(part.commanded)),
                         torch.from_numpy(frames.reshape(*frames.shape[:2], -1)))
            sampled = fit(augmented, ridge=1e-2 * copies).L.detach()
            taken = time.perf_counter() - started
            gap = float((sampled - marginal).norm() / marginal.norm())
            rows.append((size, kept, f"occlusion 10%, sampled: {copies} copies (‖ΔL‖/‖L‖ = {gap:.2f} from the "
                         "marginalised)", taken, taken / plain))
        for row in rows[-len(models) - 3:]:
            print(row, flush=True)
    quick = " --quick" if args.quick else ""
    lines = [f"`python benchmarks/robust_fit_speed.py{quick}` on 2 threads: the raw-pixel linear observer's closed "
             "form (ridge 1e-2) on the main job's stabilisation demonstrations (151 samples, "
             f"{height}x{width} frames), clean and under each marginalised disturbance model; median of {repeats} "
             "fits, ratio to the plain fit in the same run. The sampled rows (one run each, the augmentation's "
             "image drawing included) fit the plain closed form on that many `envs.image_ops` copies of every "
             "frame (ridge × copies); their distance to the marginalised fit's `L` is Monte Carlo error.", "",
             "| demonstrations | varying pixels | fit | seconds | × plain |", "|---|---|---|---|---|"]
    lines += [f"| {size} | {kept} | {label} | {taken:.3f} | {ratio:.2f} |"
              for size, kept, label, taken, ratio in rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
