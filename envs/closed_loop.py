"""Batched closed-loop rollouts on the pixel cart-pole: a teacher on encoders, or a student on pixels.

``B`` cart-poles (one seed each, one shared renderer) step in lock-step; the policy sees a batch of
observations per step and returns a batch of forces, so a batched policy runs once per step. Rollouts
stop early outside the paper's limits (see :mod:`~p2t.envs.scoring`) unless told not to.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig
from p2t.envs.rendering import to_float
from p2t.envs.scoring import Score, outside_limits, score
from p2t.envs.worker_pool import shared_pool
from tqdm import tqdm

from p2t_torch.errors import OptionError
from p2t_torch.policy import Policy
from p2t_torch.validation import check_choice, check_int

Observe = Literal["encoders", "pixels"]
StartEstimate = Literal["encoders", "zero"]


@dataclass
class ClosedLoop:
    """Rollouts: ``states (B, T, 4)`` true states (frozen after a stop), ``forces (B, T-1)`` commanded,
    ``saturated (B, T-1)``, ``steps (B,)`` states recorded before any stop, ``images`` ``(B, T, H, W)`` uint8
    if recorded, and the :class:`~p2t.envs.scoring.Score`."""

    states: np.ndarray
    forces: np.ndarray
    saturated: np.ndarray
    steps: np.ndarray
    score: Score
    images: np.ndarray | None = None
    estimates: np.ndarray | None = None


def make_envs(config: PixelCartPoleConfig, seeds) -> list[PixelCartPole]:
    """One cart-pole per seed, sharing one renderer."""
    envs = []
    for seed in seeds:
        env = PixelCartPole(config, seed=int(seed), renderer=envs[0].renderer if envs else None)
        envs.append(env)
    return envs


def start_estimate(env: PixelCartPole, how: StartEstimate) -> np.ndarray:
    """``x̂_0``: the encoders with zero rates (what the teacher starts from), or zero."""
    if how == "zero":
        return np.zeros(4)
    return np.concatenate([env.encoders(), np.zeros(2)])


def run_closed_loop(policy, initial_states: np.ndarray, seeds, *, config: PixelCartPoleConfig | None = None,
                    horizon: int = 601, observe: Observe = "pixels",
                    initial_estimate: StartEstimate | np.ndarray = "encoders", stop_outside: bool = True,
                    outside: Callable[[np.ndarray], np.ndarray] = outside_limits,
                    scorer: Callable[..., Score] = score, record_images: bool = False, progress: bool = False,
                    envs: list[PixelCartPole] | None = None) -> ClosedLoop:
    """Run ``policy`` from each initial state (``(B, 4)``) for ``horizon`` states (601: 10 s at 60 Hz).

    Args:
        policy: batched ``reset(x0 (B, n)) -> u (B, 1)`` and ``step(obs (B, ·)) -> u (B, 1)`` (an
            :class:`~p2t_torch.OutputFeedbackPolicy` on flattened float pixels, or an LQG teacher on encoders).
        observe: ``"pixels"`` (frames through :func:`~p2t.envs.rendering.to_float`, flattened row-major) or
            ``"encoders"`` (quantised ``(x, θ)``).
        initial_estimate: the policy's ``x̂_0``: ``"encoders"`` (with zero rates), ``"zero"``, or given,
            ``(4,)`` or ``(B, 4)`` (a swing-up student starts from the reference's hanging state).
        stop_outside: stop a rollout once ``outside`` (then its last state is repeated). A rollout whose
            command is not finite (a diverged estimate) always stops there, and counts as not completed.
        outside: which states ``(..., 4)`` stop a rollout: the paper's balance limits by default,
            :func:`~p2t.envs.scoring.off_rail` for swing-up.
        scorer: ``scorer(states, steps, horizon=...) -> Score`` (the balance score by default).
    """
    check_choice(observe, ("encoders", "pixels"), "observe")
    given_estimate = None
    if isinstance(initial_estimate, str):
        check_choice(initial_estimate, ("encoders", "zero"), "initial_estimate")
    else:
        given_estimate = np.asarray(initial_estimate, dtype=np.float64)
    config = config or PixelCartPoleConfig()
    initial_states = np.asarray(initial_states, dtype=np.float64)
    seeds = list(seeds)
    if initial_states.ndim != 2 or initial_states.shape[1] != 4 or len(seeds) != initial_states.shape[0]:
        raise OptionError(f"initial_states: expected shape (B, 4) with one seed each, found {initial_states.shape} "
                          f"and {len(seeds)} seeds")
    if not np.isfinite(initial_states).all():
        raise OptionError("initial_states: expected finite numbers, found NaN or Inf")
    check_int(horizon, "horizon", low=2)
    if given_estimate is not None:
        if given_estimate.shape not in ((4,), (len(seeds), 4)) or not np.isfinite(given_estimate).all():
            raise OptionError(f"initial_estimate: expected 'encoders', 'zero' or finite (4,) or ({len(seeds)}, 4), "
                              f"found shape {given_estimate.shape}")
        given_estimate = np.broadcast_to(given_estimate, (len(seeds), 4))
    if not isinstance(policy, Policy):
        raise OptionError(f"policy: expected an object with reset(x0) and step(observation), found "
                          f"{type(policy).__name__}")
    made_here = envs is None
    envs = envs or make_envs(config, seeds)
    try:
        batch = len(envs)
        render = observe == "pixels" or record_images
        frames = [env.reset(x0) for env, x0 in zip(envs, initial_states, strict=True)]
        dtype = dict(dtype=torch.float64)
        x0 = torch.tensor(np.stack([start_estimate(env, initial_estimate) for env in envs])
                          if given_estimate is None else given_estimate, **dtype)
        command = policy.reset(x0.to(policy_dtype(policy)))
        states = np.zeros((batch, horizon, 4))
        states[:, 0] = [env.state for env in envs]
        forces, saturated = np.zeros((batch, horizon - 1)), np.zeros((batch, horizon - 1), dtype=bool)
        images = np.zeros((batch, horizon, *frames[0].shape), dtype=np.uint8) if record_images else None
        if images is not None:
            images[:, 0] = frames
        estimates = np.zeros((batch, horizon, 4))
        estimates[:, 0] = _estimate(policy, x0, estimates[:, 0])
        steps = np.full(batch, horizon)
        active = np.ones(batch, dtype=bool)
        if stop_outside:
            active &= ~outside(states[:, 0])
            steps[~active] = 1
        for k in tqdm(range(1, horizon), desc="closed loop", unit="step", disable=not progress, leave=False):
            force = command.detach().to(torch.float64).numpy()[:, 0]
            # A policy whose estimate diverged commands NaN or Inf: that rollout ends there, as a failure.
            broken = active & ~np.isfinite(force)
            steps[broken] = k
            active &= ~broken
            observations = []
            for b, env in enumerate(envs):
                if active[b]:
                    forces[b, k - 1] = force[b]
                    frames[b] = env.step(force[b], render=render)
                    saturated[b, k - 1] = env.saturated
                states[b, k] = env.state if active[b] else states[b, k - 1]
                observations.append(env.encoders() if observe == "encoders" else frames[b])
            if images is not None:
                images[:, k] = frames
            command = policy.step(observation_batch(observations, observe, policy_dtype(policy)))
            estimates[:, k] = _estimate(policy, None, estimates[:, k])
            if stop_outside:
                left = active & outside(states[:, k])
                steps[left] = k + 1
                active &= ~left
            if not active.any():
                states[:, k + 1:] = states[:, k:k + 1]
                break
        return ClosedLoop(states=states, forces=forces, saturated=saturated, steps=steps,
                          score=scorer(states, steps, horizon=horizon), images=images, estimates=estimates)
    finally:
        if made_here:  # close the renderer here, not in a finaliser, so Ctrl-C is never swallowed by it
            for env in envs:
                env.close()


def _evaluate_chunk(job: tuple) -> ClosedLoop:
    policy, starts, seeds, config, options = job
    torch.set_num_threads(1)
    # The caller's no_grad does not reach a worker process; without it a policy with trainable weights and a
    # recurrent state (a latent filter) chains every step into one autograd graph (measured: 15 GB in 40 s).
    with torch.no_grad():
        return run_closed_loop(policy, starts, seeds, config=config, **options)


def run_closed_loops(policy, initial_states: np.ndarray, seeds, *, config: PixelCartPoleConfig | None = None,
                     workers: int = 1, scorer: Callable[..., Score] = score, pool: Executor | None = None,
                     **options) -> ClosedLoop:
    """:func:`run_closed_loop` split over ``workers`` jobs in the process's shared pool of ``workers`` spawned
    processes (:func:`~p2t.envs.worker_pool.shared_pool`: started once, the policy pickled to each job), or in the
    ``pool`` given.

    Each rollout depends only on its own start and seed, so the result does not depend on ``workers``.
    """
    initial_states = np.asarray(initial_states, dtype=np.float64)
    seeds = list(seeds)
    if workers <= 1 or len(seeds) < 2:
        return run_closed_loop(policy, initial_states, seeds, config=config, scorer=scorer, **options)
    chunks = np.array_split(np.arange(len(seeds)), min(workers, len(seeds)))
    estimate = options.pop("initial_estimate", "encoders")
    per_start = not isinstance(estimate, str) and np.ndim(estimate) == 2  # split with the starts
    jobs = [(policy, initial_states[c], [seeds[i] for i in c], config,
             {**options, "scorer": scorer, "initial_estimate": np.asarray(estimate)[c] if per_start else estimate})
            for c in chunks]
    parts = list((pool or shared_pool(workers)).map(_evaluate_chunk, jobs))
    horizon = parts[0].states.shape[1]
    join = lambda name: None if getattr(parts[0], name) is None else np.concatenate(  # noqa: E731
        [getattr(part, name) for part in parts])
    steps = join("steps")
    states = join("states")
    return ClosedLoop(states=states, forces=join("forces"), saturated=join("saturated"), steps=steps,
                      score=scorer(states, steps, horizon=horizon), images=join("images"),
                      estimates=join("estimates"))


def policy_dtype(policy) -> torch.dtype:
    """The dtype a policy computes in: its first floating parameter's or buffer's (float64 for a plain object)."""
    if not isinstance(policy, torch.nn.Module):
        return torch.float64
    for tensor in list(policy.parameters()) + list(policy.buffers()):
        if tensor.is_floating_point():
            return tensor.dtype
    return torch.float64


def observation_batch(observations: list[np.ndarray], observe: Observe, dtype: torch.dtype) -> torch.Tensor:
    """What a policy steps on: frames ``(H, W)`` uint8 as intensities (:func:`~p2t.envs.rendering.to_float`),
    flattened row-major, ``(B, H*W)``; or the encoders ``(B, 2)``."""
    stacked = np.stack(observations)
    if observe == "pixels":
        flat = to_float(stacked).reshape(len(observations), -1)  # row-major flattening, as everywhere here
        return torch.from_numpy(flat).to(dtype)
    return torch.from_numpy(stacked).to(dtype)


def _estimate(policy, fallback: torch.Tensor | None, like: np.ndarray) -> np.ndarray:
    """The policy's state estimate; NaN for a policy that keeps none (a cloned policy)."""
    estimate = getattr(policy, "estimate", fallback)
    if estimate is None:
        return np.full_like(like, np.nan)
    return estimate.detach().to(torch.float64).numpy()


__all__ = ["ClosedLoop", "make_envs", "observation_batch", "policy_dtype", "run_closed_loop", "run_closed_loops",
           "start_estimate"]
