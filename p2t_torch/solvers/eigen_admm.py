"""ADMM for wide, unconstrained L1 regressions in the eigenbasis of the sample kernel: one pass over the pixels a step.

The problem is ``F(L) = ||Π (Y L^T - T)||_F^2 + Σ_j l1_j |L_j|_1`` with more kept pixels ``q`` than samples ``N``
(a Koopman observer's swing-up fit: 1,780 samples, 6,289 pixels, 48 lifted rows). Its rows are independent
lassos. Scaled ADMM on ``θ = ψ`` with ``ρ_ij = s_i ρ0_j`` (a scale per row ``i`` times a base per column
``j``, constant on each penalised block)::

    θ ← argmin_θ ||Π (Y θ^T - T)||^2 + ρ/2 ||θ - ψ + w||^2
    ψ ← soft(α θ + (1 - α) ψ + w, l1 / ρ),   w ← w + α θ + (1 - α) ψ_old - ψ

Woodbury puts the θ-step through ``K0 = Π Y D0^{-1} Y^T Π = V Λ V^T`` (``D0 = diag(ρ0)``), whose eigenvectors
every row scale ``s_i`` keeps (``K_i = K0 / s_i``). In the rotated pixels ``Ỹ = V^T Π Y`` and targets
``T̃ = V^T Π T``, with ``ỹ(Z) = Ỹ Z^T`` (``N x n``) kept for ``ψ`` and ``w``::

    e = (T̃ - ỹ(ψ) + ỹ(w)) / (1 + 2 Λ / s)         (the residual of the θ-step, diagonal: no N x N solve)
    θ = ψ - w + 2 (Ỹ^T e)^T / ρ,   ỹ(θ) = ỹ(ψ) - ỹ(w) + 2 Λ e / s

so a step costs the pass ``Ỹ^T e`` and the product ``Ỹ ψ^T`` (CSR once ``ψ`` is sparse), where the plain
sample-space ADMM (:mod:`~p2t_torch.solvers.admm`) makes two passes and two ``N x N`` solves. Changing any
``s_i`` is free, so ``ρ`` starts and is balanced per row. Further, measured on the benchmark's swing-ups
(``benchmarks/koopman_fit.py``, 30 s -> 6.5 s in all):

- a row whose gap has fallen below ``SHARE / n`` of the tolerance stops iterating (its best ``ψ`` and dual
  bound kept): rows are independent, and most converge in a third of the slowest row's steps;
- the steps between checks (every ``CHECK_EVERY``) run their two products in float32 (half the time); the
  check steps, and every certificate, in float64. Only the tracked images ``ỹ(ψ), ỹ(w)`` drift by float32
  rounding: a check's primal value uses a float64 image of ``ψ``, and its dual bound holds for any
  residual. The float32 steps stop if the gap stalls;
- the dual bound also tries the extrapolated residual of the last checks (Massias et al. 2018).

The stop is the same certificate as the other solvers': the sum over rows of the best primal value minus
the best dual value, at most ``tol · F``.
"""

from __future__ import annotations

import math
import warnings

import torch

from p2t_torch.linalg import columns_product, transposed_product
from p2t_torch.regression import RegressionProblem, RegressionSolution
from p2t_torch.solvers.reduced import ReducedProblem

CHECK_EVERY = 50  # steps between checks: each runs in float64 and costs one more pass. Measured on the benchmark:
# 25, 40, 50, 100 took 725, 560, 550, 600 steps with L1 on every block (fewer ρ changes), 600-640 on the pixels
SHARE = 0.25  # a row stops once its gap is below SHARE / n of the tolerance (measured: 0.5 took 20% more steps)
EXTRAPOLATION = 5  # residuals that the dual extrapolation combines
STALL_CHECKS = 8  # checks without a 10% better gap after which the float32 steps are switched off


PASS_FLOPS_PER_BYTE = 6.0


