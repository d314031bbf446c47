"""The Koopman observer by gradient descent against its closed form, on the swing-up's 20 demonstrations.

The ``paper`` swing-up preset's reference, demonstrations and 100 test rollouts (exactly hanging), the authors'
48-dim lifting and their L1 (2e-3 on ``L``, 1e-3 on ``A, B, C, d``, no ridge): the closed form (ADMM, the
default tolerance and a tight one) against the proximal Gauss-Newton step (Lightning, full batch, from zero
parameters), each fitted on the same state rows and scored by the swing-up. Needs (or makes)
``runs/swingup-paper/reference.npz`` and ``data/train.npz``.

    python benchmarks/koopman_gradient.py [--epochs 30] [--rank 2048] [--momentum 0.6]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import pytorch_lightning as pl  # noqa: E402
import torch  # noqa: E402
from p2t.experiments.balance.pipeline import FORCE_LIMIT  # noqa: E402
from p2t.experiments.swingup.config import SWING_UP_RANGES, SwingUpConfig  # noqa: E402
from p2t.experiments.swingup.evaluation import evaluate, tracking_policy  # noqa: E402
from p2t.experiments.swingup.run import collect_demonstrations, load_or_plan_reference  # noqa: E402
from p2t.train.datamodule import DemonstrationsDataModule  # noqa: E402
from p2t.train.training import ObserverTraining, full_objective  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import KoopmanObserver  # noqa: E402
from p2t_torch.lifting import authors_lifting  # noqa: E402

SECTION = "## The Koopman observer by gradient descent on the swing-up (`benchmarks/koopman_gradient.py`)"
AUTHORS_L1 = dict(l1=2e-3, l1_dynamics=1e-3)


def observer(obs_dim: int) -> KoopmanObserver:
    return KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1).double()


def swing_up_success(fitted, config, reference) -> tuple[int, int]:
    loop = evaluate(tracking_policy(fitted, reference, FORCE_LIMIT), config, reference, observe="pixels")
    summary = loop.score.summary()
    return int(summary["successes"]), int(summary["reached_upright"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--epochs", type=int, nargs="+", default=[30])
    parser.add_argument("--rank", type=int, default=2048)
    parser.add_argument("--momentum", type=float, default=0.6)
    parser.add_argument("--inner-max-iter", type=int, default=500, help="the proximal subproblem's step cap")
    parser.add_argument("--inner-tol", type=float, default=1e-6)
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "swingup-paper")
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    logging.getLogger("pytorch_lightning").setLevel(logging.WARNING)
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    config = SwingUpConfig.preset("paper")
    reference = load_or_plan_reference(config, args.out)
    demos = collect_demonstrations(config, reference, args.out).select(range(config.size))
    states = torch.from_numpy(demos.estimates)
    inputs = torch.from_numpy(demos.commanded)
    images = torch.from_numpy(demos.observation_codes())
    rows, best = [], None
    for tol in (1e-4, 1e-3):  # the tighter fit: the reference optimum (its closed loop: the default one's)
        fitted = observer(images.shape[-1])
        started = time.perf_counter()
        fitted.fit(states, inputs, images, **AUTHORS_L1, tol=tol, max_iter=4000)
        seconds = time.perf_counter() - started
        report = fitted.fit_report
        best = report.objective if best is None else min(best, report.objective)
        successes, upright = swing_up_success(fitted, config, reference) if tol == 1e-3 else ("–", "–")
        print(f"ADMM tol {tol:g}: {seconds:.1f} s", flush=True)
        rows.append([f"closed form: ADMM ({report.path}), tol {tol:g}, {report.iterations} steps", "–", seconds,
                     report.objective, successes, upright, fitted])
        print(rows[-1][:6], flush=True)
    for epochs in args.epochs:
        module = ObserverTraining(observer(images.shape[-1]), **AUTHORS_L1, optimizer="gauss-newton",
                                  rank=args.rank, lr=1.0, momentum=args.momentum,
                                  inner_max_iter=args.inner_max_iter, inner_tol=args.inner_tol)
        data = DemonstrationsDataModule(demonstrations=demos, validation=0, batch_size=None)
        trainer = pl.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                             enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0)
        started = time.perf_counter()
        trainer.fit(module, data)
        seconds = time.perf_counter() - started
        reached = full_objective(module, states, inputs, images)
        successes, upright = swing_up_success(module.observer, config, reference)
        inner = module.optimizers(use_pl_optimizer=False).prox_state.iterations
        live = "all" if module.live is None else f"{len(module.live):,}"
        rows.append([f"proximal Gauss-Newton (full batch, rank {args.rank} of {live} live columns, lr 1, momentum "
                     f"{args.momentum:g}, inner cap {args.inner_max_iter}); its sketch {module.sketch_seconds:.1f} s, "
                     f"inner steps {inner[0]} then "
                     f"{sum(inner[1:]) / max(len(inner) - 1, 1):.0f} a step", str(epochs),
                     seconds, reached, successes, upright, module.observer])
        print(rows[-1][:6], flush=True)
    lines = [f"`python benchmarks/koopman_gradient.py` on 2 threads: the `paper` swing-up preset's first {len(demos)} "
             f"demonstrations ({states.shape[1]} samples each, {len(demos) * (states.shape[1] - 1)} transitions, "
             f"{images.shape[-1]:,} pixels), the authors' lifting and L1 (2e-3 on `L`, 1e-3 on `A, B, C, d`, no "
             f"ridge), the state rows ({sum(p.numel() for p in rows[0][6].parameters()):,} parameters). *gap*: the "
             "objective relative to the best of the rows (ADMM at tol 1e-4 certifies its own gap below 1e-4 of its "
             f"value); success on the preset's {config.test} test rollouts from "
             "exactly hanging (the teacher: 100/100).", "",
             "| fit | epochs | seconds | objective | gap | success | reached upright | non-zero gains (L) | "
             "non-zero dynamics |", "|---|---|---|---|---|---|---|---|---|",
             *[f"| {label} | {epochs} | {seconds:.1f} | {value:.6g} | {(value - best) / best:.1e} | "
               f"{successes if successes == '–' else f'{successes}/{config.test}'} | {upright} | "
               f"{int((fitted.L != 0).sum()):,} | "
               f"{int(sum((block != 0).sum() for block in fitted.dynamics_gains())):,} |"
               for label, epochs, seconds, value, successes, upright, fitted in rows]]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
