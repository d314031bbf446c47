"""Exact closed-form solve of the unconstrained ridge problem (``l1 = 0``, no ``max_norm``)."""

from __future__ import annotations

import dataclasses

import torch

from p2t_torch.errors import OptionError
from p2t_torch.regression import ObserverProblem, ObserverSolution, partial_ridge_lstsq


def ones_column(like: torch.Tensor) -> torch.Tensor:
    """A column of ones, shape ``(N, 1)``, for the offset ``d``."""
    return like.new_ones(like.shape[0], 1)


def solve_closed_form(problem: ObserverProblem) -> ObserverSolution:
    """``[A B d]`` free and ``L`` ridge-penalised, by :func:`partial_ridge_lstsq`."""
    if problem.l1 != 0 or problem.max_norm is not None:
        raise OptionError("solver 'lstsq' solves only l1=0 without max_norm; use 'fista' or 'cvxpy'")
    n, m = problem.state_dim, problem.input_dim
    free = torch.cat([problem.states, problem.inputs, ones_column(problem.states)], dim=1)
    fit = partial_ridge_lstsq(free, problem.pixels, problem.targets, problem.ridge, codes=problem.pixel_codes)
    return ObserverSolution(A=fit.free[:n].mT, B=fit.free[n:n + m].mT, L=fit.penalised.mT, d=fit.free[n + m])


def warm_start(problem: ObserverProblem) -> ObserverSolution:
    """The closed form of the unconstrained problem, for iterative solvers to start from.

    When ``ridge = 0`` a tiny ridge (``1e-6`` of the mean squared pixel) keeps the solve a Cholesky
    factorisation instead of a pseudo-inverse by eigendecomposition: a start need not be exact, and
    on wide pixel data the eigendecomposition costs far more than the iterations it saves.
    """
    ridge = problem.ridge
    if ridge == 0 and problem.pixels.numel():
        ridge = 1e-6 * float(problem.pixels.square().sum()) / problem.pixels.shape[1]
    return solve_closed_form(dataclasses.replace(problem, l1=0.0, max_norm=None, ridge=ridge))