def applies(problem: RegressionProblem, reduced: ReducedProblem, steps: int = 300) -> bool:
    """Whether this solver takes ``problem`` and pays: L1 on every penalised column, no ridge, no ball, sample
    space, and the eigendecomposition and rotation (``~10 N^3 + 2 N^2 q`` flops) below what ``steps`` steps save
    (a pass and two ``N x N`` solves a step, ``2 n N q + 4 n N^2``). A count, not a timing."""
    l1, ridge = problem.l1, problem.ridge
    no_ridge = bool((ridge == 0).all()) if isinstance(ridge, torch.Tensor) else ridge == 0
    if not (problem.constraint is None and reduced.gram_ll is None and problem.has_l1 and no_ridge and (
            not isinstance(l1, torch.Tensor) or bool((l1 > 0).all()))):
        return False
    samples, width = (float(size) for size in reduced.pixels.shape)
    rows = float(problem.target_dim)
    setup = 10.0 * samples ** 3 + 2.0 * samples * samples * width
    # A pass over the N x q float64 pixels is bound by memory, not flops, when the rows are few: count it as
    # ~6 flops a byte (measured on 2 cores with 4 state rows: the plain path's step, four passes, took 86 ms at
    # 1,780 x 6,289 and 270 ms at 3,600 x 7,219; the eigenbasis step makes one float32 pass).
    flops = 2.0 * rows * samples * width + 4.0 * rows * samples * samples
    return setup < steps * max(flops, 3.0 * PASS_FLOPS_PER_BYTE * 8.0 * samples * width)


class EigenBasis:
    """``Λ (N,)``, ``Ỹ^T (q, N)`` (float64, and a float32 copy) and ``T̃ (N, n)`` of ``K0 = Π Y D0^{-1} Y^T Π``
    for column weights ``ρ0 (q,)``."""

    def __init__(self, reduced: ReducedProblem, base_rho: torch.Tensor):
        problem = reduced.problem
        values, vectors = torch.linalg.eigh(reduced.scaled_sample_kernel(base_rho))
        self.values = values.clamp(min=0.0)  # K0 is PSD; round-off below zero is noise
        projected = vectors - reduced.basis @ (reduced.basis.mT @ vectors)  # Π V
        self.pixels_t = (reduced.pixels.mT @ projected).contiguous()  # Ỹ^T = Y^T Π V (q, N)
        self.pixels_t32 = self.pixels_t.float()
        self.targets = transposed_product(projected, problem.targets)  # T̃ (N, n)

    def image(self, rows: torch.Tensor, fast: bool = False) -> torch.Tensor:
        """``ỹ(Z) = Ỹ Z^T (N, k)`` for ``Z (k, q)`` (float32 products when ``fast``), through CSR when ``Z`` is sparse.

        CSR when ``18 nnz < q (k + 13)``: measured at 1,780 x 6,289, a dense product costs about as much as
        ``k + 13`` rows (memory-bound for few rows) and CSR about 18 non-zeros a pixel row.
        """
        pixels_t = self.pixels_t32 if fast else self.pixels_t
        rows_cast = rows.to(pixels_t.dtype)
        if rows.numel() and 18 * int(torch.count_nonzero(rows)) < rows.shape[1] * (rows.shape[0] + 13):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "sparse CSR support is in beta"
                product = torch.sparse.mm(rows_cast.to_sparse_csr(), pixels_t)
        else:
            product = rows_cast @ pixels_t
        return product.mT.to(rows.dtype)

    def back(self, samples: torch.Tensor, fast: bool = False) -> torch.Tensor:
        """``(Ỹ^T E)^T (k, q)`` for ``E (N, k)`` (float32 products when ``fast``)."""
        pixels_t = self.pixels_t32 if fast else self.pixels_t
        return columns_product(pixels_t, samples.to(pixels_t.dtype)).mT.to(samples.dtype)


class _Rows:
    """The rows still running, compacted: ``ψ, w (k, q)``, ``ỹ(ψ), ỹ(w) (N, k)``, scales ``s (k, 1)``."""

    def __init__(self, index, psi, w, image_psi, image_w, scale, residuals=(), gradients=()):
        self.index, self.psi, self.w, self.image_psi, self.image_w, self.scale = (
            index, psi, w, image_psi, image_w, scale)
        self.residuals, self.gradients = list(residuals), list(gradients)  # the last checks' dual residuals
        self.rho = self.threshold = self.values = self.targets = None  # formed on the next step

    def keep(self, mask: torch.Tensor) -> _Rows:
        return _Rows(self.index[mask], self.psi[mask], self.w[mask], self.image_psi[:, mask], self.image_w[:, mask],
                     self.scale[mask], [r[:, mask] for r in self.residuals], [g[mask] for g in self.gradients])


def primal_value(psi: torch.Tensor, image_psi: torch.Tensor, targets: torch.Tensor, l1: torch.Tensor) -> torch.Tensor:
    """Per row ``i``: ``|ỹ(ψ)_i - T̃_i|^2 + Σ_j l1_j |ψ_ij|`` (``= F_i(ψ)``, the rotation keeps norms)."""
    return (image_psi - targets).square().sum(0) + (psi.abs() * l1).sum(1)


