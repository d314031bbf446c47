"""Gradient training (Lightning) against the closed form on the main job's 40 stabilisation demonstrations.

For each student: training wall-clock, epochs, throughput (transitions per second), its one-step objective
relative to the closed form's (ridge 1e-2, the sweep's), and closed-loop success on the sweep's 100 test
starts of the ``paper`` preset (scored as the sweep). Needs ``runs/main/data/train.npz`` (written by
``p2t sweep --preset main``; collected here when missing). Every student trains in this process, one
after the other, on 2 threads; the closed loops use 2 worker processes.

    python benchmarks/gradient_training.py [--quick]
    python benchmarks/gradient_training.py --l1   # L1 and the ball: proximal Gauss-Newton against ADMM
"""

from __future__ import annotations

import argparse
import logging
import math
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
from p2t_torch.linalg import spectral_norm  # noqa: E402

SECTION = "## Gradient training against the closed form (`benchmarks/gradient_training.py`)"
L1_SECTION = "## Gradient descent with L1 and the ball against ADMM (`benchmarks/gradient_training.py --l1`)"
RIDGE = 1e-2
L1 = 1e-4  # the sparsest candidate within 5% of the best on the main sweep's validation
MAX_NORM = 1.0  # the paper's ||A - B K||_2 <= 1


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
    options.setdefault("ridge", RIDGE)
    module = ObserverTraining(observer, rollout=window > 1, **options)
    data = DemonstrationsDataModule(demonstrations=demos, validation=0, batch_size=batch_size, window=window)
    trainer = pl.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                         enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0)
    started = time.perf_counter()
    trainer.fit(module, data)
    return module, time.perf_counter() - started, data.num_train_samples


def l1_rows(demos, env, test: int, scale: float) -> list[str]:
    """ADMM (``tol`` 1e-3, the default, and 1e-6) against the proximal Gauss-Newton step, with L1 and with L1 + ball."""
    states = torch.from_numpy(demos.estimates)
    inputs = torch.from_numpy(demos.commanded)
    images = torch.from_numpy(demos.observation_codes())
    pixels = images.shape[-1]
    gain = teacher_gain(env).double()
    rows = []
    for label, options in (("L1", dict(l1=L1, ridge=RIDGE)),
                           (f"L1 + ‖A - BK‖₂ ≤ {MAX_NORM:g}", dict(l1=L1, ridge=RIDGE, max_norm=MAX_NORM, gain=gain))):
        reference = None
        for tol in (1e-6, 1e-3):  # the tight one: the reference optimum (its closed loop: the default one's)
            observer = LinearObserver(state_dim=4, obs_dim=pixels, input_dim=1).double()
            started = time.perf_counter()
            observer.fit(states, inputs, images, **options, solver="admm", tol=tol, max_iter=20_000)
            seconds = time.perf_counter() - started
            report = observer.fit_report
            reference = report.objective if reference is None else min(reference, report.objective)
            successes, median = closed_loop_success(observer, env, test) if tol == 1e-3 else ("–", math.nan)
            certified = report.gap / report.objective
            rows.append([f"{label}: ADMM, tol {tol:g} ({report.iterations} steps, gap {certified:.1e})",
                         "–", f"{seconds:.1f}", report.objective, successes, median,
                         f"{float(spectral_norm(observer.internal_dynamics(gain))):.3f}",
                         f"{int((observer.L != 0).sum()):,}"])
            print(rows[-1], flush=True)
        runs = [(512, 30, 0.6, True), (2048, 3, 0.0, True)] if "max_norm" not in options else [(2048, 3, 0.0, True)]
        for rank, epochs, momentum, loop in runs:
            epochs = max(1, round(epochs * scale)) if rank == 512 else epochs
            module, seconds, _ = train(LinearObserver(state_dim=4, obs_dim=pixels, input_dim=1).double(), demos,
                                       epochs=epochs, optimizer="gauss-newton", rank=rank, lr=1.0, momentum=momentum,
                                       batch_size=None, **options)
            reached = full_objective(module, states, inputs, images)
            successes, median = closed_loop_success(module.observer, env, test) if loop else ("–", math.nan)
            inner = module.optimizers(use_pl_optimizer=False).prox_state.iterations
            live = len(module.live) if module.live is not None else pixels + 6
            rows.append([f"{label}: proximal Gauss-Newton (full batch, rank {rank} of {live:,} live columns, lr 1, "
                         f"momentum {momentum:g}); its sketch {module.sketch_seconds:.1f} s, inner steps "
                         f"{inner[0]} then {sum(inner[1:]) / max(len(inner) - 1, 1):.0f} a step",
                         str(epochs), f"{seconds:.1f}", reached, successes, median,
                         f"{float(spectral_norm(module.observer.internal_dynamics(gain))):.3f}",
                         f"{int((module.observer.L != 0).sum()):,}"])
            print(rows[-1], flush=True)
        for row in rows[-(2 + len(runs)):]:
            row.insert(4, f"{(row[3] - reference) / reference:.1e}")
            row[3] = f"{row[3]:.6g}"
    cells = [[*(str(cell) for cell in row[:5]), str(row[5]) if row[5] == "–" else f"{row[5]}/{test}",
              "–" if math.isnan(row[6]) else f"{row[6]:.3f}", row[7], row[8]] for row in rows]
    return ["| " + " | ".join(row) + " |" for row in cells]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="few epochs and 10 test starts (a smoke run)")
    parser.add_argument("--l1", action="store_true", help="only the L1 and ball rows (their own section)")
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
    if args.l1:
        rows = l1_rows(demos, env, test, scale)
        lines = [f"`python benchmarks/gradient_training.py --l1{' --quick' if args.quick else ''}` on 2 threads: the "
                 f"main job's {len(demos)} stabilisation demonstrations (unfolded form, ridge {RIDGE:g} and L1 {L1:g} "
                 f"on `L`; the ball `‖A - B K‖₂ ≤ {MAX_NORM:g}` with the teacher's `K`), every student from zero "
                 "parameters "
                 "on all of them. *gap*: the objective relative to the best ADMM optimum of its problem (tol 1e-6). "
                 "Success on "
                 f"the `paper` preset's {test} test starts, scored as the sweep.", "",
                 "| fit | epochs | seconds | objective | gap | success | error median | ‖A - BK‖₂ | non-zero gains |",
                 "|---|---|---|---|---|---|---|---|---|", *rows]
        publish(L1_SECTION, lines)
        return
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
