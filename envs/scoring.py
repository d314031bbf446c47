"""The paper's closed-loop score for cart-pole stabilisation.

A test rollout lasts 10 s and stops early once ``|x| > 0.5 m`` or ``|θ| > 30°``. It succeeds when it
ran to the end and the mean of its last 30 states has ``|x| <= l/2`` and ``|θ| <= 2°``; its
stabilisation error is the Euclidean norm of that mean state ``(x, θ, ẋ, θ̇)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from p2t_torch.errors import ShapeError

POSITION_LIMIT = 0.5  # m: rollout stops beyond
ANGLE_LIMIT = math.radians(30.0)
SUCCESS_ANGLE = math.radians(2.0)
FINAL_WINDOW = 30


def outside_limits(states: np.ndarray) -> np.ndarray:
    """``|x| > 0.5`` or ``|θ| > 30°`` for states ``(..., 4)`` (θ wrapped, 0 upright); shape ``(...)``."""
    return (np.abs(states[..., 0]) > POSITION_LIMIT) | (np.abs(states[..., 1]) > ANGLE_LIMIT)


@dataclass
class Score:
    """Per rollout: ``success (B,)``, ``error (B,)``, ``final_mean (B, 4)``, ``steps (B,)`` run before any stop."""

    success: np.ndarray
    error: np.ndarray
    final_mean: np.ndarray
    steps: np.ndarray

    @property
    def success_rate(self) -> float:
        return float(self.success.mean()) if self.success.size else 0.0

    def summary(self) -> dict:
        """Success rate, and the error's median with its 5-95% band (over all rollouts)."""
        low, median, high = np.percentile(self.error, [5, 50, 95]) if self.error.size else (np.nan,) * 3
        return {"success_rate": self.success_rate, "successes": int(self.success.sum()),
                "rollouts": int(self.success.size),
                "error_median": float(median), "error_p05": float(low), "error_p95": float(high)}


def score(states: np.ndarray, steps: np.ndarray, *, horizon: int, pole_length: float = 1.0) -> Score:
    """Score rollouts ``states (B, T, 4)`` (true states), each valid for its first ``steps[b]`` entries.

    Args:
        states: true states, shape ``(B, T, 4)``; entries past ``steps[b]`` are ignored.
        steps: number of states each rollout recorded before it stopped (``horizon`` if it never did), ``(B,)``.
        horizon: the full length ``T`` of a rollout that was not stopped.
        pole_length: ``l`` of the success box ``|x| <= l/2``.
    """
    states, steps = np.asarray(states, dtype=np.float64), np.asarray(steps)
    if states.ndim != 3 or states.shape[2] != 4:
        raise ShapeError(f"states: expected shape (B, T, 4), found {states.shape}")
    if steps.shape != (states.shape[0],):
        raise ShapeError(f"steps: expected shape ({states.shape[0]},), found {steps.shape}")
    if horizon < FINAL_WINDOW or horizon > states.shape[1]:
        raise ShapeError(f"horizon: expected {FINAL_WINDOW} <= horizon <= T={states.shape[1]}, found {horizon}")
    final = np.empty((states.shape[0], 4))
    for index, count in enumerate(steps):
        window = states[index, max(int(count) - FINAL_WINDOW, 0):max(int(count), 1)]
        final[index] = window.mean(axis=0)
    completed = steps >= horizon
    success = completed & (np.abs(final[:, 0]) <= pole_length / 2) & (np.abs(final[:, 1]) <= SUCCESS_ANGLE)
    return Score(success=success, error=np.linalg.norm(final, axis=1), final_mean=final, steps=steps.copy())


# Swing-up: the rail's end stops a rollout (the slider's joint limit in cartpole.xml is ±1.8 m).
RAIL_LIMIT = 1.8
UPRIGHT_HOLD_ANGLE = math.radians(30.0)  # "upright" for the time to upright and the final window
UPRIGHT_REACHED = math.radians(10.0)


def off_rail(states: np.ndarray) -> np.ndarray:
    """``|x| >= 1.8 m`` (the slider's end) for states ``(..., 4)``; shape ``(...)``."""
    return np.abs(states[..., 0]) >= RAIL_LIMIT - 1e-9