def dual_value(residual: torch.Tensor, gradient: torch.Tensor, targets: torch.Tensor, l1: torch.Tensor) -> torch.Tensor:
    """Per row, a lower bound on its optimum from any residual ``R (N, k)`` and its gradient ``2 Ỹ^T R`` ``(k, q)``.

    ``D_i = -2 α_i <R_i, T̃_i> - α_i^2 |R_i|^2`` with ``α_i`` the best scaling that keeps ``α_i |2 Ỹ^T R_i| <= l1``
    (the lasso's Fenchel dual): valid for any ``R``, so the tracked images need not be exact.
    """
    ratios = torch.where(gradient != 0, l1 / gradient.abs().clamp(min=1e-300), torch.full_like(gradient, math.inf))
    alpha_max = ratios.amin(1)
    slope = 2.0 * (residual * targets).sum(0)
    smooth = residual.square().sum(0)
    alpha = torch.where(smooth > 0, -slope / (2.0 * smooth).clamp(min=1e-300), alpha_max)
    alpha = alpha.clamp(min=0.0).minimum(alpha_max)
    # R = 0 (a row its regressors fit exactly, or a target that the free blocks explain): D = 0 for any α,
    # and α = inf would give inf * 0.
    alpha = torch.where(smooth > 0, alpha, torch.zeros_like(alpha))
    return -alpha * slope - alpha * alpha * smooth


