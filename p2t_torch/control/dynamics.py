"""Discretisation and linearisation of (batched, differentiable) dynamics functions.

A continuous model is ``f(x, u) -> dx/dt`` and a discrete one ``F(x, u) -> x_next``, both on batches
``x (B, n)``, ``u (B, m)`` (and on single vectors ``(n,)``, ``(m,)``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch.func import jacrev, vmap

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.validation import as_tensor, check_finite, check_floating, check_int, check_number

Dynamics = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def rk4(continuous: Dynamics, dt: float, substeps: int = 1) -> Dynamics:
    """Classic fourth-order Runge-Kutta with the input held over ``dt`` (zero-order hold).

    Returns ``F(x, u)`` that takes ``substeps`` RK4 steps of ``dt / substeps``.
    """
    if not callable(continuous):
        raise OptionError(f"continuous: expected a function f(x, u) -> dx/dt, found {type(continuous).__name__}")
    h = check_number(dt, "dt", low=0.0, strict=True) / check_int(substeps, "substeps", low=1)

    def step(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        for _ in range(substeps):
            k1 = continuous(x, u)
            k2 = continuous(x + 0.5 * h * k1, u)
            k3 = continuous(x + 0.5 * h * k2, u)
            k4 = continuous(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    return step


def linearize(dynamics: Dynamics, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Jacobians ``A = ∂F/∂x``, ``B = ∂F/∂u`` by autograd, batched.

    Args:
        dynamics: ``F(x, u)`` acting on single vectors ``x (n,)``, ``u (m,)`` (and batches).
        x: points, shape ``(n,)`` or ``(B, n)``.
        u: inputs, shape ``(m,)`` or ``(B, m)``.

    Returns:
        ``A (n, n)`` and ``B (n, m)``, with a leading ``B`` when batched.
    """
    if not callable(dynamics):
        raise OptionError(f"dynamics: expected a function F(x, u), found {type(dynamics).__name__}")
    x = check_finite(check_floating(as_tensor(x, "x"), "x"), "x")
    u = check_finite(check_floating(as_tensor(u, "u"), "u"), "u")
    if x.ndim not in (1, 2):
        raise ShapeError(f"x: expected shape (n,) or (B, n), found {tuple(x.shape)}")
    if u.ndim != x.ndim or (x.ndim == 2 and u.shape[0] != x.shape[0]):
        expected = "(m,)" if x.ndim == 1 else f"({x.shape[0]}, m)"
        raise ShapeError(f"u: expected shape {expected} to match x {tuple(x.shape)}, found {tuple(u.shape)}")
    jacobian = jacrev(dynamics, argnums=(0, 1))
    if x.ndim == 1:
        return jacobian(x, u)
    return vmap(jacobian)(x, u)
