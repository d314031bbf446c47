"""``l1 = 0`` with the ball constraint: every block but ``S`` eliminated exactly, FISTA on ``S (n, n)`` alone.

Stopped by the Frank-Wolfe gap ``<grad, S> + r ||grad||_*``. Shared by ADMM and FISTA (both dispatch here).
"""

from __future__ import annotations

import torch

from p2t_torch.linalg import project_spectral_ball
from p2t_torch.regression import RegressionProblem, RegressionSolution, partial_ridge_lstsq, with_constrained
from p2t_torch.solvers.iteration import Blocks, fista_loop
from p2t_torch.solvers.reduced import Metric


def solve_ball_only(problem: RegressionProblem, warm: RegressionSolution, *, tol: float = 1e-3,
                    max_iter: int = 20000, check_every: int = 10) -> RegressionSolution:
    """``l1 = 0`` with the constraint: eliminate ``L`` and the free blocks exactly, iterate on ``S (n, n)`` only.

    For fixed ``M`` the best ``L`` and free coefficients leave the residual ``Q (T - X M^T)``, ``Q`` the
    symmetric residual map of :func:`partial_ridge_lstsq`, so
    ``f(M) = <T, QT> - 2 <M, T^T Q X> + <M X^T Q X, M>``.
    """
    n = problem.target_dim
    radius = float(problem.constraint.radius)
    metric = Metric.of(problem)
    states, targets = problem.constrained_regressors(), problem.targets
    free = problem.free_regressors()
    pixels = problem.penalised_values()
    residuals = partial_ridge_lstsq(free, pixels, torch.cat([targets, states], dim=1), problem.ridge).residual
    q_targets, q_states = residuals[:, :n], residuals[:, n:]
    gram = states.mT @ q_states
    gram = 0.5 * (gram + gram.mT)  # X^T Q X
    cross = targets.mT @ q_states  # T^T Q X
    constant = float((targets * q_targets).sum())  # <T, Q T>

    def gradient(blocks: Blocks) -> Blocks:
        return (metric.pull_back(2.0 * (metric.to_dynamics(blocks[0]) @ gram - cross)),)

    def primal_and_gap(blocks: Blocks) -> tuple[float, float]:
        m = metric.to_dynamics(blocks[0])
        primal = constant - 2 * float((m * cross).sum()) + float((m @ gram * m).sum())
        grad_s = gradient(blocks)[0]
        frank_wolfe = float((grad_s * blocks[0]).sum()) + radius * float(torch.linalg.matrix_norm(grad_s, ord="nuc"))
        return primal, max(frank_wolfe, 0.0)

    # Hessian 2 (P^{1/2} G P^{1/2}) (x) P^{-1}: its largest eigenvalue is the product of the two.
    scaled_gram = metric.sqrt_weight @ gram @ metric.sqrt_weight
    inverse_weight = metric.inv_sqrt_weight @ metric.inv_sqrt_weight
    largest = float(torch.linalg.eigvalsh(scaled_gram).max()) * float(torch.linalg.eigvalsh(inverse_weight).max())
    start = (metric.to_scaled(warm.constrained_matrix(problem)),)
    blocks, iterations, gap, converged = fista_loop(
        gradient=gradient, prox=lambda b, step: (project_spectral_ball(b[0], radius),),
        primal_and_gap=primal_and_gap, start=start, lipschitz=max(2.0 * largest, 1e-12), tol=tol,
        max_iter=max_iter, check_every=check_every, floor=1e-12 * float(targets.square().sum()) + 1e-300)
    dynamics = metric.to_dynamics(blocks[0])
    rest = partial_ridge_lstsq(free, pixels, targets - states @ dynamics.mT, problem.ridge)
    free_coefficients = problem.split(rest.free.mT, problem.free_blocks())
    return with_constrained(problem, dynamics, free_coefficients, rest.penalised.mT, iterations=iterations, gap=gap,
                            converged=converged)
