"""The proximal step of the Gauss-Newton optimiser: the scaled proximal subproblem in the sketched metric.

For a loss ``f(θ) + h(θ)`` with ``f`` smooth (its Hessian ``2 I_n ⊗ H``, sketched as ``P``,
:mod:`p2t.train.preconditioning`) and ``h`` an L1 term on some columns of ``θ (n, m)`` and optionally the
indicator of a spectral-norm ball on one square block of columns, one proximal Newton step (Lee, Sun &
Saunders 2014) from the forward point ``x₀ = θ - Q⁻¹∇f(θ) (+ momentum)`` is::

    θ⁺ = argmin_w ½ tr((w - x₀) Q (w - x₀)ᵀ) + h(w),        Q = (2 / lr) P

the prox of ``h`` in the metric ``Q`` (with ``h = 0`` it is ``x₀`` itself: the smooth Gauss-Newton step). It has
no closed form, since ``Q`` is not diagonal; it is solved here by ADMM on ``w = v`` (Boyd et al. 2011), whose
``v``-step is exact and cheap because ``Q = U diag(q) Uᵀ + q_t (I - UUᵀ)``::

    v ← (x₀ Q + ρ (w - s)) (Q + ρ I)⁻¹   = two products with U (r columns)
    w ← prox_{h/ρ}(α v + (1 - α) w + s)    (soft-threshold the L1 columns; clip the ball block's singular values)
    s ← s + α v + (1 - α) w_old - w

with residual balancing of ``ρ``, Anderson acceleration of the fixed point ``z = α v + (1 - α) w + s`` (as the
closed form's ADMM, :mod:`p2t_torch.solvers.anderson`; restarted at each change of ``ρ``) and a warm start from the
previous step's ``(w, s, ρ)``. Every returned
iterate is ``w``: exactly sparse, and inside the ball. The fixed points of the outer iteration are the
optimality conditions of ``f + h`` whatever the metric, so the step reaches the optimum the closed form
(ADMM) reaches, not only its neighbourhood.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from p2t_torch.linalg import project_spectral_ball
from p2t_torch.solvers.anderson import AndersonAcceleration

# Anderson memory on the inner fixed point, as the outer ADMM's (0: plain steps). Measured on the main job's 40
# demonstrations with L1 and the ball, 3 exact Gauss-Newton epochs: 500, 500, 278 -> 354, 1, 1 inner steps.
ACCELERATION = 10
RELAXATION = 1.6
BALANCE_EVERY, BALANCE_RATIO, BALANCE_FACTOR = 10, 10.0, 2.0


@dataclass
class ProximalTerm:
    """``h(θ) = Σ_c l1_c ||θ[:, c]||_1 + ι(||θ[:, ball]||_2 <= radius)`` over the columns of ``θ (n, m)``.

    Attributes:
        l1: ``(m,)`` L1 weight of each column (0 where there is none), in the loss's units.
        ball: the columns of the constrained square ``(n, n)`` block, or ``None``.
        radius: the ball's radius.
    """

    l1: torch.Tensor
    ball: slice | None = None
    radius: float = 1.0

    def prox(self, point: torch.Tensor, step: float) -> torch.Tensor:
        """``prox_{step h}(point)``: soft-threshold by ``step l1``, then clip the ball block (separable)."""
        threshold = step * self.l1.to(point)
        result = point.sign() * (point.abs() - threshold).clamp(min=0.0)
        if self.ball is not None:
            result[:, self.ball] = project_spectral_ball(point[:, self.ball], self.radius)
        return result


@dataclass
class MetricProxState:
    """The inner ADMM's warm start between outer steps: ``w``, the scaled dual ``s`` and ``ρ``."""

    w: torch.Tensor | None = None
    dual: torch.Tensor | None = None
    rho: float | None = None
    iterations: list[int] = field(default_factory=list)  # inner steps each outer step took


def metric_prox(point: torch.Tensor, basis: torch.Tensor, curvatures: torch.Tensor, tail: float,
                term: ProximalTerm, state: MetricProxState, *, tol: float = 1e-7,
                max_iter: int = 500) -> torch.Tensor:
    """``argmin_w ½ tr((w - x₀) Q (w - x₀)ᵀ) + h(w)`` with ``Q = U diag(q) Uᵀ + q_t (I - UUᵀ)``.

    Args:
        point: ``x₀ (n, m)``.
        basis: ``U (m, r)`` orthonormal; curvatures: ``q (r,)`` > 0; tail: ``q_t`` > 0 (the metric outside ``U``).
        term: ``h``. state: the warm start, updated in place.
        tol: stop when the primal and dual residuals are below ``tol`` times the iterate's norm.
        max_iter: at most this many inner steps.

    Returns:
        ``w (n, m)``, the step's new parameters.
    """
    basis, curvatures = basis.to(point), curvatures.to(point)

    def metric(matrix: torch.Tensor) -> torch.Tensor:  # M Q
        projected = matrix @ basis
        return (projected * curvatures) @ basis.t() + (matrix - projected @ basis.t()) * tail

    def solve(matrix: torch.Tensor, rho: float) -> torch.Tensor:  # M (Q + ρ I)⁻¹
        projected = matrix @ basis
        return (projected / (curvatures + rho)) @ basis.t() + (matrix - projected @ basis.t()) / (tail + rho)

    pulled = metric(point)
    if state.w is None or state.w.shape != point.shape:
        state.w, state.dual = term.prox(point, 0.0), torch.zeros_like(point)
        state.rho = float(torch.sqrt(curvatures.max() * tail)) if curvatures.numel() else tail
    w, dual, rho = state.w.to(point), state.dual.to(point), state.rho
    accelerate = AndersonAcceleration(ACCELERATION) if ACCELERATION else None
    for iteration in range(1, max_iter + 1):
        v = solve(pulled + rho * (w - dual), rho)
        relaxed = RELAXATION * v + (1.0 - RELAXATION) * w
        argument = relaxed + dual  # T(z) for the fixed point z = w + s, w = prox(z)
        if accelerate is not None:
            argument = accelerate.step((w + dual).flatten(), argument.flatten()).reshape(point.shape)
        w_old = w
        w = term.prox(argument, 1.0 / rho)
        dual = argument - w
        # Relative residuals: primal ||v - w|| / ||w||, dual ρ||Δw|| / ||ρ s|| (the scaled dual s = y / ρ).
        primal = float((v - w).norm()) / max(float(w.norm()), 1e-300)
        change = float((w - w_old).norm()) / max(float(dual.norm()), 1e-300)
        if primal <= tol and change <= tol:
            break
        if iteration % BALANCE_EVERY == 0:
            if primal > BALANCE_RATIO * change:
                rho, dual = rho * BALANCE_FACTOR, dual / BALANCE_FACTOR
                accelerate = accelerate and AndersonAcceleration(ACCELERATION)
            elif change > BALANCE_RATIO * primal:
                rho, dual = rho / BALANCE_FACTOR, dual * BALANCE_FACTOR
                accelerate = accelerate and AndersonAcceleration(ACCELERATION)
    state.w, state.dual, state.rho = w, dual, rho
    state.iterations.append(iteration)
    return w


__all__ = ["MetricProxState", "ProximalTerm", "metric_prox"]
