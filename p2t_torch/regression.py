"""The regression every observer poses, as named blocks, its objective, and the exact partial-ridge solve.

Rows are samples (one per step of every trajectory). An observer poses

    minimise   sum_k ||sum_b C_b z_{b,k} + L y_k - t_k||^2 + l1 ||L||_1 + ridge ||L||_F^2
    subject to ||P^{1/2} M P^{-1/2}||_2 <= r,   M = C_c - sum_{b in feedback} C_b K_b   (optional)

with named free regressor blocks ``z_b`` (coefficients ``C_b``, unpenalised), the pixel block ``y``
(coefficient ``L``, penalised, constant pixels already screened out), optional further penalised blocks
``w_j`` (coefficients ``D_j``, each with its own ``l1_j ||D_j||_1 + ridge_j ||D_j||_F^2``, for instance
a Koopman observer's dynamics) and targets ``t``. The optional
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
from p2t_torch.linalg import code_product, orthonormal_range, psd_solve, transposed_product
from p2t_torch.pixels import LEVELS, centred_gram, code_column_sums, pixel_gram


@dataclass
class Regressors:
    """A free block: ``values (N, k)`` whose coefficient ``(t, k)`` is fitted without penalty."""

    name: str
    values: torch.Tensor


@dataclass
class PixelBlock:
    """The penalised pixel block: ``values (N, q)`` intensities of the kept pixels, and their ``uint8``
    ``codes`` (``values = codes / 255``) when the images came as ``uint8``: Grams are then exact integers.
    ``penalty``: an optional PSD ``R (q, q)`` adding ``tr(L R Lᵀ)`` (a marginalised disturbance's summed
    covariance, :mod:`p2t_torch.robust`; only the closed form takes it); ``gram_matrix``: ``YᵀY`` when it is
    known already (derived exactly by :mod:`p2t_torch.robust`), so the solve does not form it again."""

    values: torch.Tensor
    codes: torch.Tensor | None = None
    l1: float = 0.0
    ridge: float = 0.0
    penalty: torch.Tensor | None = None
    gram_matrix: torch.Tensor | None = None

    def gram(self, *, outer: bool = False) -> torch.Tensor:
        """``Y^T Y (q, q)``, or ``Y Y^T (N, N)`` with ``outer``; exact integer products from ``codes``."""
        if not outer and self.gram_matrix is not None:
            return self.gram_matrix
        return pixel_gram(self.values, self.codes, outer=outer)


@dataclass
class Penalised:
    """A penalised non-pixel block: ``values (N, k)``, coefficient ``(t, k)`` with ``l1 ||.||_1 + ridge ||.||_F^2``.

    The iterative solvers need ``l1 > 0`` on such a block (a block without L1 is a free block, or a ridge
    block for the closed form, which takes ``l1 = 0`` everywhere).
    """

    name: str
    values: torch.Tensor
    l1: float = 0.0
    ridge: float = 0.0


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
    penalised: list[Penalised] = field(default_factory=list)

    def __post_init__(self):
        names = [block.name for block in self.blocks] + [block.name for block in self.penalised]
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
    def l1(self) -> float | torch.Tensor:
        """The L1 weight of every penalised column: a float when all blocks share one, else ``(q̂,)``."""
        return self._weights("l1")

    @property
    def ridge(self) -> float | torch.Tensor:
        """The ridge weight of every penalised column: a float when all blocks share one, else ``(q̂,)``."""
        return self._weights("ridge")

    @property
    def has_l1(self) -> bool:
        """Whether any penalised block carries an L1 term."""
        return self.pixels.l1 > 0 or any(block.l1 > 0 for block in self.penalised)

    def _weights(self, kind: str) -> float | torch.Tensor:
        values = [getattr(block, kind) for block in self.penalised] + [getattr(self.pixels, kind)]
        if all(value == values[-1] for value in values):
            return values[-1]
        widths = [block.values.shape[1] for block in self.penalised] + [self.pixels.values.shape[1]]
        like = self.targets
        return torch.cat([like.new_full((width,), float(value)) for value, width in zip(values, widths, strict=True)])

    def penalised_values(self) -> torch.Tensor:
        """``Ŷ = [w_1 .. w_j, y] (N, q̂)``: the penalised blocks side by side, pixels last (``y`` itself if alone)."""
        if not self.penalised:
            return self.pixels.values
        return torch.cat([*(block.values for block in self.penalised), self.pixels.values], dim=1)

    def penalised_gram(self, *, outer: bool = False) -> torch.Tensor:
        """``Ŷ^T Ŷ`` (or ``Ŷ Ŷ^T`` with ``outer``); the pixel part exactly from ``uint8`` codes."""
        if not self.penalised:
            return self.pixels.gram(outer=outer)
        others = torch.cat([block.values for block in self.penalised], dim=1)
        pixels = self.pixels.values
        if outer:
            return self.pixels.gram(outer=True) + others @ others.mT
        cross = others.mT @ pixels
        top = torch.cat([others.mT @ others, cross], dim=1)
        return torch.cat([top, torch.cat([cross.mT, self.pixels.gram()], dim=1)], dim=0)

    def penalised_coefficient(self, solution: RegressionSolution) -> torch.Tensor:
        """The penalised coefficients of ``solution`` side by side, ``(t, q̂)``, in :meth:`penalised_values`' order."""
        if not self.penalised:
            return solution.pixels
        return torch.cat([*(solution.coefficients[block.name] for block in self.penalised), solution.pixels], dim=1)

    def penalised_slices(self) -> list[tuple[slice, float]]:
        """Each penalised block's columns in :meth:`penalised_values` and its ridge weight, pixels last."""
        slices, start = [], 0
        for block in [*self.penalised, self.pixels]:
            width = block.values.shape[1]
            slices.append((slice(start, start + width), float(block.ridge)))
            start += width
        return slices

    def solution(self, free: dict[str, torch.Tensor], penalised: torch.Tensor, **facts) -> RegressionSolution:
        """A :class:`RegressionSolution` from free coefficients by name and the penalised ``(t, q̂)``."""
        coefficients = dict(free)
        start = 0
        for block in self.penalised:
            width = block.values.shape[1]
            coefficients[block.name] = penalised[:, start:start + width]
            start += width
        return RegressionSolution(coefficients=coefficients, pixels=penalised[:, start:], **facts)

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
        """The :meth:`free_blocks` side by side, ``(N, f)`` (``f = 0`` when every block is penalised)."""
        blocks = self.free_blocks()
        if not blocks:
            return self.targets.new_zeros(self.num_samples, 0)
        return torch.cat([block.values for block in blocks], dim=1)

    def constrained_regressors(self) -> torch.Tensor:
        """``x_c (N, t)``, the constrained block's regressors (a constraint must be set)."""
        return self.block(self.constraint.block).values

    def relaxed(self, *, l1: float | None = None, ridge: float | None = None) -> RegressionProblem:
        """The same problem without the constraint; ``l1`` / ``ridge`` replace every penalised block's, and a
        ``ridge`` applies only where a block has none (a warm start keeps the blocks' own ridges)."""
        def changed(block):
            changes = {} if l1 is None else {"l1": l1}
            if ridge is not None and block.ridge == 0:
                changes["ridge"] = ridge
            return dataclasses.replace(block, **changes)

        return RegressionProblem(targets=self.targets, blocks=self.blocks, pixels=changed(self.pixels),
                                 constraint=None, penalised=[changed(block) for block in self.penalised])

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
    path: str = ""  # the route the solver took (p2t_torch.solvers.paths), set by solve()

    def constrained_matrix(self, problem: RegressionProblem) -> torch.Tensor:
        """``M = C_c - sum_b C_b K_b`` of ``problem``'s constraint."""
        constraint = problem.constraint
        matrix = self.coefficients[constraint.block]
        for name, gain in constraint.feedback.items():
            matrix = matrix - self.coefficients[name] @ gain
        return matrix


