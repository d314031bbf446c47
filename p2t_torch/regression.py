"""The regression every observer poses, as named blocks, its objective, and the exact partial-ridge solve.

Rows are samples (one per step of every trajectory). An observer poses

    minimise   sum_k ||sum_b C_b z_{b,k} + L y_k - t_k||^2 + l1 ||L||_1 + ridge ||L||_F^2
    subject to ||P^{1/2} M P^{-1/2}||_2 <= r,   M = C_c - sum_{b in feedback} C_b K_b   (optional)

with named free regressor blocks ``z_b`` (coefficients ``C_b``, unpenalised), the pixel block ``y``
(coefficient ``L``, penalised, constant pixels already screened out) and targets ``t``. The optional
ball constrains one square block ``c`` *less the feedback* through other blocks: the linear observer's
``A - B K`` is the block ``"states"`` less ``"inputs"`` times ``K``. Solvers know only these blocks;
each observer maps its own matrices in and out (:mod:`p2t_torch.observers.linear`).

The loss is the plain sum of squares over samples and target components (not a mean), as in the paper
and the authors' code, so their ``l1`` values carry over.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch

from p2t_torch.errors import OptionError
from p2t_torch.linalg import orthonormal_range, psd_solve
from p2t_torch.pixels import pixel_gram


@dataclass
class Regressors:
    """A free block: ``values (N, k)`` whose coefficient ``(t, k)`` is fitted without penalty."""

    name: str
    values: torch.Tensor


@dataclass
class PixelBlock:
    """The penalised pixel block: ``values (N, q)`` intensities of the kept pixels, and their ``uint8``
    ``codes`` (``values = codes / 255``) when the images came as ``uint8``: Grams are then exact integers."""

    values: torch.Tensor
    codes: torch.Tensor | None = None
    l1: float = 0.0
    ridge: float = 0.0

    def gram(self, *, outer: bool = False) -> torch.Tensor:
        """``Y^T Y (q, q)``, or ``Y Y^T (N, N)`` with ``outer``; exact integer products from ``codes``."""
        return pixel_gram(self.values, self.codes, outer=outer)


@dataclass
class BallConstraint:
    """``||P^{1/2} M P^{-1/2}||_2 <= radius`` with ``M = C_block - sum_b C_b K_b`` (square, ``t x t``).

    Attributes:
        block: the name of the constrained free block (its width must equal the targets').
        radius: ``r > 0``.
        weight: ``P (t, t)`` positive definite, or ``None`` for ``I``.
        feedback: ``{name: K_b (k_b, t)}``: blocks whose coefficients feed back through ``M``.
    """

    block: str
    radius: float
    weight: torch.Tensor | None = None
    feedback: dict[str, torch.Tensor] = field(default_factory=dict)


@dataclass
class RegressionProblem:
    """Targets ``(N, t)``, ordered free blocks, the pixel block and an optional ball constraint."""

    targets: torch.Tensor
    blocks: list[Regressors]
    pixels: PixelBlock
    constraint: BallConstraint | None = None

    def __post_init__(self):
        names = [block.name for block in self.blocks]
        if len(set(names)) != len(names):
            raise OptionError(f"blocks: names must be unique, found {names}")
        if self.constraint is not None:
            for name in (self.constraint.block, *self.constraint.feedback):
                if name not in names:
                    raise OptionError(f"constraint: no block named {name!r}; blocks are {names}")
            if self.block(self.constraint.block).values.shape[1] != self.target_dim:
                raise OptionError(f"constraint: block {self.constraint.block!r} must be as wide as the targets "
                                  f"({self.target_dim}) for a square M")

    @property
    def num_samples(self) -> int:
        return self.targets.shape[0]

    @property
    def target_dim(self) -> int:
        return self.targets.shape[1]

    @property
    def l1(self) -> float:
        return self.pixels.l1

    @property
    def ridge(self) -> float:
        return self.pixels.ridge

    def block(self, name: str) -> Regressors:
        return next(block for block in self.blocks if block.name == name)

    def free_blocks(self) -> list[Regressors]:
        """The blocks fitted by least squares given the rest: all of them, or all but the constrained one,
        each shifted by its feedback: ``z_b + x_c K_b^T``, since ``C_c x_c + C_b z_b = M x_c + C_b (z_b + K_b x_c)``
        for ``M = C_c - C_b K_b``."""
        if self.constraint is None:
            return self.blocks
        constrained = self.block(self.constraint.block).values
        shifted = []
        for block in self.blocks:
            if block.name == self.constraint.block:
                continue
            gain = self.constraint.feedback.get(block.name)
            shifted.append(block if gain is None else Regressors(block.name, block.values + constrained @ gain.mT))
        return shifted

    def free_regressors(self) -> torch.Tensor:
        """The :meth:`free_blocks` side by side, ``(N, f)``."""
        return torch.cat([block.values for block in self.free_blocks()], dim=1)

    def constrained_regressors(self) -> torch.Tensor:
        """``x_c (N, t)``, the constrained block's regressors (a constraint must be set)."""
        return self.block(self.constraint.block).values

    def relaxed(self, **pixel_changes) -> RegressionProblem:
        """The same problem without the constraint (and with ``pixel_changes``, e.g. ``l1=0``)."""
        return RegressionProblem(targets=self.targets, blocks=self.blocks,
                                 pixels=dataclasses.replace(self.pixels, **pixel_changes), constraint=None)

    def split(self, coefficients: torch.Tensor, blocks: list[Regressors]) -> dict[str, torch.Tensor]:
        """``{name: (t, k_b)}`` from the stacked coefficients ``(t, sum k_b)`` of ``blocks``, in order."""
        parts, start = {}, 0
        for block in blocks:
            width = block.values.shape[1]
            parts[block.name] = coefficients[:, start:start + width]
            start += width
        return parts


@dataclass
class RegressionSolution:
    """Fitted coefficients: ``{block name: (t, k_b)}`` for every free block, ``pixels (t, q)``, solve facts."""

    coefficients: dict[str, torch.Tensor]
    pixels: torch.Tensor
    iterations: int = 0
    gap: float | None = None
    converged: bool = True

    def constrained_matrix(self, problem: RegressionProblem) -> torch.Tensor:
        """``M = C_c - sum_b C_b K_b`` of ``problem``'s constraint."""
        constraint = problem.constraint
        matrix = self.coefficients[constraint.block]
        for name, gain in constraint.feedback.items():
            matrix = matrix - self.coefficients[name] @ gain
        return matrix


def with_constrained(problem: RegressionProblem, matrix: torch.Tensor, free: dict[str, torch.Tensor],
                     pixels: torch.Tensor, **facts) -> RegressionSolution:
    """The solution whose constrained block's coefficient is ``M + sum_b C_b K_b`` for the constrained ``matrix``."""
    constraint = problem.constraint
    constrained = matrix
    for name, gain in constraint.feedback.items():
        constrained = constrained + free[name] @ gain
    coefficients = {block.name: constrained if block.name == constraint.block else free[block.name]
                    for block in problem.blocks}
    return RegressionSolution(coefficients=coefficients, pixels=pixels, **facts)


def predict(problem: RegressionProblem, solution: RegressionSolution) -> torch.Tensor:
    """One-step predictions ``sum_b z_b C_b^T + Y L^T``, shape ``(N, t)``."""
    prediction = problem.pixels.values @ solution.pixels.mT
    for block in problem.blocks:
        prediction = prediction + block.values @ solution.coefficients[block.name].mT
    return prediction


def objective(problem: RegressionProblem, solution: RegressionSolution) -> float:
    """The regression objective (sum of squares + ``l1 ||L||_1`` + ``ridge ||L||_F^2``) at ``solution``."""
    residual = predict(problem, solution) - problem.targets
    return float(residual.square().sum() + problem.l1 * solution.pixels.abs().sum()
                 + problem.ridge * solution.pixels.square().sum())


def projected_kernel(outer: torch.Tensor, basis: torch.Tensor) -> torch.Tensor:
    """``Π K Π (N, N)`` for ``K = outer`` (e.g. ``Y Y^T``) and ``Π = I - U U^T``, ``U = basis (N, r)``."""
    outer_u = outer @ basis
    return outer - basis @ outer_u.mT - outer_u @ basis.mT + basis @ (basis.mT @ outer_u) @ basis.mT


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
        kernel = projected_kernel(pixel_gram(penalised, codes, outer=True), basis)  # Π Y Y^T Π
        projected_targets = targets - basis @ t_on_basis  # Π T
        dual = psd_solve(kernel, projected_targets, ridge)
        dual = dual - basis @ (basis.mT @ dual)  # Π c
        coef_penalised = penalised.mT @ dual
    remainder = targets - penalised @ coef_penalised
    coef_free = torch.linalg.pinv(free) @ remainder if free.shape[1] else remainder.new_zeros(0, targets.shape[1])
    residual = remainder - free @ coef_free
    return PartialRidgeFit(free=coef_free, penalised=coef_penalised, residual=residual)
