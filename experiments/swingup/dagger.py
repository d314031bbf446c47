"""DAgger for swing-up students: the student drives, the teacher's filter labels, the observer is refitted.

A student fitted on demonstrations sees the camera only where the teacher went. In closed loop its own
small errors at the hand-over take the pole where no demonstration was (measured: its estimate drifts
from the falling pole within a few steps of the reference's end). Each round rolls the current student
out from the training distribution of starts, labels every frame with the teacher's EKF on the encoders
fed the student's commands (:func:`~p2t.envs.teachers.filter_along`; the teacher's controls are never used),
and refits on the demonstrations and every labelled rollout so far (Ross et al., 2011).
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np
import torch
from p2t.envs.closed_loop import ClosedLoop, run_closed_loops
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.initial_states import SWING_UP_NOISE
from p2t.envs.pixel_cartpole import encoder_readings
from p2t.envs.scoring import off_rail, score_swing_up
from p2t.envs.swing_up import SwingUpReference
from p2t.envs.teachers import filter_along, swing_up_teacher
from p2t.experiments.finished import compute_now
from p2t.experiments.swingup.config import SwingUpConfig
from tqdm import tqdm

from p2t_torch.errors import OptionError
from p2t_torch.observers import Observer

DAGGER_SEED = 23
WINDOW = 30  # transitions per regression window (a rollout's last partial window is left out)


def transition_windows(states: np.ndarray, inputs: np.ndarray, images: np.ndarray, lengths, window: int = WINDOW):
    """Trajectories of different lengths as equal windows of ``window`` transitions, each window starting at
    the previous one's last state, so that every transition of a trajectory's first ``lengths[b]`` states
    appears once (but those of a last partial window).

    Args: ``states (B, T, n)``, ``inputs (B, T-1, m)``, ``images (B, T, p)``, ``lengths (B,)`` states kept.
    Returns: ``(states (W, window+1, n), inputs (W, window, m), images (W, window+1, p))``.
    """
    picks = [(b, start) for b, length in enumerate(lengths) for start in range(0, int(length) - window, window)]
    if not picks:
        raise OptionError(f"lengths: no trajectory holds a window of {window} transitions")
    return tuple(np.stack([array[b, start:start + window + extra] for b, start in picks])
                 for array, extra in ((states, 1), (inputs, 0), (images, 1)))


def dagger_starts(config: SwingUpConfig, round_index: int) -> tuple[np.ndarray, list[int]]:
    """The ``round_index``-th round's starts (the training distribution: hanging, ``start_noise`` × the box)
    and seeds, apart from every other purpose's."""
    count = config.dagger_rollouts
    rng = np.random.default_rng([config.seed, DAGGER_SEED, round_index])
    starts = np.tile([0.0, math.pi, 0.0, 0.0], (count, 1))
    starts += config.start_noise * rng.uniform(-SWING_UP_NOISE, SWING_UP_NOISE, size=(count, 4))
    base = 100_000 * (100 * DAGGER_SEED + round_index) + 1000 * config.seed
    return starts, [base + i for i in range(count)]


def labelled_rollouts(policy, config: SwingUpConfig, reference: SwingUpReference, round_index: int
                      ) -> tuple[ClosedLoop, np.ndarray, np.ndarray]:
    """One round: the student's closed loops with their frames, the teacher's estimates along them
    ``(B, T, 4)``, and how many states of each to learn from ``(B,)``: up to the stop, and up to the first
    state after the reference's end with the pole beyond ``dagger_region`` of upright (past it the pole is
    lost and the rows would only teach the observer a fall it cannot act on)."""
    env = config.env_config()
    starts, seeds = dagger_starts(config, round_index)
    loop = run_closed_loops(policy, starts, seeds, config=env, horizon=reference.horizon + 1 + config.demo_hold,
                            observe="pixels", outside=off_rail,
                            record_images=True, workers=config.workers, initial_estimate=reference.states[0].numpy(),
                            scorer=functools.partial(score_swing_up, reference=reference.states.numpy(),
                                                     dt=1.0 / reference.rate))
    teacher = swing_up_teacher(reference, substeps=env.substeps)
    estimates = filter_along(teacher, encoder_readings(loop.states, env.encoder_counts), loop.forces[:, :, None])
    return loop, estimates, learnable_lengths(loop.states, loop.steps, reference.horizon, config.dagger_region)


