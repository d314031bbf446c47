"""Exact closed-form solve of the unconstrained ridge problem (``l1 = 0``, no constraint)."""

from __future__ import annotations

from p2t_torch.errors import OptionError
from p2t_torch.regression import RegressionProblem, RegressionSolution, partial_ridge_lstsq


def solve_closed_form(problem: RegressionProblem) -> RegressionSolution:
    """Every free block unpenalised and ``L`` ridge-penalised, by :func:`partial_ridge_lstsq`."""
    if problem.l1 != 0 or problem.constraint is not None:
        raise OptionError("solver 'lstsq' solves only l1=0 without max_norm; use 'admm', 'fista' or 'cvxpy'")
    fit = partial_ridge_lstsq(problem.free_regressors(), problem.pixels.values, problem.targets, problem.ridge,
                              codes=problem.pixels.codes)
    return RegressionSolution(coefficients=problem.split(fit.free.mT, problem.blocks), pixels=fit.penalised.mT)


def warm_start(problem: RegressionProblem) -> RegressionSolution:
    """The closed form of the relaxed problem (no L1, no constraint), for iterative solvers to start from.

    When ``ridge = 0`` a tiny ridge (``1e-6`` of the mean squared pixel) keeps the solve a Cholesky
    factorisation instead of a pseudo-inverse by eigendecomposition: a start need not be exact, and
    on wide pixel data the eigendecomposition costs far more than the iterations it saves.
    """
    ridge = problem.ridge
    pixels = problem.pixels.values
    if ridge == 0 and pixels.numel():
        ridge = 1e-6 * float(pixels.square().sum()) / pixels.shape[1]
    return solve_closed_form(problem.relaxed(l1=0.0, ridge=ridge))
