"""The accelerated proximal-gradient loop shared by FISTA and the ball-only solve."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import torch

Blocks = tuple[torch.Tensor, ...]


def fista_loop(*, gradient: Callable[[Blocks], Blocks], prox: Callable[[Blocks, float], Blocks],
               primal_and_gap: Callable[[Blocks], tuple[float, float]], start: Blocks, lipschitz: float,
               tol: float, max_iter: int, check_every: int, floor: float) -> tuple[Blocks, int, float, bool]:
    """Accelerated proximal gradient with gradient-based adaptive restart (O'Donoghue & Candes).

    The callables act on tuples of tensors; ``floor`` keeps the relative test meaningful when the
    optimum is (near) zero. Returns the iterate, the iteration count, its gap and whether
    ``gap <= tol * max(primal, floor)``.
    """
    step = 1.0 / lipschitz
    current = prox(start, step)
    extrapolated = current
    momentum = 1.0
    primal, gap = primal_and_gap(current)
    iteration = 0
    while gap > tol * max(primal, floor) and iteration < max_iter:
        iteration += 1
        grads = gradient(extrapolated)
        following = prox(tuple(v - step * g for v, g in zip(extrapolated, grads, strict=True)), step)
        restart = sum(float(((e - f) * (f - c)).sum())
                      for e, f, c in zip(extrapolated, following, current, strict=True)) > 0
        if restart:
            momentum, extrapolated = 1.0, following
        else:
            next_momentum = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * momentum * momentum))
            beta = (momentum - 1.0) / next_momentum
            extrapolated = tuple(f + beta * (f - c) for f, c in zip(following, current, strict=True))
            momentum = next_momentum
        current = following
        if iteration % check_every == 0 or iteration == max_iter:
            primal, gap = primal_and_gap(current)
    converged = gap <= tol * max(primal, floor)
    if not converged:
        warnings.warn(f"fista: stopped after {iteration} iterations with relative duality gap "
                      f"{gap / max(primal, floor):.2e} > tol={tol:.1e}", RuntimeWarning, stacklevel=3)
    return current, iteration, gap, converged