@dataclass
class SwingUpScore(Score):
    """:class:`Score` plus, per rollout, ``tracking_error (B,)``: the RMS of ``(x - x̄, θ - θ̄)`` along the
    reference, ``time_to_upright (B,)`` (s): the first time within 10° of upright after which the pole
    stays within 30°, NaN if it never does, and ``reached_upright (B,)``: whether it was ever within 10°
    (a failure that reached upright lost the pole while holding it)."""

    tracking_error: np.ndarray | None = None
    time_to_upright: np.ndarray | None = None
    reached_upright: np.ndarray | None = None

    def summary(self) -> dict:
        finite = self.time_to_upright[np.isfinite(self.time_to_upright)]
        return {**super().summary(), "tracking_error_median": float(np.median(self.tracking_error)),
                "time_to_upright_median": float(np.median(finite)) if finite.size else math.nan,
                "reached_upright": int(self.reached_upright.sum())}


def wrapped(theta: np.ndarray) -> np.ndarray:
    """Angles wrapped to ``[-π, π)``."""
    return (theta + math.pi) % (2 * math.pi) - math.pi


def score_swing_up(states: np.ndarray, steps: np.ndarray, *, horizon: int, reference: np.ndarray, dt: float,
                   pole_length: float = 1.0) -> SwingUpScore:
    """Score swing-up rollouts ``states (B, T, 4)`` (true states, ``θ`` wrapped), valid for ``steps[b]`` states.

    Success as the stabilisation score (mean of the last 30 states within 2° of upright and half a pole
    length of the centre, and the rollout ran to the end without reaching the rail's end), and every one
    of those 30 states within 30° of upright: the balance rollouts stop outside 30°, and a spinning pole's
    mean angle can land near upright by chance. ``reference``: ``x̄_0..x̄_R``, ``(R + 1, 4)``.
    """
    base = score(states, steps, horizon=horizon, pole_length=pole_length)
    states = np.asarray(states, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if reference.ndim != 2 or reference.shape[1] != 4:
        raise ShapeError(f"reference: expected shape (R + 1, 4), found {reference.shape}")
    angle = np.abs(wrapped(states[..., 1]))
    window_upright = np.array([(angle[b, max(int(n) - FINAL_WINDOW, 0):max(int(n), 1)] <= UPRIGHT_HOLD_ANGLE).all()
                               for b, n in enumerate(steps)])
    final = base.final_mean.copy()
    for b, count in enumerate(steps):  # the window's mean angle, nearest upright, without the wrap's jump
        window = wrapped(states[b, max(int(count) - FINAL_WINDOW, 0):max(int(count), 1), 1])
        final[b, 1] = window.mean()
    success = (steps >= horizon) & window_upright & (np.abs(final[:, 0]) <= pole_length / 2) & (
        np.abs(final[:, 1]) <= SUCCESS_ANGLE)
    length = min(reference.shape[0], states.shape[1])
    error = np.stack([states[:, :length, 0] - reference[None, :length, 0],
                      wrapped(states[:, :length, 1] - reference[None, :length, 1])], axis=-1)
    tracking = np.sqrt((error**2).sum(-1).mean(1))
    time_to_upright = np.full(states.shape[0], math.nan)
    for b, count in enumerate(steps):
        within = angle[b, :int(count)] <= UPRIGHT_HOLD_ANGLE
        # the last time the pole was outside 30°, then the first time within 10° after it
        outside = np.flatnonzero(~within)
        first = outside[-1] + 1 if outside.size else 0
        reached = np.flatnonzero(angle[b, first:int(count)] <= UPRIGHT_REACHED)
        if reached.size and int(count) >= horizon:
            time_to_upright[b] = (first + reached[0]) * dt
    reached = np.array([(angle[b, :max(int(n), 1)] <= UPRIGHT_REACHED).any() for b, n in enumerate(steps)])
    return SwingUpScore(success=success, error=np.linalg.norm(final, axis=1), final_mean=final, steps=base.steps,
                        tracking_error=tracking, time_to_upright=time_to_upright, reached_upright=reached)
