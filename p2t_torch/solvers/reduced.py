"""The penalised part of the observer regression, with the free blocks projected out exactly.

Shared by the iterative solvers (FISTA, ADMM), on a :class:`~p2t_torch.regression.RegressionProblem`.
With the constraint ``||P^{1/2} M P^{-1/2}||_2 <= r`` the variables are ``S = P^{1/2} M P^{-1/2}``, where
the feasible set is a plain spectral-norm ball (exact projection: clip the singular values). The free
blocks (shifted by their feedback, see :meth:`~p2t_torch.regression.RegressionProblem.free_blocks`; for
the linear observer ``A x + B u = M x + B (u + K x)``) are projected out (Frisch-Waugh-Lovell,
``Π = I - U U^T``) and the iteration runs on the penalised blocks ``(S, L)`` only, ``X`` the constrained
block's regressors::

    F(S, L) = ||Π (X M^T + Y L^T - T)||_F^2 + ridge ||L||_F^2 + l1 ||L||_1,   ||S||_2 <= r

The free blocks are recovered by least squares at the end.

Duality gap. For a feasible ``(S, L)`` the residual, rescaled by ``alpha`` to be dual feasible
(``alpha |grad_L F|_inf <= l1``; the conjugate of the ball is ``r ||.||_*``), gives a Fenchel dual value
``D(alpha)``, and ``F - D >= F - F*``: a certified bound on the suboptimality.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from p2t_torch.errors import OptionError
from p2t_torch.linalg import orthonormal_range, project_spectral_ball, spd_power, transposed_product
from p2t_torch.regression import RegressionProblem, RegressionSolution, projected_kernel, with_constrained


@dataclasses.dataclass
class Metric:
    """The change of variables ``M = P^{-1/2} S P^{1/2}`` and its adjoint on gradients."""

    sqrt_weight: torch.Tensor  # P^{1/2}
    inv_sqrt_weight: torch.Tensor  # P^{-1/2}

    @classmethod
    def of(cls, problem: RegressionProblem) -> Metric:
        weight = problem.constraint.weight if problem.constraint is not None else None
        if weight is None:
            eye = torch.eye(problem.target_dim, dtype=problem.targets.dtype, device=problem.targets.device)
            return cls(eye, eye, identity=True)
        return cls(spd_power(weight, 0.5), spd_power(weight, -0.5))

    identity: bool = False  # P = I: every map below is the identity

    def to_dynamics(self, s: torch.Tensor) -> torch.Tensor:
        return s if self.identity else self.inv_sqrt_weight @ s @ self.sqrt_weight

    def to_scaled(self, m: torch.Tensor) -> torch.Tensor:
        return m if self.identity else self.sqrt_weight @ m @ self.inv_sqrt_weight

    def pull_back(self, grad_m: torch.Tensor) -> torch.Tensor:
        """Gradient in ``S`` from the gradient in ``M``: ``P^{-1/2} G P^{1/2}``."""
        return grad_m if self.identity else self.inv_sqrt_weight @ grad_m @ self.sqrt_weight


def soft_threshold(values: torch.Tensor, threshold: float) -> torch.Tensor:
    """``sign(v) max(|v| - threshold, 0)``: the prox of ``threshold ||.||_1`` (one fused kernel)."""
    return torch.nn.functional.softshrink(values, threshold)


def pixel_space_is_cheaper(num_samples: int, width: int, state_dim: int, steps: int = 200) -> bool:
    """Whether a solve over ``q = width`` pixels and ``N`` samples costs less in pixel space.

    Flops of set-up plus ``steps`` iterations (a typical ADMM run), ``n`` state components:
    pixel space ``q^2 N + q^3 / 3`` (Gram, Cholesky) ``+ steps * 2 n q^2`` (two products with the
    ``q x q`` factor); sample space ``N^2 q + N^3 / 3 + steps * 4 n N q`` (kernel, Cholesky, two passes
    over ``Y`` and two ``N x N`` solves). Pixel space whenever ``q <= N``; for wide problems it is
    kept only while ``q`` is below about ``2 N``.
    """
    q, big_n, n = float(width), float(num_samples), float(state_dim)
    pixel = q * q * big_n + q ** 3 / 3 + steps * 2 * n * q * q
    sample = big_n * big_n * q + big_n ** 3 / 3 + steps * 4 * n * big_n * q
    return pixel <= sample


class ReducedProblem:
    """``F(S, L)`` above, with the products that the solvers need.

    Pixels ``Y`` stay as given (no projected copy). In pixel space the Gram ``Y^T Π Y (q, q)`` is formed
    and products go through it; in sample space (``space="sample"``) products go through ``Y (N x q)``
    and solves through the kernel ``Π Y Y^T Π (N, N)`` (:meth:`sample_kernel`). ``"auto"`` picks the
    cheaper by :func:`pixel_space_is_cheaper`.
    """

    def __init__(self, problem: RegressionProblem, space: str = "auto"):
        self.problem = problem
        self.metric = Metric.of(problem)
        self.constrained = problem.constraint is not None
        self.radius = float(problem.constraint.radius) if self.constrained else 0.0
        self.l1, self.ridge = problem.l1, problem.ridge
        if isinstance(self.l1, torch.Tensor) and not bool((self.l1 > 0).all()):
            # A column without L1 among L1 columns leaves no dual point with a finite gap: refuse it.
            unpenalised = [block.name for block in problem.penalised if block.l1 == 0]
            unpenalised += ["pixels"] if problem.pixels.l1 == 0 else []
            raise OptionError(f"l1: the iterative solvers need l1 > 0 on every penalised block when any has one; "
                              f"found l1 = 0 on {unpenalised} (make such a block free, or give it an L1 weight)")
        self.basis = orthonormal_range(problem.free_regressors())  # U (N, r)
        project = lambda v: v - self.basis @ (self.basis.mT @ v)  # noqa: E731 - Π v
        self.pixels = problem.penalised_values()  # Y (N, q): the pixels, or every penalised block (pixels last)
        targets = project(problem.targets)  # Π T
        self.targets_sq_rows = targets.square().sum(dim=0)  # ||Π T_i||^2 per target component (n,)
        self.targets_sq = float(self.targets_sq_rows.sum())
        n = problem.target_dim
        self.states = (project(problem.constrained_regressors()) if self.constrained
                       else problem.targets.new_zeros(problem.num_samples, 0))
        k = self.states.shape[1]
        products = transposed_product(self.pixels, torch.cat([targets, self.states, self.basis], dim=1))  # one pass
        self.cross_l = products[:, :n].mT.contiguous()  # (Y^T Π T)^T (n, q)
        self.gram_lm = products[:, n:n + k].contiguous()  # Y^T Π X (q, n)
        self.pixels_on_basis = products[:, n + k:].mT.contiguous()  # U^T Y (r, q)
        self.gram_mm = self.states.mT @ self.states  # X^T Π X (n, n)
        self.cross_m = (self.states.mT @ targets).mT  # (n, n) or (n, 0)
        num_samples, width = self.pixels.shape
        self.gram_ll = None
        if space not in ("auto", "pixel", "sample"):
            raise OptionError(f"space: expected 'auto', 'pixel' or 'sample', found {space!r}")
        if space == "pixel" or (space == "auto" and pixel_space_is_cheaper(num_samples, width, n)):
            self.gram_ll = problem.penalised_gram() - self.pixels_on_basis.mT @ self.pixels_on_basis
        self.state_dim = n
        self._sample_kernel: torch.Tensor | None = None
        self._block_kernels: list | None = None

    def sample_kernel(self) -> torch.Tensor:
        """``Π Y Y^T Π (N, N)``, formed on first use and kept: every ``ρ`` of ADMM factorises it again. It is the
        sum of the blocks' kernels (:meth:`block_kernels`), which the eigenbasis path reuses."""
        if self._sample_kernel is None:
            kernels = [kernel for _, kernel in self.block_kernels()]
            self._sample_kernel = kernels[0] if len(kernels) == 1 else sum(kernels)
        return self._sample_kernel

    def block_kernels(self) -> list[tuple[slice, torch.Tensor]]:
        """Each penalised block's columns and its kernel ``Π Y_b Y_b^T Π (N, N)``, pixels last (their exact Gram
        from the codes), formed once."""
        if self._block_kernels is None:
            slices = self.problem.penalised_slices()
            self._block_kernels = []
            for columns, _ in slices[:-1]:
                block = self.pixels[:, columns]
                self._block_kernels.append((columns, projected_kernel(block @ block.mT, self.basis)))
            pixel_columns = slices[-1][0]
            self._block_kernels.append((pixel_columns, projected_kernel(self.problem.pixels.gram(outer=True),
                                                                        self.basis)))
        return self._block_kernels

    def scaled_sample_kernel(self, tau: torch.Tensor) -> torch.Tensor:
        """``Π Y D^{-1} Y^T Π (N, N)`` for per-column ``D = diag(tau)``, constant on each penalised block:
        the blocks' kernels (:meth:`block_kernels`) summed with weights ``1 / tau_b``."""
        return sum(kernel / float(tau[columns][0]) for columns, kernel in self.block_kernels())

    def pixels_sq_sum(self) -> float:
        """``||Y||_F^2``, from the Gram's trace when there is one (no pass over ``Y``)."""
        if self.gram_ll is not None:
            return float(self.gram_ll.diagonal().sum()) + float(self.pixels_on_basis.square().sum())
        return float(self.pixels.square().sum())

    def dynamics(self, s: torch.Tensor) -> torch.Tensor:
        """``M = P^{-1/2} S P^{1/2}`` (an empty ``(n, 0)`` block when unconstrained)."""
        return self.metric.to_dynamics(s) if self.constrained else s

    def pull_back(self, grad_m: torch.Tensor) -> torch.Tensor:
        return self.metric.pull_back(grad_m) if self.constrained else grad_m

    # -- products -------------------------------------------------------------------------------

    def project_pixels(self, gain_l: torch.Tensor) -> torch.Tensor:
        """``Π Y L^T``, shape ``(N, n)``."""
        fitted = self.pixels @ gain_l.mT
        return fitted - self.basis @ (self.pixels_on_basis @ gain_l.mT)

    def pixel_gram_apply(self, gain_l: torch.Tensor) -> torch.Tensor:
        """``L Y^T Π Y``, shape ``(n, q)``."""
        if self.gram_ll is not None:
            return gain_l @ self.gram_ll
        return self.project_pixels(gain_l).mT @ self.pixels

    def hessian_apply(self, m: torch.Tensor, gain_l: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``θ D^T D`` for ``θ = [M L]``, split into its ``(n, n)`` and ``(n, q)`` blocks."""
        part_l = self.pixel_gram_apply(gain_l) + m @ self.gram_lm.mT
        part_m = m @ self.gram_mm + gain_l @ self.gram_lm
        return part_m, part_l

    def gradient(self, s: torch.Tensor, gain_l: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gradient of the smooth part in ``(S, L)``."""
        part_m, part_l = self.hessian_apply(self.dynamics(s), gain_l)
        grad_l = 2.0 * (part_l - self.cross_l) + 2.0 * self.ridge * gain_l
        grad_s = self.pull_back(2.0 * (part_m - self.cross_m))
        return grad_s, grad_l

    def hessian_norm(self, iterations: int = 200, rtol: float = 1e-5) -> float:
        """Largest eigenvalue of the smooth part's Hessian in ``(S, L)``, by power iteration."""
        generator = torch.Generator(device="cpu").manual_seed(0)
        draw = lambda shape: torch.randn(shape, generator=generator, dtype=self.pixels.dtype).to(self.pixels.device)  # noqa: E731
        n, q = self.state_dim, self.pixels.shape[1]
        vector = [draw((n, self.states.shape[1])), draw((n, q))]
        estimate = 0.0
        for _ in range(iterations):
            norm = math.sqrt(sum(float(v.square().sum()) for v in vector))
            if norm == 0:
                return 0.0
            s, gain_l = (v / norm for v in vector)
            part_m, part_l = self.hessian_apply(self.dynamics(s), gain_l)
            vector = [self.pull_back(2.0 * part_m), 2.0 * part_l + 2.0 * self.ridge * gain_l]
            new_estimate = math.sqrt(sum(float(v.square().sum()) for v in vector))
            if abs(new_estimate - estimate) <= rtol * new_estimate:
                return new_estimate
            estimate = new_estimate
        return estimate

    # -- objective and certificate --------------------------------------------------------------

    def _smooth_parts(self, s: torch.Tensor, gain_l: torch.Tensor):
        """Per state component ``i``: smooth value and ``<θ_i, C_i>`` (each ``(n,)``), and the gradients."""
        m = self.dynamics(s)
        part_m, part_l = self.hessian_apply(m, gain_l)
        linear = (m * self.cross_m).sum(1) + (gain_l * self.cross_l).sum(1)
        quadratic = (m * part_m).sum(1) + (gain_l * part_l).sum(1)
        smooth = quadratic - 2.0 * linear + self.targets_sq_rows + self._ridge_rows(gain_l)
        grad_l = 2.0 * (part_l - self.cross_l) + 2.0 * self.ridge * gain_l
        grad_m = 2.0 * (part_m - self.cross_m)
        return smooth, linear, grad_m, grad_l

    def primal_and_gap(self, s: torch.Tensor, gain_l: torch.Tensor,
                       dual_from: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[float, float]:
        """``F(S, L)`` at a feasible ``(S, L)`` and a duality-gap bound on ``F(S, L) - F*``.

        The dual point is the residual at ``dual_from`` (default: ``(S, L)`` itself), each state
        component's column ``i`` scaled by its own ``alpha_i`` (``alpha_i |grad_{L_i}|_inf <= l1``):
        ``D = sum_i (-alpha_i slope_i - alpha_i^2 smooth_i) - r ||P^{-1/2} diag(alpha) G_M P^{1/2}||_*``.
        Any point gives a valid bound; the closer to optimal, the tighter.
        """
        smooth, linear, grad_m, grad_l = self._smooth_parts(s, gain_l)
        primal = float(smooth.sum()) + self._l1_value(gain_l)
        if dual_from is not None:
            smooth, linear, grad_m, grad_l = self._smooth_parts(*dual_from)
        slope = 2.0 * (linear - self.targets_sq_rows)
        if isinstance(self.l1, torch.Tensor):  # per column: alpha_i |grad_ij| <= l1_j for every j
            ratios = torch.where(grad_l != 0, self.l1 / grad_l.abs().clamp(min=1e-300),
                                 torch.full_like(grad_l, math.inf))
            alpha_max = ratios.amin(1) if grad_l.shape[1] else torch.full_like(slope, math.inf)
        else:
            grad_inf = grad_l.abs().amax(1) if grad_l.shape[1] else torch.zeros_like(slope)
            alpha_max = torch.where(grad_inf > 0, self.l1 / grad_inf.clamp(min=1e-300),
                                    torch.full_like(slope, math.inf))
        alpha = torch.where(smooth > 0, -slope / (2.0 * smooth).clamp(min=1e-300), alpha_max)
        # A row fitted exactly (zero residual, e.g. a target that is constant in the data) adds D_i = 0 at any
        # alpha_i: take 0, since alpha_max = inf there would give inf * 0.
        candidates = [torch.where(smooth > 0, alpha.clamp(min=0.0).minimum(alpha_max), torch.zeros_like(alpha))]
        if self.constrained:  # the ball term couples the components: also try one common alpha
            common = -(float(slope.sum()) + self.radius * float(torch.linalg.matrix_norm(
                self.pull_back(grad_m), ord="nuc"))) / (2.0 * max(float(smooth.sum()), 1e-300))
            candidates.append(torch.full_like(slope, common).clamp(min=0.0).minimum(alpha_max.min()))
        best = -math.inf
        for alpha in candidates:
            ball = 0.0
            if self.constrained:
                ball = self.radius * float(torch.linalg.matrix_norm(self.pull_back(alpha.unsqueeze(1) * grad_m),
                                                                    ord="nuc"))
            best = max(best, float((-alpha * slope - alpha * alpha * smooth).sum()) - ball)
        return primal, max(primal - best, 0.0)

    def floor(self) -> float:
        """An absolute scale for relative tests: ``1e-12 ||T||_F^2``."""
        return 1e-12 * float(self.problem.targets.square().sum()) + 1e-300

    def prox(self, s: torch.Tensor, gain_l: torch.Tensor, step: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Prox of ``step * g``: clip ``S`` onto the ball, soft-threshold ``L``."""
        if self.constrained:
            s = project_spectral_ball(s, self.radius)
        if isinstance(self.l1, torch.Tensor):
            return s, torch.sign(gain_l) * (gain_l.abs() - step * self.l1).clamp(min=0.0)
        return s, soft_threshold(gain_l, step * self.l1)

    def _ridge_rows(self, gain_l: torch.Tensor) -> torch.Tensor:
        """``sum_j ridge_j L_ij^2`` per row ``i``."""
        if isinstance(self.ridge, torch.Tensor):
            return (gain_l.square() * self.ridge).sum(1)
        return self.ridge * gain_l.square().sum(1)

    def _l1_value(self, gain_l: torch.Tensor) -> float:
        """``sum_j l1_j |L_j|_1``."""
        if isinstance(self.l1, torch.Tensor):
            return float((gain_l.abs() * self.l1).sum())
        return self.l1 * float(gain_l.abs().sum())

    def start(self, warm: RegressionSolution) -> tuple[torch.Tensor, torch.Tensor]:
        """``(S, L)`` of a warm start (a fit of the relaxed problem)."""
        n = self.state_dim
        penalised = self.problem.penalised_coefficient(warm)
        if not self.constrained:
            return penalised.new_zeros(n, 0), penalised
        return self.metric.to_scaled(warm.constrained_matrix(self.problem)), penalised

    def recover(self, s: torch.Tensor, gain_l: torch.Tensor, *, iterations: int, gap: float,
                converged: bool) -> RegressionSolution:
        """Least-squares free blocks given the penalised ones (and ``M``, mapped back through the feedback)."""
        problem = self.problem
        facts = dict(iterations=iterations, gap=gap, converged=converged)
        remainder = problem.targets - self.pixels @ gain_l.mT
        dynamics = self.dynamics(s) if self.constrained else None
        if dynamics is not None:
            remainder = remainder - problem.constrained_regressors() @ dynamics.mT
        free_blocks = problem.free_blocks()
        coef = (torch.linalg.pinv(problem.free_regressors()) @ remainder).mT  # (t, f)
        free = problem.split(coef, free_blocks)
        if dynamics is None:
            return problem.solution(free, gain_l, **facts)
        return with_constrained(problem, dynamics, free, gain_l, **facts)
