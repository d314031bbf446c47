"""Gradient training (Lightning) against the closed form on the main job's 40 stabilisation demonstrations.

For each student: training wall-clock, epochs, throughput (transitions per second), its one-step objective
relative to the closed form's (ridge 1e-2, the sweep's), and closed-loop success on the sweep's 100 test
starts of the ``paper`` preset (scored as the sweep). Needs ``runs/main/data/train.npz`` (written by
``p2t sweep --preset main``; collected here when missing). Every student trains in this process, one
after the other, on 2 threads; the closed loops use 2 worker processes.

    python benchmarks/gradient_training.py [--quick]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import pytorch_lightning as pl  # noqa: E402
import torch  # noqa: E402
from p2t.envs.closed_loop import run_closed_loops  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import (  # noqa: E402
    FORCE_LIMIT,
    collect_training_data,
    load_training_data,
    starts_and_seeds,
    teacher_gain,
)
from p2t.models import EncodedObserver, PreprocessEncoder, SmallCNN  # noqa: E402
from p2t.train.datamodule import DemonstrationsDataModule  # noqa: E402
from p2t.train.training import ObserverTraining, full_objective  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import LinearObserver, OutputFeedbackPolicy  # noqa: E402

SECTION = "## Gradient training against the closed form (`benchmarks/gradient_training.py`)"
RIDGE = 1e-2


def closed_loop_success(observer, env, test: int) -> tuple[int, float]:
    config = ExperimentConfig.preset("paper")
    starts, seeds = starts_and_seeds(config, "test", test)
    policy = OutputFeedbackPolicy(observer, teacher_gain(env).to(observer.parameter_like()), limit=FORCE_LIMIT)
    loops = run_closed_loops(policy, starts, seeds, config=env, horizon=config.test_horizon, observe="pixels",
                             workers=2)
    summary = loops.score.summary()
    return int(summary["successes"]), float(summary["error_median"])


def train(observer, demos, *, epochs, **options):
    """Train on every trajectory (no split: the closed form's data); returns the module and the seconds."""
    batch_size = options.pop("batch_size")
    window = options.pop("window", 1)
    module = ObserverTraining(observer, ridge=RIDGE, rollout=window > 1, **options)
    data = DemonstrationsDataModule(demonstrations=demos, validation=0, batch_size=batch_size, window=window)
    trainer = pl.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                         enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0)
    started = time.perf_counter()
    trainer.fit(module, data)
    return module, time.perf_counter() - started, data.num_train_samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="few epochs and 10 test starts (a smoke run)")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    logging.getLogger("pytorch_lightning").setLevel(logging.WARNING)
    torch.set_num_threads(2)
    path = ROOT / "runs" / "main" / "data" / "train.npz"
    config = ExperimentConfig.preset("main")
    demos = load_training_data(path, config) if path.is_file() else collect_training_data(config, path)
    env = config.env_config()
    test = 10 if args.quick else 100
    scale = 0.1 if args.quick else 1.0
    states = torch.from_numpy(demos.estimates)
    inputs = torch.from_numpy(demos.commanded)
    images = torch.from_numpy(demos.observation_codes())
    pixels = images.shape[-1]
    rows = []

    started = time.perf_counter()
    closed = LinearObserver(state_dim=4, obs_dim=pixels, input_dim=1).double().fit(states, inputs, images, ridge=RIDGE)
    closed_seconds = time.perf_counter() - started
    best = closed.fit_report.objective
    successes, median = closed_loop_success(closed, env, test)
    rows.append(("linear, closed form (lstsq)", "–", f"{closed_seconds:.2f}", "–", "0", successes, median, "–"))
    print(rows[-1], flush=True)

    runs = [
        ("linear, Adam (batch 256, lr 3e-3, ×0.95/epoch)", dict(optimizer="adam", lr=3e-3, lr_decay=0.95,
                                                                batch_size=256), 60),
        ("linear, SGD momentum 0.9 (batch 256, lr 1e-2)", dict(optimizer="sgd", lr=1e-2, momentum=0.9,
                                                               batch_size=256), 60),
        ("linear, L-BFGS (full batch, 20 iterations/epoch)", dict(optimizer="lbfgs", lr=1.0, batch_size=None), 10),
        ("linear, sketched Gauss-Newton (full batch, rank 512, lr 1, momentum 0.4)",
         dict(optimizer="gauss-newton", rank=512, lr=1.0, momentum=0.4, batch_size=None), 30),
    ]
    for label, options, epochs in runs:
        epochs = max(1, round(epochs * scale))
        module, seconds, transitions = train(LinearObserver(state_dim=4, obs_dim=pixels, input_dim=1).double(),
                                             demos, epochs=epochs, **options)
        reached = full_objective(module, states, inputs, images)
        successes, median = closed_loop_success(module.observer, env, test)
        if module.sketch_seconds is not None:
            label += f"; its sketch {module.sketch_seconds:.1f} s of the time"
        rows.append((label, str(epochs), f"{seconds:.1f}", f"{transitions * epochs / seconds:,.0f}",
                     f"{(reached - best) / best:.2e}", successes, median, f"{reached:.4g}"))
        print(rows[-1], flush=True)

    for threshold, label in ((True, "blur 5, ÷5, Otsu"), (False, "÷5 average, no threshold")):
        preprocess = PreprocessEncoder(height=env.height, width=env.width, blur_kernel=5 if threshold else 0,
                                       downsample=5, threshold=threshold)
        encoded = EncodedObserver(preprocess, LinearObserver(state_dim=4, obs_dim=preprocess.output_dim, input_dim=1))
        started = time.perf_counter()
        encoded.double().fit(states, inputs, images, ridge=RIDGE)
        seconds = time.perf_counter() - started
        successes, median = closed_loop_success(encoded, env, test)
        rows.append((f"preprocessing encoder ({label}) + linear, closed form on its {preprocess.output_dim} features",
                     "–", f"{seconds:.2f}", "–", "–", successes, median, "–"))
        print(rows[-1], flush=True)

    epochs = max(1, round(20 * scale))
    torch.manual_seed(0)
    cnn = EncodedObserver(SmallCNN(height=env.height, width=env.width, features=32),
                          LinearObserver(state_dim=4, obs_dim=32, input_dim=1))
    module, seconds, transitions = train(cnn, demos, epochs=epochs, optimizer="adam", lr=1e-3, batch_size=128)
    successes, median = closed_loop_success(module.observer, env, test)
    rows.append(("small CNN + linear, end to end (Adam, batch 128, lr 1e-3)", str(epochs), f"{seconds:.1f}",
                 f"{transitions * epochs / seconds:,.0f}", "–", successes, median, "–"))
    print(rows[-1], flush=True)

    lines = [f"`python benchmarks/gradient_training.py{' --quick' if args.quick else ''}` on 2 threads: the main "
             f"job's {len(demos)} stabilisation demonstrations ({demos.estimates.shape[1]} samples, 125x160 frames, "
             f"{len(demos) * (demos.estimates.shape[1] - 1)} transitions), every student trained on all of them "
             "from zero parameters (the CNN from its random initialisation), ridge 1e-2 on `L`. *gap*: the one-step "
             "objective (the closed form's plain sum) relative to the closed form's; success on the `paper` "
             f"preset's {test} test starts, scored as the sweep.", "",
             "| student | epochs | train (s) | transitions/s | objective gap | success | error median | objective |",
             "|---|---|---|---|---|---|---|---|",
             *[f"| {label} | {epochs} | {seconds} | {rate} | {gap} | {successes}/{test} | {median:.3f} | {objective} |"
               for label, epochs, seconds, rate, gap, successes, median, objective in rows]]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
