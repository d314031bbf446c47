"""The swing-up's starts and closed loops: hanging starts, the tracking policy, scored rollouts."""

from __future__ import annotations

import functools
import math

import numpy as np
from p2t.envs.closed_loop import ClosedLoop, run_closed_loop, run_closed_loops
from p2t.envs.initial_states import SWING_UP_NOISE
from p2t.envs.scoring import off_rail, score_swing_up
from p2t.envs.swing_up import SwingUpReference
from p2t.experiments.swingup.config import DESIGN_SEED, TEST_SEED, TRAIN_SEED, SwingUpConfig

from p2t_torch import TrackingPolicy
from p2t_torch.observers import Observer


def hanging_starts(config: SwingUpConfig, purpose: str, count: int) -> tuple[np.ndarray, list[int]]:
    """Starts ``(count, 4)``: hanging at rest plus ``start_noise`` times a uniform draw from the hanging box,
    and one seed each (training and test never share a seed)."""
    offset = {"train": TRAIN_SEED, "design": DESIGN_SEED, "test": TEST_SEED}[purpose]
    rng = np.random.default_rng(1000 * config.seed + offset)
    starts = np.tile([0.0, math.pi, 0.0, 0.0], (count, 1))
    starts += config.start_noise * rng.uniform(-SWING_UP_NOISE, SWING_UP_NOISE, size=(count, 4))
    return starts, [100_000 * offset + 1000 * config.seed + i for i in range(count)]



def tracking_policy(observer: Observer, reference: SwingUpReference, limit: float) -> TrackingPolicy:
    return TrackingPolicy(observer, states=reference.states, controls=reference.controls, gains=reference.gains,
                          final_gain=reference.final_gain, limit=limit)


def evaluate(policy, config: SwingUpConfig, reference: SwingUpReference, *, observe: str, indices=None,
             record_images: bool = False, purpose: str = "test") -> ClosedLoop:
    """Closed loops from the ``purpose`` starts (``"test"``, or ``"design"`` for choosing settings; those at
    ``indices`` when given), stopped at the rail's end, scored for swing-up.

    A student starts from the reference's hanging state (as the authors' do); the teacher from its encoders.
    """
    starts, seeds = hanging_starts(config, purpose, config.test)
    if indices is not None:
        starts, seeds = starts[indices], [seeds[i] for i in indices]
    scorer = functools.partial(score_swing_up, reference=reference.states.numpy(), dt=1.0 / reference.rate)
    options = dict(config=config.env_config(), horizon=reference.horizon + 1 + config.test_hold, observe=observe,
                   outside=off_rail, scorer=scorer, record_images=record_images,
                   initial_estimate="encoders" if observe == "encoders" else reference.states[0].numpy())
    if observe == "encoders" or record_images:  # the teacher's EKF holds autograd closures that do not pickle
        return run_closed_loop(policy, starts, seeds, **options)
    return run_closed_loops(policy, starts, seeds, workers=config.workers, **options)

