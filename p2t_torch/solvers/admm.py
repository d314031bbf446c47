"""ADMM for the L1 (and spectral-norm constrained) observer regression, with the duality-gap stop.

Splits ``F(S, L) = f(S, L) + g(S, L)`` of :class:`~p2t_torch.solvers.reduced.ReducedProblem` (``f`` the
least squares + ridge, ``g`` the L1 term and the ball) as ``min f(θ) + g(ψ)`` s.t. ``θ = ψ``, in the
scaled form with over-relaxation ``alpha`` (Boyd et al. 2011, §3.4.3)::

    θ ← argmin f(θ) + ρ/2 ||θ - ψ + w||^2      (one linear solve: exact, whatever the conditioning)
    ψ ← prox_{g/ρ}(alpha θ + (1 - alpha) ψ + w)  (clip singular values of S, soft-threshold L)
    w ← w + alpha θ + (1 - alpha) ψ_old - ψ

The θ-step factorises ``2 Y^T Π Y + τ I`` once per ``ρ`` (Cholesky of the Gram when it is small
enough, else Woodbury through ``N x N``); the ``S`` block is eliminated by a Schur complement and
solved in the joint eigenbasis of ``P^{-1}`` and ``P^{1/2} H_s P^{1/2}``. ``ρ`` adapts by residual
balancing. The iterate ``ψ`` is always feasible, and the solve stops once its duality gap is below
``tol * F(ψ)``: the same certificate as FISTA's. The fixed point ``v = α θ + (1 - α) ψ + w`` of the steps is
Anderson-accelerated (:mod:`~p2t_torch.solvers.anderson`; ``ψ = prox(v)``, so feasibility is kept).

On rendered images the pixel Gram is nearly singular, which slows gradient methods by orders of
magnitude; the exact θ-solve is what makes ADMM fast here (it is also what the paper's solver,
COSMO, does).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import torch

from p2t_torch.regression import RegressionProblem, RegressionSolution
from p2t_torch.solvers.anderson import AndersonAcceleration
from p2t_torch.solvers.ball_only import solve_ball_only
from p2t_torch.solvers.closed_form import solve_closed_form, warm_start
from p2t_torch.solvers.eigen_admm import solve_eigen_admm
from p2t_torch.solvers.paths import exact_path, iterative_path
from p2t_torch.solvers.reduced import ReducedProblem


def uses_before_inverse(size: int) -> int:
    """Solves with one ``ρ`` after which forming the explicit inverse of a ``size²`` system pays.

    Two triangular solves with the Cholesky factor cost a little more than one product with the
    inverse; forming the inverse costs ~``size³``. Measured here (4 rows, in isolation): at 2,509 px,
    2.1 vs 1.65 ms per solve and 124 ms for the inverse, a break-even of ~275 solves (``size² / 25000``);
    at 686 px, 0.22 vs 0.08 ms and 4.2 ms, but inside ADMM forming it at once was fastest (68 vs 76 ms
    a fit), so up to 1,024 it is formed at once. A count, not a timing: fits stay bit-reproducible.
    """
    return 0 if size <= 1024 else size * size // 25000


class _PixelSolve:
    """``v ↦ v (2 Y^T Π Y + τ I)^{-1}`` for rows ``v (c, q)``: the inverse of the Gram, or Woodbury via ``N x N``.

    Solves go through the Cholesky factor (two triangular solves) until it has served
    ``inverse_after`` of them (default :func:`uses_before_inverse`); then the inverse is formed once
    (``cholesky_inverse``) and applied by one multithreaded matrix product. ``None`` never forms it.
    Above 1,024 px the early ``ρ`` of ADMM's residual balancing (~10 steps each) never pay for one.
    (It stays float64: with ``ρ`` far below the Gram's largest eigenvalue, a float32 inverse was
    measured to stall the iteration.)
    """

    def __init__(self, reduced: ReducedProblem, tau: float | torch.Tensor, inverse_after: int | None | str = "auto"):
        self.reduced, self.tau, self.uses = reduced, tau, 0
        # A per-column tau (penalised blocks with their own ridges) in sample space: Woodbury with
        # D = diag(tau), through I + 2 Π Y D^{-1} Y^T Π.
        self.scaled = isinstance(tau, torch.Tensor) and reduced.gram_ll is None
        if self.scaled:
            system = 2.0 * reduced.scaled_sample_kernel(tau)
            system.diagonal().add_(1.0)
        else:
            system = 2.0 * (reduced.gram_ll if reduced.gram_ll is not None else reduced.sample_kernel())
            system.diagonal().add_(tau)
        self.inverse_after = uses_before_inverse(system.shape[0]) if inverse_after == "auto" else inverse_after
        self.factor = torch.linalg.cholesky(system)
        self.inverse: torch.Tensor | None = None

    def apply(self, rows: torch.Tensor) -> torch.Tensor:
        """``rows (c, k) ↦ rows system^{-1}`` (the system is symmetric)."""
        self.uses += 1
        if self.inverse is None and self.inverse_after is not None and self.uses > self.inverse_after:
            self.inverse = torch.cholesky_inverse(self.factor)
        if self.inverse is not None:
            return rows @ self.inverse
        # system^{-1} = F^{-T} F^{-1}; two triangular solves beat cholesky_solve (2.1 vs 15.8 ms at 2,509)
        lower = torch.linalg.solve_triangular(self.factor, rows.mT, upper=False)
        return torch.linalg.solve_triangular(self.factor.mT, lower, upper=True).mT

    def __call__(self, rows: torch.Tensor) -> torch.Tensor:
        if self.reduced.gram_ll is not None:
            return self.apply(rows)
        reduced = self.reduced
        if self.scaled:  # v D^{-1} - 2 ((Π Y D^{-1} v^T)^T (I + 2 K_D)^{-1}) Π Y D^{-1}
            scaled_rows = rows / self.tau
            inner = self.apply(reduced.project_pixels(scaled_rows).mT)
            inner = inner - (inner @ reduced.basis) @ reduced.basis.mT
            return scaled_rows - 2.0 * (inner @ reduced.pixels) / self.tau
        inner = self.apply(reduced.project_pixels(rows).mT)  # (Π Y v^T)^T (τ I + 2 Π Y Y^T Π)^{-1}
        inner = inner - (inner @ reduced.basis) @ reduced.basis.mT
        return (rows - 2.0 * inner @ reduced.pixels) / self.tau


class _ThetaStep:
    """Exact minimiser of ``f(S, L) + ρ/2 ||S - a||^2 + ρ/2 ||L - b||^2`` for a fixed ``ρ``.

    With ``τ = ρ + 2 ridge`` and ``R = (2 Y^T Π Y + τ I)^{-1}``: ``L = (2 C_L + ρ b) R - M E^T`` with
    ``E = 2 R Y^T Π X``; substituting, ``S`` solves ``2 P^{-1} S P^{1/2} H_s P^{1/2} + ρ S = rhs`` with
    the Schur complement ``H_s = X^T Π X - 2 X^T Π Y R Y^T Π X``.
    """

    def __init__(self, reduced: ReducedProblem, rho: float | torch.Tensor, inverse_after: int | None | str = "auto"):
        self.reduced, self.rho = reduced, rho  # a tensor: one ρ per penalised column (unconstrained only)
        self.solve_pixels = _PixelSolve(reduced, rho + 2.0 * reduced.ridge, inverse_after)
        if reduced.constrained:
            metric = reduced.metric
            self.coupling = 2.0 * self.solve_pixels(reduced.gram_lm.mT).mT  # E (q, n)
            schur = reduced.gram_mm - reduced.gram_lm.mT @ self.coupling
            schur = 0.5 * (schur + schur.mT)
            inverse_weight = metric.inv_sqrt_weight @ metric.inv_sqrt_weight
            self.left_values, self.left_vectors = torch.linalg.eigh(inverse_weight)
            scaled = metric.sqrt_weight @ schur @ metric.sqrt_weight
            self.right_values, self.right_vectors = torch.linalg.eigh(0.5 * (scaled + scaled.mT))
            self.scale = 2.0 * self.left_values.unsqueeze(1) * self.right_values.unsqueeze(0) + rho
            self.twice_cross_m = 2.0 * reduced.cross_m
        self.twice_cross_l = 2.0 * reduced.cross_l

    def __call__(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        reduced, rho = self.reduced, self.rho
        if isinstance(rho, torch.Tensor):
            return a, self.solve_pixels(self.twice_cross_l + rho * b)
        base_l = self.solve_pixels(torch.add(self.twice_cross_l, b, alpha=rho))  # L0 (n, q)
        if not reduced.constrained:
            return a, base_l
        metric = reduced.metric
        if metric.identity:  # P = I: fused products, and the left eigenbasis is the identity
            rhs = torch.addmm(torch.add(self.twice_cross_m, a, alpha=rho), base_l, reduced.gram_lm, alpha=-2.0)
            s = ((rhs @ self.right_vectors) / self.scale) @ self.right_vectors.mT
            return s, torch.addmm(base_l, s, self.coupling.mT, alpha=-1.0)
        offset = 2.0 * (base_l @ reduced.gram_lm - reduced.cross_m)  # g0 (n, n)
        rhs = rho * a - metric.pull_back(offset)
        rotated = self.left_vectors.mT @ rhs @ self.right_vectors
        s = self.left_vectors @ (rotated / self.scale) @ self.right_vectors.mT
        gain_l = base_l - metric.to_dynamics(s) @ self.coupling.mT
        return s, gain_l


def solve_admm(problem: RegressionProblem, *, tol: float = 1e-3, max_iter: int = 20000, check_every: int | None = None,
               rho: float | None = None, relaxation: float = 1.8, acceleration: int = 10) -> RegressionSolution:
    """Solve ``problem`` to a relative duality gap ``tol``, warm-started from a ridge closed form.

    Wide, unconstrained problems without ridge, where it pays, go to
    :func:`~p2t_torch.solvers.eigen_admm.solve_eigen_admm` (the same iteration in the eigenbasis of the
    sample kernel, one pass over the pixels a step). The warm start θ0 is the θ-step from zero with a tiny
    penalty (``1e-6`` of the mean squared pixel): the ridge solution of the reduced problem, from the same
    factorisation machinery, so the pixel Gram is built only once; ``ψ0 = prox(θ0)`` at the first ``ρ``
    (soft-thresholded: over 24 sketched-image problems 11% fewer steps than the unthresholded start).

    Args:
        rho: initial penalty; default ``l1 / mean|L_warm|`` (the soft threshold ``l1 / rho`` then sits at
            the typical size of a pixel gain), times ``sqrt(N / q)`` when there are more kept pixels ``q``
            than samples ``N``; adapted by residual balancing.
        check_every: steps between duality-gap checks (and residual balancing); default 10, or
            :data:`~p2t_torch.solvers.eigen_admm.CHECK_EVERY` on the eigenbasis path.
        relaxation: over-relaxation ``alpha`` in ``(0, 2)``; 1.8 took 13% fewer steps than 1.6 over 24
            sketched-image problems (``l1`` 1e-4..1e-1, with and without ridge and constraint).
        acceleration: memory of the Anderson acceleration of the iteration's fixed point (the prox argument
            ``v = α θ + (1 - α) ψ + w``, so every ``ψ = prox(v)`` stays feasible; :mod:`~p2t_torch.solvers.anderson`),
            0 for plain steps; restarted at each change of ``ρ``. Measured on six pixel-space fits
            (``benchmarks/admm_step_profile.py``): 1,880 -> 380 steps where the ball binds on a random sparse
            problem, 6,960 -> 1,550 and 290 -> 60 on rendered pixels with the ball, 100 -> 90 and 20 -> 10 without.
    """
    path = exact_path("admm", problem)
    if path == "admm/closed-form":
        return dataclasses.replace(solve_closed_form(problem), gap=0.0, path=path)
    if path == "admm/ball-only":  # exact reduction to S alone: n^2 variables
        return dataclasses.replace(solve_ball_only(problem, warm_start(problem), tol=tol, max_iter=max_iter,
                                                   check_every=10 if check_every is None else check_every), path=path)
    reduced = ReducedProblem(problem)
    path = iterative_path("admm", problem, reduced)
    pixels = problem.penalised_values()
    tiny = 1e-6 * reduced.pixels_sq_sum() / max(pixels.shape[1], 1) + 1e-12
    n, k_state = problem.target_dim, reduced.states.shape[1]
    zeros = (pixels.new_zeros(n, k_state), pixels.new_zeros(n, pixels.shape[1]))
    start = _ThetaStep(reduced, tiny, inverse_after=None)(*zeros)
    # Blocks with their own L1 weights (a Koopman observer's dynamics beside its pixels) get one ρ each,
    # so that every block's soft threshold l1_b / ρ_b sits at its own coefficients' typical size.
    per_block = isinstance(problem.l1, torch.Tensor) and problem.constraint is None
    scale_rows = rho is None  # a given rho is kept as is, on every row
    if rho is None:
        # Wide problems (more kept pixels q than samples N) start lower, by sqrt(N / q). Measured over six
        # wide problems (dense noisy frames, sketches, random sparse; q/N 2.3-23): 26% less time in all,
        # five of six faster (510 -> 250 steps on 750 x 5,000 dense), one slower (1,120 -> 1,430 steps).
        wide = math.sqrt(min(1.0, problem.num_samples / max(pixels.shape[1], 1)))
        if per_block:
            rho = _block_rhos(problem, start[1], wide)
        else:
            typical = float(start[1].abs().mean()) if start[1].numel() else 1.0
            l1 = problem.l1 if not isinstance(problem.l1, torch.Tensor) else float(problem.l1.mean())
            rho = wide * l1 / max(typical, 1e-12)
    elif per_block:
        rho = torch.full_like(problem.l1, float(rho))
    if path == "admm/eigenbasis":  # wide and unconstrained: one pass a step (see eigen_admm)
        base = rho if isinstance(rho, torch.Tensor) else pixels.new_full((pixels.shape[1],), float(rho))
        return dataclasses.replace(solve_eigen_admm(problem, reduced, start[1], base, tol=tol, max_iter=max_iter,
                                                    check_every=check_every, relaxation=relaxation,
                                                    scale_rows=scale_rows), path=path)
    check_every = 10 if check_every is None else check_every
    theta_step = _ThetaStep(reduced, rho)
    psi = reduced.prox(*start, 1.0 / rho)  # ψ0 = prox(θ0), as if θ0 were a first θ-step with w = 0
    dual = tuple(torch.zeros_like(v) for v in psi)
    primal, gap = reduced.primal_and_gap(*psi)
    floor = reduced.floor()
    iteration, refactorisations = 0, 0
    # Any feasible point bounds F* above and any dual point below: keep the best of each over all checks.
    best, upper, lower = psi, primal, primal - gap
    accelerate = AndersonAcceleration(acceleration) if acceleration else None
    shapes = [v.shape for v in psi]
    while gap > tol * max(primal, floor) and iteration < max_iter:
        iteration += 1
        theta = theta_step(*(p - w for p, w in zip(psi, dual, strict=True)))
        relaxed = tuple(torch.lerp(p, t, relaxation) for t, p in zip(theta, psi, strict=True))  # α θ + (1-α) ψ
        previous = psi
        argument = tuple(r + w for r, w in zip(relaxed, dual, strict=True))  # v_{k+1} = T(v_k), ψ = prox(v)
        if accelerate is not None:
            flat = accelerate.step(torch.cat([(p + w).flatten() for p, w in zip(psi, dual, strict=True)]),
                                   torch.cat([v.flatten() for v in argument]))
            argument = tuple(part.reshape(shape) for part, shape in
                             zip(flat.split([shape.numel() for shape in shapes]), shapes, strict=True))
        psi = reduced.prox(*argument, 1.0 / rho)
        dual = tuple(v - p for v, p in zip(argument, psi, strict=True))
        if iteration % check_every == 0 or iteration == max_iter:
            primal, gap = reduced.primal_and_gap(*psi, dual_from=theta)
            lower = max(lower, primal - gap)
            if primal < upper:
                best, upper = psi, primal
            primal, gap = upper, max(upper - lower, 0.0)
            if refactorisations < 20:  # balance at every check: early ρ changes save the most steps
                primal_residual = math.sqrt(sum(float((t - p).square().sum()) for t, p in zip(theta, psi, strict=True)))
                if per_block:  # unconstrained: psi = (empty S, L)
                    dual_residual = math.sqrt(float(((psi[1] - previous[1]) * rho).square().sum()))
                else:
                    dual_residual = rho * math.sqrt(sum(float((p - q).square().sum())
                                                        for p, q in zip(psi, previous, strict=True)))
                factor = 1.0
                if primal_residual > 10.0 * dual_residual:
                    factor = 4.0
                elif dual_residual > 10.0 * primal_residual:
                    factor = 0.25
                if factor != 1.0:
                    rho = rho * factor
                    dual = tuple(w / factor for w in dual)
                    theta_step = _ThetaStep(reduced, rho)
                    if accelerate is not None:
                        accelerate.reset()
                    refactorisations += 1
    converged = gap <= tol * max(primal, floor)
    if not converged:
        warnings.warn(f"admm: stopped after {iteration} iterations with relative duality gap "
                      f"{gap / max(primal, floor):.2e} > tol={tol:.1e}", RuntimeWarning, stacklevel=2)
    return dataclasses.replace(reduced.recover(*best, iterations=iteration, gap=gap, converged=converged), path=path)


def _block_rhos(problem: RegressionProblem, start_l: torch.Tensor, wide: float) -> torch.Tensor:
    """One ``ρ_b = wide · l1_b / mean|L_b|`` per penalised block (``L_b`` its warm-start columns), per column."""
    rhos = torch.empty_like(problem.l1)
    for columns, _ in problem.penalised_slices():
        block = start_l[:, columns]
        typical = float(block.abs().mean()) if block.numel() else 1.0
        rhos[columns] = wide * float(problem.l1[columns][0]) / max(typical, 1e-12)
    return rhos
