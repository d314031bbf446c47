"""FISTA for the L1 (and spectral-norm constrained) observer regression, with a duality-gap stop.

Iterates on the penalised blocks ``(S, L)`` of :class:`~p2t_torch.solvers.reduced.ReducedProblem`
(gradient step, then the exact prox: clip the singular values of ``S``, soft-threshold ``L``), with
gradient-based adaptive restart, warm-started from the closed form. Every ``check_every`` iterations
the duality gap is evaluated, and the solve stops once ``gap <= tol * F``: ``F - F* <= gap``.

With ``l1 = 0``, ``L, B, d`` are eliminated in closed form and the iteration runs on ``S (n, n)``
alone, stopped by the Frank-Wolfe gap ``<grad, S> + r ||grad||_*``.

First-order convergence depends on conditioning; on rendered images (nearly collinear pixels) it
can take many thousands of iterations: :mod:`p2t_torch.solvers.admm` handles those far better.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable

import torch

from p2t_torch.linalg import project_spectral_ball
from p2t_torch.regression import ObserverProblem, ObserverSolution, partial_ridge_lstsq
from p2t_torch.solvers.closed_form import solve_closed_form, warm_start
from p2t_torch.solvers.reduced import Metric, ReducedProblem, free_regressors

Blocks = tuple[torch.Tensor, ...]


def solve_fista(problem: ObserverProblem, *, tol: float = 1e-3, max_iter: int = 20000,
                check_every: int = 10) -> ObserverSolution:
    """Solve ``problem`` to a relative duality gap ``tol``, warm-started from the closed form."""
    if problem.l1 == 0 and problem.max_norm is None:
        return dataclasses.replace(solve_closed_form(problem), gap=0.0)
    warm = warm_start(problem)
    if problem.l1 == 0:
        return solve_ball_only(problem, warm, tol=tol, max_iter=max_iter, check_every=check_every)
    reduced = ReducedProblem(problem)
    lipschitz = 1.05 * reduced.hessian_norm() + 1e-12
    blocks, iterations, gap, converged = fista_loop(
        gradient=lambda b: reduced.gradient(*b),
        prox=lambda b, step: reduced.prox(*b, step),
        primal_and_gap=lambda b: reduced.primal_and_gap(*b),
        start=reduced.start(warm), lipschitz=lipschitz, tol=tol, max_iter=max_iter,
        check_every=check_every, floor=reduced.floor())
    return reduced.recover(*blocks, iterations=iterations, gap=gap, converged=converged)


def fista_loop(*, gradient: Callable[[Blocks], Blocks], prox: Callable[[Blocks, float], Blocks],
               primal_and_gap: Callable[[Blocks], tuple[float, float]], start: Blocks, lipschitz: float,
               tol: float, max_iter: int, check_every: int, floor: float) -> tuple[Blocks, int, float, bool]:
    """Accelerated proximal gradient with gradient-based adaptive restart (O'Donoghue & Candes).

    The callables act on tuples of tensors; ``floor`` keeps the relative test meaningful when the
    optimum is (near) zero. Returns the iterate, the iteration count, its gap and whether
    ``gap <= tol * max(primal, floor)``.
    """
    step = 1.0 / lipschitz
    current = prox(start, step)
    extrapolated = current
    momentum = 1.0
    primal, gap = primal_and_gap(current)
    iteration = 0
    while gap > tol * max(primal, floor) and iteration < max_iter:
        iteration += 1
        grads = gradient(extrapolated)
        following = prox(tuple(v - step * g for v, g in zip(extrapolated, grads, strict=True)), step)
        restart = sum(float(((e - f) * (f - c)).sum())
                      for e, f, c in zip(extrapolated, following, current, strict=True)) > 0
        if restart:
            momentum, extrapolated = 1.0, following
        else:
            next_momentum = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * momentum * momentum))
            beta = (momentum - 1.0) / next_momentum
            extrapolated = tuple(f + beta * (f - c) for f, c in zip(following, current, strict=True))
            momentum = next_momentum
        current = following
        if iteration % check_every == 0 or iteration == max_iter:
            primal, gap = primal_and_gap(current)
    converged = gap <= tol * max(primal, floor)
    if not converged:
        warnings.warn(f"fista: stopped after {iteration} iterations with relative duality gap "
                      f"{gap / max(primal, floor):.2e} > tol={tol:.1e}", RuntimeWarning, stacklevel=3)
    return current, iteration, gap, converged


def solve_ball_only(problem: ObserverProblem, warm: ObserverSolution, *, tol: float = 1e-3,
                    max_iter: int = 20000, check_every: int = 10) -> ObserverSolution:
    """``l1 = 0`` with the constraint: eliminate ``L, B, d`` exactly, iterate on ``S (n, n)`` only.

    For fixed ``M`` the best ``L, B, d`` leave the residual ``Q (T - X M^T)``, ``Q`` the symmetric
    residual map of :func:`partial_ridge_lstsq`, so ``f(M) = <T, QT> - 2 <M, T^T Q X> + <M X^T Q X, M>``.
    """
    n = problem.state_dim
    radius = float(problem.max_norm)
    metric = Metric.of(problem)
    states, targets = problem.states, problem.targets
    free = free_regressors(problem)
    residuals = partial_ridge_lstsq(free, problem.pixels, torch.cat([targets, states], dim=1),
                                    problem.ridge).residual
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
    start = (metric.to_scaled(warm.A - warm.B @ problem.gain_or_zero()),)
    blocks, iterations, gap, converged = fista_loop(
        gradient=gradient, prox=lambda b, step: (project_spectral_ball(b[0], radius),),
        primal_and_gap=primal_and_gap, start=start, lipschitz=max(2.0 * largest, 1e-12), tol=tol,
        max_iter=max_iter, check_every=check_every, floor=1e-12 * float(targets.square().sum()) + 1e-300)
    dynamics = metric.to_dynamics(blocks[0])
    rest = partial_ridge_lstsq(free, problem.pixels, targets - states @ dynamics.mT, problem.ridge)
    m_dim = problem.input_dim
    b = rest.free[:m_dim].mT
    return ObserverSolution(A=dynamics + b @ problem.gain_or_zero(), B=b, L=rest.penalised.mT,
                            d=rest.free[m_dim], iterations=iterations, gap=gap, converged=converged)