def learnable_lengths(states: np.ndarray, steps: np.ndarray, reference_steps: int, region: float) -> np.ndarray:
    """States ``(B,)`` to learn from in rollouts ``states (B, T, 4)`` that ran ``steps (B,)``: all of the swing
    (the first ``reference_steps + 1``), then up to the first state with ``|θ| > region``, and never past a stop."""
    held = np.abs(states[:, :, 1]) <= region
    held[:, :reference_steps + 1] = True
    lengths = np.where(held.all(axis=1), states.shape[1], held.argmin(axis=1))
    return np.minimum(lengths, steps)


def fit_with_dagger(observer_factory, demos: Demonstrations, config: SwingUpConfig, reference: SwingUpReference,
                    policy_factory, progress: bool = True, keep=compute_now, key: str = "dagger"
                    ) -> tuple[Observer, dict]:
    """Fit ``observer_factory()`` on ``demos``, then ``config.dagger_rounds`` rounds of rollouts of
    ``policy_factory(observer)`` labelled by the teacher, refitting on everything after each.

    ``keep(name, compute)`` keeps each round's labelled rollouts as it finishes (``"<key>-round-<i>"``; a
    :meth:`~p2t.experiments.finished.FinishedWork.run`): a resumed run refits from them instead of rolling out again.
    Returns the last observer and what it cost: rounds, rollouts, labelled transitions, each round's
    closed-loop success on its own rollouts, seconds rolling out and fitting.
    """
    horizon = demos.images.shape[1]
    states, inputs = [demos.estimates], [demos.commanded]
    images = [demos.observation_codes()]
    lengths = [np.full(len(demos), horizon)]
    info = {"rounds": config.dagger_rounds, "rollouts": 0, "round_success": [], "rollout_seconds": 0.0,
            "fit_seconds": 0.0}

    def refit() -> Observer:
        started = time.perf_counter()
        windows = [transition_windows(s, u, y, n) for s, u, y, n in zip(states, inputs, images, lengths, strict=True)]
        s, u, y = (torch.from_numpy(np.concatenate(part)) for part in zip(*windows, strict=True))
        observer = observer_factory().double().to(config.device)
        observer.fit(s.to(config.device), u.to(config.device), y.to(config.device), ridge=config.ridge,
                     ridge_dynamics=config.ridge_dynamics)
        observer = observer.cpu()
        info["fit_seconds"] += time.perf_counter() - started
        info["transitions"] = int(s.shape[0] * (s.shape[1] - 1))
        return observer

    observer = refit()
    for index in tqdm(range(config.dagger_rounds), desc="dagger", unit="round", disable=not progress, leave=False):
        def labelled(policy) -> dict:
            started = time.perf_counter()
            loop, estimates, kept = labelled_rollouts(policy, config, reference, index)  # noqa: B023 - run now
            return {"estimates": estimates, "forces": loop.forces[:, :, None], "kept": kept,
                    "images": loop.images.reshape(*loop.images.shape[:2], -1),
                    "success": int(loop.score.success.sum()), "seconds": time.perf_counter() - started}

        rolled = keep(f"{key}-round-{index}", functools.partial(labelled, policy_factory(observer)))
        info["rollout_seconds"] += rolled["seconds"]
        info["rollouts"] += len(rolled["kept"])
        info["round_success"].append(rolled["success"])
        states.append(rolled["estimates"])
        inputs.append(rolled["forces"])
        images.append(rolled["images"])
        lengths.append(rolled["kept"])
        observer = refit()
    return observer, info


__all__ = ["DAGGER_SEED", "WINDOW", "dagger_starts", "fit_with_dagger", "labelled_rollouts", "learnable_lengths",
           "transition_windows"]