def extrapolated(residuals: list[torch.Tensor], gradients: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row, the affine combination ``Σ c_t R_t`` of the last residuals that best cancels their differences
    (dual extrapolation, Massias et al. 2018): ``c = z / 1^T z``, ``(U^T U) z = 1``, ``U = [R_{t+1} - R_t]``.
    The gradient is the same combination of theirs (it is linear in ``R``)."""
    stack = torch.stack(residuals)  # (K+1, N, k)
    differences = (stack[1:] - stack[:-1]).permute(2, 1, 0)  # (k, N, K)
    gram = differences.mT @ differences  # (k, K, K)
    gram = gram + 1e-12 * gram.diagonal(dim1=1, dim2=2).amax(1, keepdim=True).unsqueeze(2) * torch.eye(
        gram.shape[1], dtype=gram.dtype, device=gram.device)
    ones = gram.new_ones(gram.shape[0], gram.shape[1], 1)
    weights = torch.linalg.solve(gram, ones).squeeze(2)  # (k, K)
    weights = weights / weights.sum(1, keepdim=True)
    residual = torch.einsum("tnk,kt->nk", stack[1:], weights)
    gradient = torch.einsum("tkq,kt->kq", torch.stack(gradients[1:]), weights)
    return residual, gradient


def solve_eigen_admm(problem: RegressionProblem, reduced: ReducedProblem, start: torch.Tensor,
                     base_rho: torch.Tensor, *, tol: float, max_iter: int, check_every: int | None,
                     relaxation: float, scale_rows: bool = True) -> RegressionSolution:
    """Solve from the warm start ``start (n, q)`` with the column weights ``base_rho (q,)`` (see the module).

    With ``scale_rows``, row ``i`` starts at ``s_i = mean|θ0| / mean|θ0_i|`` (its soft threshold at its own
    gains' typical size; 560 instead of 610 steps on the benchmark's swing-ups), else at ``s_i = 1``.
    Steps between checks use float32 products; the check steps and every certificate use float64, so the
    bound is exact, and the float32 steps are switched off if the gap stops falling (``STALL_CHECKS``).
    ``check_every`` defaults to ``CHECK_EVERY``.
    """
    check_every = CHECK_EVERY if check_every is None else check_every
    n, width = start.shape
    l1 = problem.l1 if isinstance(problem.l1, torch.Tensor) else start.new_full((width,), float(problem.l1))
    basis = EigenBasis(reduced, base_rho)
    floor = reduced.floor()
    alpha = relaxation
    typical = start.abs().mean(1, keepdim=True)
    scale = torch.ones_like(typical)
    if scale_rows and start.numel():
        scale = (typical.mean() / typical.clamp(min=1e-300)).clamp(1e-3, 1e3)
    threshold = l1 / (scale * base_rho)
    psi = start - torch.maximum(torch.minimum(start, threshold), -threshold)  # ψ0 = soft(θ0)
    image_psi = basis.image(psi)
    state = _Rows(torch.arange(n), psi, torch.zeros_like(psi), image_psi, torch.zeros_like(image_psi), scale)
    best = psi.clone()
    upper = primal_value(psi, image_psi, basis.targets, l1)  # per row: the best primal value seen
    lower = dual_value(image_psi - basis.targets, 2.0 * basis.back(image_psi - basis.targets), basis.targets, l1)
    changes = torch.zeros(n, dtype=torch.long)
    iteration, use_float32, best_gap, stalled = 0, True, math.inf, 0

    def gap_and_primal() -> tuple[float, float]:
        return float((upper - lower).clamp(min=0.0).sum()), float(upper.sum())

    gap, primal = gap_and_primal()
    while gap > tol * max(primal, floor) and iteration < max_iter:
        iteration += 1
        rows = state
        check = iteration % check_every == 0 or iteration == max_iter
        fast = use_float32 and not check
        if rows.rho is None:  # ρ and what depends on it change only at checks
            rows.rho = rows.scale * base_rho  # (k, q)
            rows.threshold = l1 / rows.rho
            rows.values = basis.values.unsqueeze(1) / rows.scale.mT  # Λ / s (N, k)
            rows.targets = basis.targets[:, rows.index]
        rho, threshold, values = rows.rho, rows.threshold, rows.values
        residual = (rows.targets - rows.image_psi + rows.image_w) / (1.0 + 2.0 * values)
        step = basis.back(residual, fast).div_(rho)  # (Ỹ^T e)^T / ρ
        image_theta = rows.image_psi - rows.image_w + 2.0 * values * residual
        if check:
            theta = (rows.psi - rows.w).add_(step, alpha=2.0)
            previous = rows.psi
        shifted = torch.add(rows.psi, rows.w, alpha=1.0 - alpha).add_(step, alpha=2.0 * alpha)  # αθ + (1-α)ψ + w
        w = torch.clamp(shifted, min=-threshold, max=threshold)
        psi = shifted.sub_(w)  # soft(shifted, l1 / ρ), and w = shifted - ψ
        image_new = basis.image(psi, fast)
        rows.image_w = rows.image_w + alpha * image_theta + (1.0 - alpha) * rows.image_psi - image_new
        rows.psi, rows.w, rows.image_psi = psi, w, image_new
        if not check:
            continue
        targets = rows.targets
        primal_rows = primal_value(psi, image_new, targets, l1)
        sample_residual = image_theta - targets
        dual_gradient = 2.0 * basis.back(sample_residual)
        dual_rows = dual_value(sample_residual, dual_gradient, targets, l1)
        rows.residuals = [*rows.residuals[-EXTRAPOLATION:], sample_residual]
        rows.gradients = [*rows.gradients[-EXTRAPOLATION:], dual_gradient]
        if len(rows.residuals) > EXTRAPOLATION:
            dual_rows = torch.maximum(dual_rows, dual_value(*extrapolated(rows.residuals, rows.gradients), targets, l1))
        improved = primal_rows < upper[rows.index]
        best[rows.index[improved]] = psi[improved]
        upper[rows.index] = torch.minimum(upper[rows.index], primal_rows)
        lower[rows.index] = torch.maximum(lower[rows.index], dual_rows)
        gap, primal = gap_and_primal()
        if gap < 0.9 * best_gap:
            best_gap, stalled = gap, 0
        else:
            stalled += 1
            use_float32 = use_float32 and stalled < STALL_CHECKS
        running = (upper[rows.index] - lower[rows.index]) > SHARE * tol * max(primal, floor) / n
        # Residual balancing per row: ρ_i x 4 when its primal residual dominates, / 4 when its dual one does.
        primal_residual = (theta - psi).square().sum(1).sqrt()
        dual_residual = ((psi - previous) * rho).square().sum(1).sqrt()
        factor = torch.ones_like(primal_residual)
        factor[primal_residual > 10.0 * dual_residual] = 4.0
        factor[dual_residual > 10.0 * primal_residual] = 0.25
        factor[changes[rows.index] >= 20] = 1.0  # finitely many changes: the fixed-ρ convergence applies
        changes[rows.index] += (factor != 1.0).long()
        if bool((factor != 1.0).any()):
            rows.rho = None
        rows.scale = rows.scale * factor.unsqueeze(1)
        rows.w = rows.w / factor.unsqueeze(1)
        rows.image_w = rows.image_w / factor.unsqueeze(0)
        if not bool(running.all()):
            state = rows.keep(running)
            if not state.index.numel():
                break
    converged = gap <= tol * max(primal, floor)
    if not converged:
        warnings.warn(f"admm: stopped after {iteration} iterations with relative duality gap "
                      f"{gap / max(primal, floor):.2e} > tol={tol:.1e}", RuntimeWarning, stacklevel=3)
    return reduced.recover(best.new_zeros(n, 0), best, iterations=iteration, gap=gap, converged=converged)
