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
