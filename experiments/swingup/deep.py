"""The swing-up's deep student: a keypoint CNN trained through the Koopman observer's closed-form head.

The fair comparison's strongest deep row in the balance task is a spatial-softmax CNN (Levine et al. 2016)
trained *through* a closed-form observer head (:mod:`p2t.train.closed_form_head`). On the swing-up the head is
the student's own model, the bilinear Koopman observer on the authors' lifting, reading the CNN's keypoints
instead of the pixels::

    f = CNN(y),   x̂_{k+1} = A φ(x̂_k) + B u_k + Σ_i u_k^i C_i φ(x̂_k) + L f_{k+1} + d

so the row differs from ``koopman-authors`` in the encoder alone. Training follows the comparison's protocol
(:mod:`p2t.experiments.compare`): the demonstrations less a held-out fifth, AdamW with cosine decay for
``deep_steps`` steps at each of ``deep_lrs``, the head solved on every batch, the step and rate of the lowest
held-out one-step state error kept; the head is then refitted in float64 on every demonstration's features.
The CNN starts from a random initialisation seeded by the experiment's seed.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from p2t.envs.demonstrations import Demonstrations
from p2t.experiments.swingup.config import DEEP_STUDENTS, SWING_UP_RANGES, SwingUpConfig

from p2t_torch import KoopmanObserver
from p2t_torch.diagnostics import one_step_errors
from p2t_torch.lifting import authors_lifting

# The comparison's keypoint CNN and protocol (experiments/compare/config.py), with batches large enough for the
# head's per-batch solve: the Koopman head has 98 free dynamics columns beside the 32 keypoint features.
KEYPOINTS, DOWNSAMPLE, HEAD_RIDGE, WEIGHT_DECAY, CHECK_EVERY, HELD_OUT = 16, 2, 1e-4, 1e-4, 50, 0.2


def held_out_split(size: int) -> tuple[list[int], list[int]]:
    """``(held-in, held-out)`` demonstrations: a fifth held out (at least one), by a permutation seeded by ``size``."""
    held = max(1, round(HELD_OUT * size))
    order = np.random.default_rng(1000 + size).permutation(size)
    return sorted(order[held:].tolist()), sorted(order[:held].tolist())


def _arrays(data: Demonstrations) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return (torch.from_numpy(data.estimates), torch.from_numpy(data.commanded),
            torch.from_numpy(data.observation_codes()))


def _refit_head(model, data: Demonstrations, config: SwingUpConfig):
    """The head fitted on ``data``'s features (the encoder as it is), in the model's dtype; returns ``model``."""
    states, inputs, images = _arrays(data)
    model.fit(states, inputs, images, ridge=HEAD_RIDGE, ridge_dynamics=config.ridge_dynamics)
    return model


def keypoints_koopman(data: Demonstrations, config: SwingUpConfig, progress: bool = False):
    """Train the ``keypoints-koopman`` student on ``data``; returns the observer (float64, head refitted on every
    demonstration) and its facts: the chosen rate and step, the held-out error at each rate, training seconds."""
    import pytorch_lightning as pl
    from p2t.experiments.compare.workers import quiet_lightning
    from p2t.models import EncodedObserver, KeypointCNN
    from p2t.train.callbacks import BestStepOnHeldOut
    from p2t.train.closed_form_head import ClosedFormHeadTraining
    from p2t.train.datamodule import DemonstrationsDataModule

    quiet_lightning()
    held_in, held_out = held_out_split(len(data))
    train, held = data.select(held_in), data.select(held_out)
    height, width = data.images.shape[2:]

    def error(model) -> dict:  # teacher-forced one-step error on the held-out demonstrations, head fitted held-in
        refitted = _refit_head(model, train, config)
        rmse = one_step_errors(refitted, *_arrays(held)).tolist()
        return {"error": float(np.square(rmse).sum()), "rmse": rmse}

    outcomes, seconds = {}, 0.0
    for index, lr in enumerate(config.deep_lrs):
        torch.manual_seed(1000 * config.seed + index)
        encoder = KeypointCNN(height=height, width=width, keypoints=KEYPOINTS, downsample=DOWNSAMPLE)
        head = KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=encoder.output_dim, input_dim=1)
        observer = EncodedObserver(encoder, head)
        module = ClosedFormHeadTraining(observer, ridge=HEAD_RIDGE, lr=lr, weight_decay=WEIGHT_DECAY,
                                        max_steps=config.deep_steps,
                                        head_options={"ridge_dynamics": config.ridge_dynamics})
        check = BestStepOnHeldOut(observer, error, CHECK_EVERY)
        windows = DemonstrationsDataModule(demonstrations=train, validation=0, window=1,
                                           batch_size=config.deep_batch, seed=config.seed)
        trainer = pl.Trainer(max_steps=config.deep_steps, max_epochs=-1, logger=False, enable_checkpointing=False,
                             enable_progress_bar=progress, enable_model_summary=False, num_sanity_val_steps=0,
                             limit_val_batches=0, callbacks=[check], accelerator="cpu", devices=1)
        started = time.perf_counter()
        trainer.fit(module, windows)
        seconds += time.perf_counter() - started - check.seconds
        outcomes[lr] = check.outcome()
    lr = min(outcomes, key=lambda rate: (outcomes[rate].error if math.isfinite(outcomes[rate].error) else math.inf))
    best = outcomes[lr]
    model = best.model.double()
    _refit_head(model, data, config)
    facts = {"lr": lr, "step": best.step, "held_out_error": {str(rate): outcome.error for rate, outcome in
                                                             outcomes.items()},
             "held_out_rmse": best.details.get("rmse"), "train_seconds": seconds, "steps": config.deep_steps,
             "batch": config.deep_batch}
    return model, facts


__all__ = ["DEEP_STUDENTS", "held_out_split", "keypoints_koopman"]
