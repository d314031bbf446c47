"""Exact closed-form solve of the unconstrained ridge problem (``l1 = 0``, no constraint)."""

from __future__ import annotations

from p2t_torch.errors import OptionError
from p2t_torch.regression import RegressionProblem, RegressionSolution, partial_ridge_lstsq


def solve_closed_form(problem: RegressionProblem) -> RegressionSolution:
    """Every free block unpenalised and the penalised ones ridge-penalised, by :func:`partial_ridge_lstsq`.

    With penalised blocks besides the pixels, their Gram is formed in float64 (the pixel part is then
    not the exact integer product of the codes).
    """
    if problem.has_l1 or problem.constraint is not None:
        raise OptionError("solver 'lstsq' solves only l1=0 without max_norm; use 'admm', 'fista' or 'cvxpy'")
    codes = problem.pixels.codes if not problem.penalised else None
    fit = partial_ridge_lstsq(problem.free_regressors(), problem.penalised_values(), problem.targets, problem.ridge,
                              codes=codes, penalty=problem.pixels.penalty,
                              gram=problem.pixels.gram_matrix if not problem.penalised else None)
    return problem.solution(problem.split(fit.free.mT, problem.blocks), fit.penalised.mT)


def warm_start(problem: RegressionProblem) -> RegressionSolution:
    """The closed form of the relaxed problem (no L1, no constraint), for iterative solvers to start from.

    When ``ridge = 0`` a tiny ridge (``1e-6`` of the mean squared pixel) keeps the solve a Cholesky
    factorisation instead of a pseudo-inverse by eigendecomposition: a start need not be exact, and
    on wide pixel data the eigendecomposition costs far more than the iterations it saves.
    """
    blocks = [problem.pixels, *problem.penalised]
    if all(block.ridge > 0 for block in blocks):  # every block keeps its own ridge: no pass over the data
        return solve_closed_form(problem.relaxed(l1=0.0))
    values = problem.penalised_values()
    tiny = 1e-6 * float(values.square().sum()) / values.shape[1] if values.numel() else 0.0
    return solve_closed_form(problem.relaxed(l1=0.0, ridge=tiny))  # the tiny ridge only where a block has none
