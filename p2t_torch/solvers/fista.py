"""FISTA for the L1 (and spectral-norm constrained) observer regression, with a duality-gap stop.

Variables. With the constraint ``||P^{1/2} (A - B K) P^{-1/2}||_2 <= r`` the solver works in
``S = P^{1/2} (A - B K) P^{-1/2}``, where the feasible set is a plain spectral-norm ball and its
projection is exact (clip the singular values). Since ``A x + B u = M x + B (u + K x)`` with
``M = A - B K = P^{-1/2} S P^{1/2}``, the regressors of the free blocks ``B, d`` (and ``A`` when
unconstrained) are projected out exactly (Frisch-Waugh-Lovell) and FISTA iterates only on the
penalised blocks ``(S, L)``; the free blocks are recovered by least squares at the end.

Stopping. Every ``check_every`` iterations the Fenchel duality gap is evaluated from the residual,
rescaled to be dual feasible (``|grad_L|_inf <= l1``; the conjugate of the ball is ``r ||.||_*``).
It bounds the suboptimality, ``F(x) - F* <= gap``, and the solve stops once ``gap <= tol * F(x)``.
With ``l1 = 0``, ``L`` is eliminated in closed form and the iteration runs on ``S`` alone, stopped by
the Frank-Wolfe gap ``<grad, S> + r ||grad||_*``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import torch

from p2t_torch.linalg import orthonormal_range, project_spectral_ball, spd_power
from p2t_torch.regression import ObserverProblem, ObserverSolution, partial_ridge_lstsq
from p2t_torch.solvers.closed_form import ones_column, solve_closed_form


@dataclasses.dataclass
class _Metric:
    """The change of variables ``M = P^{-1/2} S P^{1/2}`` and its adjoint on gradients."""

    sqrt_weight: torch.Tensor  # P^{1/2}
    inv_sqrt_weight: torch.Tensor  # P^{-1/2}

    def to_dynamics(self, s: torch.Tensor) -> torch.Tensor:
        return self.inv_sqrt_weight @ s @ self.sqrt_weight

    def to_scaled(self, m: torch.Tensor) -> torch.Tensor:
        return self.sqrt_weight @ m @ self.inv_sqrt_weight

    def pull_back(self, grad_m: torch.Tensor) -> torch.Tensor:
        """Gradient in ``S`` from the gradient in ``M``: ``P^{-1/2} G P^{1/2}``."""
        return self.inv_sqrt_weight @ grad_m @ self.sqrt_weight


class _ProjectedDesign:
    """The quadratic ``||D theta^T - Π T||^2`` with ``D = Π W`` (free regressors projected out).

    Holds either the Gram ``D^T D (k, k)`` (when ``k <= N``) or ``W`` itself, so that
    ``apply(theta) = theta D^T D`` costs ``min(n k^2, 4 N k n)``.
    """

    def __init__(self, basis: torch.Tensor, regressors: torch.Tensor, targets: torch.Tensor):
        self.basis = basis
        self.regressors = regressors
        self.w_on_basis = basis.mT @ regressors  # U^T W (r, k)
        t_on_basis = basis.mT @ targets
        self.targets_sq = float(targets.square().sum() - t_on_basis.square().sum())  # ||Π T||^2
        self.cross = (regressors.mT @ targets - self.w_on_basis.mT @ t_on_basis).mT  # (D^T Π T)^T (n, k)
        num_samples, width = regressors.shape
        self.gram = None
        if width <= num_samples:
            self.gram = regressors.mT @ regressors - self.w_on_basis.mT @ self.w_on_basis

    def apply(self, theta: torch.Tensor) -> torch.Tensor:
        """``theta D^T D``, shape ``(n, k)``."""
        if self.gram is not None:
            return theta @ self.gram
        fitted = self.regressors @ theta.mT - self.basis @ (self.w_on_basis @ theta.mT)  # D theta^T
        return (self.regressors.mT @ fitted).mT  # D^T = W^T Π, and Π D theta^T = D theta^T


def _soft_threshold(values: torch.Tensor, threshold: float) -> torch.Tensor:
    return values.sign() * (values.abs() - threshold).clamp(min=0)


def _free_regressors(problem: ObserverProblem) -> torch.Tensor:
    """``[u + K x, 1]`` when constrained (``A = M + B K``), else ``[x, u, 1]``."""
    one = ones_column(problem.states)
    if problem.max_norm is not None:
        shifted_inputs = problem.inputs + problem.states @ problem.gain_or_zero().mT
        return torch.cat([shifted_inputs, one], dim=1)
    return torch.cat([problem.states, problem.inputs, one], dim=1)


def _recover_free_blocks(problem: ObserverProblem, dynamics: torch.Tensor | None,
                         gain_l: torch.Tensor, iterations: int, gap: float, converged: bool) -> ObserverSolution:
    """Least-squares ``B, d`` (and ``A`` when unconstrained) given the penalised blocks."""
    n, m = problem.state_dim, problem.input_dim
    remainder = problem.targets - problem.pixels @ gain_l.mT
    if dynamics is not None:
        remainder = remainder - problem.states @ dynamics.mT
    free = _free_regressors(problem)
    coef = (torch.linalg.pinv(free) @ remainder).mT  # (n, f)
    if dynamics is not None:
        b = coef[:, :m]
        a = dynamics + b @ problem.gain_or_zero()
        d = coef[:, m]
    else:
        a, b, d = coef[:, :n], coef[:, n:n + m], coef[:, n + m]
    return ObserverSolution(A=a, B=b, L=gain_l, d=d, iterations=iterations, gap=gap, converged=converged)


def _power_iteration(hessian, start: list[torch.Tensor], iterations: int = 200, rtol: float = 1e-5) -> float:
    """Largest eigenvalue of a PSD linear map on a list of blocks, by power iteration."""
    vector = start
    estimate = 0.0
    for _ in range(iterations):
        norm = math.sqrt(sum(float(v.square().sum()) for v in vector))
        if norm == 0:
            return 0.0
        vector = [v / norm for v in vector]
        image = hessian(vector)
        new_estimate = math.sqrt(sum(float(v.square().sum()) for v in image))
        vector = image
        if abs(new_estimate - estimate) <= rtol * new_estimate:
            return new_estimate
        estimate = new_estimate
    return estimate


def _floor(problem: ObserverProblem) -> float:
    """An absolute scale for the gap test: ``1e-12 ||T||_F^2``."""
    return 1e-12 * float(problem.targets.square().sum()) + 1e-300


def _metric_for(problem: ObserverProblem) -> _Metric:
    n = problem.state_dim
    weight = problem.weight
    if weight is None:
        eye = torch.eye(n, dtype=problem.states.dtype, device=problem.states.device)
        return _Metric(eye, eye)
    return _Metric(spd_power(weight, 0.5), spd_power(weight, -0.5))


def solve_fista(problem: ObserverProblem, *, tol: float = 1e-6, max_iter: int = 20000,
                check_every: int = 10) -> ObserverSolution:
    """Solve ``problem`` to a relative duality gap ``tol``, warm-started from the closed form."""
    warm = solve_closed_form(dataclasses.replace(problem, l1=0.0, max_norm=None))
    constrained = problem.max_norm is not None
    if problem.l1 == 0 and not constrained:
        return dataclasses.replace(warm, gap=0.0)
    metric = _metric_for(problem)
    if problem.l1 == 0:
        return _solve_ball_only(problem, metric, warm, tol, max_iter, check_every)
    return _solve_l1(problem, metric, warm, tol, max_iter, check_every)


def _fista_loop(gradient, prox, gap, start: list[torch.Tensor], lipschitz: float, tol: float,
                max_iter: int, check_every: int, floor: float) -> tuple[list[torch.Tensor], int, float, bool]:
    """Accelerated proximal gradient with gradient-based adaptive restart (O'Donoghue & Candes).

    ``gradient(blocks)``, ``prox(blocks, step)`` and ``gap(blocks) -> (primal, gap)`` act on lists of
    tensors; ``floor`` keeps the relative test meaningful when the optimum is (near) zero. Returns the
    iterate, the iteration count, its gap and whether ``gap <= tol * max(primal, floor)``.
    """
    step = 1.0 / lipschitz
    current = prox(start, step)
    extrapolated = current
    momentum = 1.0
    primal, current_gap = gap(current)
    iteration = 0
    while current_gap > tol * max(primal, floor) and iteration < max_iter:
        iteration += 1
        grads = gradient(extrapolated)
        following = prox([v - step * g for v, g in zip(extrapolated, grads, strict=True)], step)
        restart = sum(float(((e - f) * (f - c)).sum())
                      for e, f, c in zip(extrapolated, following, current, strict=True)) > 0
        if restart:
            momentum, extrapolated = 1.0, following
        else:
            next_momentum = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * momentum * momentum))
            beta = (momentum - 1.0) / next_momentum
            extrapolated = [f + beta * (f - c) for f, c in zip(following, current, strict=True)]
            momentum = next_momentum
        current = following
        if iteration % check_every == 0 or iteration == max_iter:
            primal, current_gap = gap(current)
    converged = current_gap <= tol * max(primal, floor)
    if not converged:
        warnings.warn(f"fista: stopped after {iteration} iterations with relative duality gap "
                      f"{current_gap / max(primal, floor):.2e} > tol={tol:.1e}", RuntimeWarning, stacklevel=3)
    return current, iteration, current_gap, converged


def _solve_l1(problem, metric, warm, tol, max_iter, check_every) -> ObserverSolution:
    constrained = problem.max_norm is not None
    n = problem.state_dim
    k_state = n if constrained else 0
    radius = problem.max_norm if constrained else 0.0
    basis = orthonormal_range(_free_regressors(problem))
    regressors = torch.cat([problem.states, problem.pixels], dim=1) if constrained else problem.pixels
    design = _ProjectedDesign(basis, regressors, problem.targets)
    l1, ridge = problem.l1, problem.ridge

    def to_theta(blocks):
        return torch.cat([metric.to_dynamics(blocks[0]), blocks[1]], dim=1) if constrained else blocks[0]

    def split(theta_grad, gain_l):
        grad_l = theta_grad[:, k_state:] + 2.0 * ridge * gain_l
        if constrained:
            return [metric.pull_back(theta_grad[:, :k_state]), grad_l]
        return [grad_l]

    def gradient(blocks):
        return split(2.0 * (design.apply(to_theta(blocks)) - design.cross), blocks[-1])

    def hessian(blocks):
        return split(2.0 * design.apply(to_theta(blocks)), blocks[-1])

    def prox(blocks, step):
        gain_l = _soft_threshold(blocks[-1], step * l1)
        return [project_spectral_ball(blocks[0], radius), gain_l] if constrained else [gain_l]

    def gap(blocks):
        theta = to_theta(blocks)
        gain_l = blocks[-1]
        applied = design.apply(theta)
        linear = float((theta * design.cross).sum())
        smooth = float((theta * applied).sum()) - 2 * linear + design.targets_sq + ridge * float(gain_l.square().sum())
        primal = smooth + l1 * float(gain_l.abs().sum())
        grads = split(2.0 * (applied - design.cross), gain_l)
        ball_term = radius * float(torch.linalg.matrix_norm(grads[0], ord="nuc")) if constrained else 0.0
        slope = 2.0 * (linear - design.targets_sq) + ball_term
        grad_inf = float(grads[-1].abs().max()) if grads[-1].numel() else 0.0
        alpha_max = l1 / grad_inf if grad_inf > 0 else math.inf
        alpha = -slope / (2.0 * smooth) if smooth > 0 else alpha_max
        alpha = min(max(alpha, 0.0), alpha_max)
        dual = -alpha * slope - alpha * alpha * smooth
        return primal, max(primal - dual, 0.0)

    start = [warm.L]
    if constrained:
        start = [metric.to_scaled(warm.A - warm.B @ problem.gain_or_zero()), warm.L]
    generator = torch.Generator(device="cpu").manual_seed(0)
    probe = [torch.randn(v.shape, generator=generator, dtype=v.dtype).to(v.device) for v in start]
    lipschitz = 1.05 * _power_iteration(hessian, probe) + 1e-12
    blocks, iterations, final_gap, converged = _fista_loop(gradient, prox, gap, start, lipschitz, tol,
                                                           max_iter, check_every, _floor(problem))
    dynamics = metric.to_dynamics(blocks[0]) if constrained else None
    return _recover_free_blocks(problem, dynamics, blocks[-1], iterations, final_gap, converged)


def _solve_ball_only(problem, metric, warm, tol, max_iter, check_every) -> ObserverSolution:
    """``l1 = 0`` with the constraint: eliminate ``L, B, d`` exactly, iterate on ``S (n, n)`` only.

    For fixed ``M`` the best ``L, B, d`` leave the residual ``Q (T - X M^T)`` with ``Q`` the
    (symmetric) residual map of :func:`partial_ridge_lstsq`, so the objective in ``M`` is
    ``f(M) = <T, QT> - 2 <M, T^T Q X> + <M X^T Q X, M>``.
    """
    n = problem.state_dim
    radius = problem.max_norm
    states, targets = problem.states, problem.targets
    free = _free_regressors(problem)
    residuals = partial_ridge_lstsq(free, problem.pixels, torch.cat([targets, states], dim=1),
                                    problem.ridge).residual
    q_targets, q_states = residuals[:, :n], residuals[:, n:]
    gram = states.mT @ q_states
    gram = 0.5 * (gram + gram.mT)  # X^T Q X
    cross = targets.mT @ q_states  # T^T Q X
    constant = float((targets * q_targets).sum())  # <T, Q T>

    def gradient(blocks):
        return [metric.pull_back(2.0 * (metric.to_dynamics(blocks[0]) @ gram - cross))]

    def prox(blocks, step):
        return [project_spectral_ball(blocks[0], radius)]

    def gap(blocks):
        m = metric.to_dynamics(blocks[0])
        primal = constant - 2 * float((m * cross).sum()) + float((m @ gram * m).sum())
        grad_s = gradient(blocks)[0]
        frank_wolfe = float((grad_s * blocks[0]).sum()) + radius * float(torch.linalg.matrix_norm(grad_s, ord="nuc"))
        return primal, max(frank_wolfe, 0.0)

    # Hessian 2 (P^{1/2} G P^{1/2}) (x) P^{-1}: its largest eigenvalue is the product of the two.
    scaled_gram = metric.sqrt_weight @ gram @ metric.sqrt_weight
    inverse_weight = metric.inv_sqrt_weight @ metric.inv_sqrt_weight
    largest = float(torch.linalg.eigvalsh(scaled_gram).max()) * float(torch.linalg.eigvalsh(inverse_weight).max())
    lipschitz = max(2.0 * largest, 1e-12)
    start = [metric.to_scaled(warm.A - warm.B @ problem.gain_or_zero())]
    blocks, iterations, final_gap, converged = _fista_loop(gradient, prox, gap, start, lipschitz, tol,
                                                           max_iter, check_every, _floor(problem))
    dynamics = metric.to_dynamics(blocks[0])
    rest = partial_ridge_lstsq(free, problem.pixels, targets - states @ dynamics.mT, problem.ridge)
    m_dim = problem.input_dim
    b = rest.free[:m_dim].mT
    return ObserverSolution(A=dynamics + b @ problem.gain_or_zero(), B=b, L=rest.penalised.mT,
                            d=rest.free[m_dim], iterations=iterations, gap=final_gap, converged=converged)
