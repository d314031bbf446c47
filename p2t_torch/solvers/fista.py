"""FISTA for the L1 (and spectral-norm constrained) observer regression, with a duality-gap stop.

Iterates on the penalised blocks ``(S, L)`` of :class:`~p2t_torch.solvers.reduced.ReducedProblem`
(gradient step, then the exact prox: clip the singular values of ``S``, soft-threshold ``L``), with
gradient-based adaptive restart, warm-started from the closed form. Every ``check_every`` iterations
the duality gap is evaluated, and the solve stops once ``gap <= tol * F``: ``F - F* <= gap``.

With ``l1 = 0`` and the constraint, :mod:`p2t_torch.solvers.ball_only` eliminates every block but
``S (n, n)`` in closed form and iterates on ``S`` alone.

First-order convergence depends on conditioning; on rendered images (nearly collinear pixels) it
can take many thousands of iterations: :mod:`p2t_torch.solvers.admm` handles those far better.
"""

from __future__ import annotations

import dataclasses

from p2t_torch.regression import RegressionProblem, RegressionSolution
from p2t_torch.solvers.ball_only import solve_ball_only
from p2t_torch.solvers.closed_form import solve_closed_form, warm_start
from p2t_torch.solvers.iteration import fista_loop
from p2t_torch.solvers.paths import exact_path, iterative_path
from p2t_torch.solvers.reduced import ReducedProblem


def solve_fista(problem: RegressionProblem, *, tol: float = 1e-3, max_iter: int = 20000,
                check_every: int = 10) -> RegressionSolution:
    """Solve ``problem`` to a relative duality gap ``tol``, warm-started from the closed form."""
    path = exact_path("fista", problem)
    if path == "fista/closed-form":
        return dataclasses.replace(solve_closed_form(problem), gap=0.0, path=path)
    warm = warm_start(problem)
    if path == "fista/ball-only":
        return dataclasses.replace(solve_ball_only(problem, warm, tol=tol, max_iter=max_iter,
                                                   check_every=check_every), path=path)
    reduced = ReducedProblem(problem)
    path = iterative_path("fista", problem, reduced)
    lipschitz = 1.05 * reduced.hessian_norm() + 1e-12
    blocks, iterations, gap, converged = fista_loop(
        gradient=lambda b: reduced.gradient(*b),
        prox=lambda b, step: reduced.prox(*b, step),
        primal_and_gap=lambda b: reduced.primal_and_gap(*b),
        start=reduced.start(warm), lipschitz=lipschitz, tol=tol, max_iter=max_iter,
        check_every=check_every, floor=reduced.floor())
    return dataclasses.replace(reduced.recover(*blocks, iterations=iterations, gap=gap, converged=converged), path=path)