def with_constrained(problem: RegressionProblem, matrix: torch.Tensor, free: dict[str, torch.Tensor],
                     pixels: torch.Tensor, **facts) -> RegressionSolution:
    """The solution whose constrained block's coefficient is ``M + sum_b C_b K_b`` for the constrained ``matrix``;
    ``pixels`` is the whole penalised coefficient ``(t, q̂)``."""
    constraint = problem.constraint
    constrained = matrix
    for name, gain in constraint.feedback.items():
        constrained = constrained + free[name] @ gain
    coefficients = {block.name: constrained if block.name == constraint.block else free[block.name]
                    for block in problem.blocks}
    return problem.solution(coefficients, pixels, **facts)


def predict(problem: RegressionProblem, solution: RegressionSolution) -> torch.Tensor:
    """One-step predictions ``sum_b z_b C_b^T + Y L^T (+ sum_j w_j D_j^T)``, shape ``(N, t)``."""
    prediction = problem.pixels.values @ solution.pixels.mT
    for block in [*problem.blocks, *problem.penalised]:
        prediction = prediction + block.values @ solution.coefficients[block.name].mT
    return prediction


def objective(problem: RegressionProblem, solution: RegressionSolution) -> float:
    """The regression objective (sum of squares + each penalised block's ``l1 ||.||_1 + ridge ||.||_F^2``)."""
    residual = predict(problem, solution) - problem.targets
    pixels = problem.pixels
    value = (residual.square().sum() + pixels.l1 * solution.pixels.abs().sum()
             + pixels.ridge * solution.pixels.square().sum())
    if pixels.penalty is not None:
        value = value + ((solution.pixels @ pixels.penalty) * solution.pixels).sum()
    for block in problem.penalised:
        coefficient = solution.coefficients[block.name]
        value = value + block.l1 * coefficient.abs().sum() + block.ridge * coefficient.square().sum()
    return float(value)


