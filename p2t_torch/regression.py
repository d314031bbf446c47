"""The observer regression problem, its objective, and the exact partial-ridge least-squares solve.

The problem fitted by every solver (rows are samples, one per step of every trajectory)::

    minimise   sum_k ||A x_k + B u_k + L y_{k+1} + d - x_{k+1}||^2 + l1 ||L||_1 + ridge ||L||_F^2
    subject to ||P^{1/2} (A - B K) P^{-1/2}||_2 <= max_norm          (only when max_norm is set)

The loss is the plain sum of squares over samples and state components (not a mean), as in the
paper and the authors' code, so their ``l1`` values carry over. Only the pixel gain ``L`` is
regularised; the dynamics ``A, B`` and the offset ``d`` are free.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.linalg import orthonormal_range, psd_solve
from p2t_torch.pixels import pixel_gram


@dataclass
class ObserverProblem:
    """One regression, stacked over trajectories, with constant pixels already dropped.

    Attributes:
        states: ``x_k``, shape ``(N, n)``.
        inputs: ``u_k``, shape ``(N, m)`` (``m = 0`` in the folded form).
        pixels: ``y_{k+1}`` on the kept (non-constant) pixels, shape ``(N, q)``.
        targets: ``x_{k+1}``, shape ``(N, n)``.
        l1: weight of ``||L||_1``.
        ridge: weight of ``||L||_F^2``.
        max_norm: radius ``r`` of the spectral-norm constraint, or ``None``.
        gain: ``K``, shape ``(m, n)``, with ``u = -K x``; ``None`` means ``K = 0``.
        weight: ``P``, positive definite ``(n, n)``, or ``None`` for ``P = I``.
        pixel_codes: the ``uint8`` codes of ``pixels`` (``pixels = pixel_codes / 255``) when the images
            came as ``uint8``, shape ``(N, q)``: pixel Grams are then formed exactly in integers.
    """

    states: torch.Tensor
    inputs: torch.Tensor
    pixels: torch.Tensor
    targets: torch.Tensor
    l1: float = 0.0
    ridge: float = 0.0
    max_norm: float | None = None
    gain: torch.Tensor | None = None
    weight: torch.Tensor | None = None
    pixel_codes: torch.Tensor | None = None

    def pixel_gram(self, *, outer: bool = False) -> torch.Tensor:
        """``Y^T Y (q, q)``, or ``Y Y^T (N, N)`` with ``outer``; exact integer products from ``pixel_codes``."""
        return pixel_gram(self.pixels, self.pixel_codes, outer=outer)

    @property
    def state_dim(self) -> int:
        return self.states.shape[1]

    @property
    def input_dim(self) -> int:
        return self.inputs.shape[1]

    @property
    def num_samples(self) -> int:
        return self.states.shape[0]

    def gain_or_zero(self) -> torch.Tensor:
        """``K (m, n)``, zeros when no gain was given."""
        if self.gain is not None:
            return self.gain
        return self.states.new_zeros(self.input_dim, self.state_dim)


@dataclass
class ObserverSolution:
    """Fitted blocks ``A (n, n), B (n, m), L (n, q), d (n,)`` on the kept pixels, and solve facts."""

    A: torch.Tensor
    B: torch.Tensor
    L: torch.Tensor
    d: torch.Tensor
    iterations: int = 0
    gap: float | None = None
    converged: bool = True


def predict(problem: ObserverProblem, solution: ObserverSolution) -> torch.Tensor:
    """One-step predictions ``A x_k + B u_k + L y_{k+1} + d``, shape ``(N, n)``."""
    return (problem.states @ solution.A.mT + problem.inputs @ solution.B.mT
            + problem.pixels @ solution.L.mT + solution.d)


def objective(problem: ObserverProblem, solution: ObserverSolution) -> float:
    """The regression objective (sum of squares + ``l1 ||L||_1`` + ``ridge ||L||_F^2``) at ``solution``."""
    residual = predict(problem, solution) - problem.targets
    return float(residual.square().sum() + problem.l1 * solution.L.abs().sum()
                 + problem.ridge * solution.L.square().sum())


@dataclass
class PartialRidgeFit:
    """Result of :func:`partial_ridge_lstsq`: ``T ≈ Z a + Y b``."""

    free: torch.Tensor  # a, shape (f, c)
    penalised: torch.Tensor  # b, shape (p, c)
    residual: torch.Tensor  # T - Z a - Y b, shape (N, c)


def partial_ridge_lstsq(free: torch.Tensor, penalised: torch.Tensor, targets: torch.Tensor,
                        ridge: float = 0.0, codes: torch.Tensor | None = None) -> PartialRidgeFit:
    """Exact ``min_{a,b} ||T - Z a - Y b||_F^2 + ridge ||b||_F^2`` with ``Z`` free and ``Y`` penalised.

    The free regressors are projected out first (Frisch-Waugh-Lovell, ``Π = I - U U^T`` with ``U`` an
    orthonormal basis of ``range(Z)``); ``b`` is then solved in the smaller of the two Gram spaces,
    ``(Y^T Π Y + ridge I) b = Y^T Π T`` when ``p <= N`` or ``b = Y^T Π (Π Y Y^T Π + ridge I)^+ Π T``
    otherwise, so a wide problem never builds a ``p x p`` matrix. Where the problem is
    under-determined, ``b`` is the minimum-norm solution and ``a`` the least-squares fit given ``b``.

    Args:
        free: ``Z``, shape ``(N, f)`` with ``f`` small.
        penalised: ``Y``, shape ``(N, p)``.
        targets: ``T``, shape ``(N, c)``.
        ridge: ``>= 0``.
        codes: ``uint8`` codes of ``Y`` (``Y = codes / 255``), for exact integer Grams; or ``None``.
    """
    basis = orthonormal_range(free)  # U (N, r)
    y_on_basis = basis.mT @ penalised  # U^T Y (r, p)
    t_on_basis = basis.mT @ targets  # U^T T (r, c)
    num_samples, num_penalised = penalised.shape
    if num_penalised <= num_samples:
        gram_matrix = pixel_gram(penalised, codes) - y_on_basis.mT @ y_on_basis  # Y^T Π Y
        rhs = penalised.mT @ targets - y_on_basis.mT @ t_on_basis  # Y^T Π T
        coef_penalised = psd_solve(gram_matrix, rhs, ridge)
    else:
        outer = pixel_gram(penalised, codes, outer=True)  # Y Y^T (N, N)
        outer_u = outer @ basis
        kernel = (outer - basis @ outer_u.mT - outer_u @ basis.mT
                  + basis @ (basis.mT @ outer_u) @ basis.mT)  # Π Y Y^T Π
        projected_targets = targets - basis @ t_on_basis  # Π T
        dual = psd_solve(kernel, projected_targets, ridge)
        dual = dual - basis @ (basis.mT @ dual)  # Π c
        coef_penalised = penalised.mT @ dual
    remainder = targets - penalised @ coef_penalised
    coef_free = torch.linalg.pinv(free) @ remainder if free.shape[1] else remainder.new_zeros(0, targets.shape[1])
    residual = remainder - free @ coef_free
    return PartialRidgeFit(free=coef_free, penalised=coef_penalised, residual=residual)