def constant_column(free: torch.Tensor) -> int | None:
    """The first column of ``free (N, f)`` that holds one non-zero value in every row (an offset's), or ``None``."""
    if free.shape[0] == 0 or free.shape[1] == 0:
        return None
    found = ((free == free[:1]).all(0) & (free[0] != 0)).nonzero()
    return int(found[0]) if found.numel() else None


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
                        ridge: float | torch.Tensor = 0.0, codes: torch.Tensor | None = None,
                        penalty: torch.Tensor | None = None, gram: torch.Tensor | None = None) -> PartialRidgeFit:
    """Exact ``min_{a,b} ||T - Z a - Y b||_F^2 + ridge ||b||_F^2`` with ``Z`` free and ``Y`` penalised.

    The free regressors are projected out first (Frisch-Waugh-Lovell, ``Π = I - U U^T`` with ``U`` an
    orthonormal basis of ``range(Z)``); ``b`` is then solved in the smaller of the two Gram spaces,
    ``(Y^T Π Y + ridge I) b = Y^T Π T`` when ``p <= N`` or ``b = Y^T Π (Π Y Y^T Π + ridge I)^+ Π T``
    otherwise, so a wide problem never builds a ``p x p`` matrix. Where the problem is
    under-determined, ``b`` is the minimum-norm solution and ``a`` the least-squares fit given ``b``.
    With ``codes`` and a constant column in ``Z`` (an offset), the tall form centres instead: the pixel Gram
    exactly in integers (:func:`~p2t_torch.pixels.centred_gram`), the other free columns and ``T`` on their
    means, so no digits the frames share are lost to the projection.

    Args:
        free: ``Z``, shape ``(N, f)`` with ``f`` small.
        penalised: ``Y``, shape ``(N, p)``.
        targets: ``T``, shape ``(N, c)``.
        ridge: ``>= 0``; or one weight per penalised column ``(p,)`` (``ridge_j |b_j|^2``), solved in
            the ``p x p`` space unless every weight is ``> 0``, when the wide form uses
            ``b = D^{-1} Y^T Π (Π Y D^{-1} Y^T Π + I)^{-1} Π T``, ``D = diag(ridge)``.
        codes: ``uint8`` codes of ``Y`` (``Y = codes / 255``), for exact integer Grams; or ``None``.
        penalty: a PSD ``R (p', p')`` on the last ``p'`` penalised columns, adding ``tr(bᵀ R b)`` (solved in
            the ``p x p`` space).
        gram: ``YᵀY`` when already known (then not formed again).
    """
    num_samples, num_penalised = penalised.shape
    per_column = isinstance(ridge, torch.Tensor)
    tall = num_penalised <= num_samples or (per_column and not bool((ridge > 0).all())) or penalty is not None
    constant = constant_column(free) if tall and codes is not None else None
    if constant is not None:  # the constant projected out exactly (centred codes), the rest on centred data
        others = torch.cat([free[:, :constant], free[:, constant + 1:]], 1)
        basis = orthonormal_range(others - others.mean(0))
        centred_targets = targets - targets.mean(0)
    else:
        basis, centred_targets = orthonormal_range(free), targets  # U (N, r)
    # with codes, U^T Y and Y^T T to one rounding (code_product): sample sums' rounding would enter b amplified
    exact = constant is not None
    if exact:
        exact_products = code_product(codes, torch.cat([basis, centred_targets], 1)) / LEVELS
        y_on_basis, pixels_targets = exact_products[:, :basis.shape[1]].mT, exact_products[:, basis.shape[1]:]
    else:
        y_on_basis = basis.mT @ penalised  # U^T Y (r, p)
    t_on_basis = basis.mT @ centred_targets  # U^T T (r, c)
    if tall:
        pixels_gram = pixel_gram(penalised, codes) if gram is None else gram.clone()
        if exact:
            sums = code_column_sums(codes).to(pixels_gram.dtype) / LEVELS
            pixels_gram = centred_gram(pixels_gram, sums, num_samples, exact=True)
        gram_matrix = pixels_gram - y_on_basis.mT @ y_on_basis
        if penalty is not None:
            gram_matrix[-penalty.shape[0]:, -penalty.shape[1]:] += penalty.to(gram_matrix)
        if not exact:
            pixels_targets = transposed_product(penalised, centred_targets)
        rhs = pixels_targets - y_on_basis.mT @ t_on_basis  # Y^T Π T
        coef_penalised = psd_solve(gram_matrix, rhs, ridge)
    elif per_column:
        scaled = penalised / ridge  # Y D^{-1}
        kernel = projected_kernel(scaled @ penalised.mT, basis)  # Π Y D^{-1} Y^T Π
        projected_targets = targets - basis @ t_on_basis  # Π T
        dual = psd_solve(kernel, projected_targets, 1.0)
        dual = dual - basis @ (basis.mT @ dual)
        coef_penalised = transposed_product(scaled, dual)
    else:
        kernel = projected_kernel(pixel_gram(penalised, codes, outer=True), basis)  # Π Y Y^T Π
        projected_targets = targets - basis @ t_on_basis  # Π T
        dual = psd_solve(kernel, projected_targets, ridge)
        dual = dual - basis @ (basis.mT @ dual)  # Π c
        coef_penalised = transposed_product(penalised, dual)
    remainder = targets - penalised @ coef_penalised
    coef_free = torch.linalg.pinv(free) @ remainder if free.shape[1] else remainder.new_zeros(0, targets.shape[1])
    residual = remainder - free @ coef_free
    return PartialRidgeFit(free=coef_free, penalised=coef_penalised, residual=residual)
