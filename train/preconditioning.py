"""Sketched Gauss-Newton preconditioning of gradient descent on an observer's linear head.

For an observer linear in its head ``θ = [A B L d] (n, m)`` (``x̂_{k+1} = θ w_k``, ``w_k = [x̂_k, u_k, y_{k+1}, 1]``)
the training loss ``(1/b) Σ ||θ w_k - x̂_{k+1}||^2 + (ridge/N) ||L||^2`` has the Hessian ``2 I_n ⊗ H`` with::

    H = (1/N) Σ_k w_k w_kᵀ + (ridge/N) D          (D: 1 on the columns of L, 0 elsewhere)

Pixels make ``H`` (m ~ 20,000) span ten orders of magnitude, so first-order steps stall (the measured
reason plain gradient descent missed the closed form). Two passes over the data give a rank-``r``
eigenbasis of ``H`` by randomized subspace iteration with a Rayleigh-Ritz step (Halko, Martinsson & Tropp
2011): ``Q = orth(HΩ)``, ``QᵀHQ = V Λ Vᵀ``, ``U = QV``; a few more passes of block power iteration on
``(I - UUᵀ) H (I - UUᵀ)`` estimate the curvature ``c`` outside ``U``. The preconditioner is::

    P⁻¹ g = g U diag(1 / max(λ_j + μ, c')) Uᵀ + (g - g U Uᵀ) / max(λ_r + μ, c'),     c' = 1.25 c + μ

and the step ``θ ← θ - lr P⁻¹ ∇/2``: ``lr = 1`` is the Newton step on the ``r`` directions held and a step
of ``1/c'`` on the rest. ``P`` is block-diagonal in ``[U, U⊥]`` with blocks at least ``H``'s diagonal blocks,
so ``P⁻¹H ≼ 2`` (for PSD ``[[A, B], [Bᵀ, C]] ≼ 2 diag(A, C)``): ``lr < 1`` is always stable, ``lr = 1`` unless
the coupling is extreme.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from p2t.train.proximal import MetricProxState, ProximalTerm, metric_prox
from torch import nn

from p2t_torch.errors import OptionError

TAIL_MARGIN = 1.25


@dataclass
class SketchedPreconditioner:
    """``P = U Λ Uᵀ + c' (I - UUᵀ)`` (floored, see the module): ``U (m, r)`` orthonormal Ritz vectors of ``H``,
    ``Λ (r,)`` their Ritz values (descending), ``tail`` the estimated curvature of ``H`` outside ``U``."""

    basis: torch.Tensor
    eigenvalues: torch.Tensor
    damping: float = 0.0
    tail: float = 0.0

    @property
    def rank(self) -> int:
        return int(self.eigenvalues.numel())

    def metric(self) -> tuple[torch.Tensor, torch.Tensor, float]:
        """``(U, p, p_t)`` with ``P = U diag(p) Uᵀ + p_t (I - UUᵀ)``: the floored curvatures :meth:`apply` inverts."""
        eigenvalues = self.eigenvalues
        floor = self._floor()
        return (self.basis, (eigenvalues + self.damping).clamp(min=floor),
                max(float(eigenvalues[-1]) + self.damping, floor))

    def _floor(self) -> float:
        return max(TAIL_MARGIN * self.tail, float(self.eigenvalues[0]) * 1e-12, 1e-300) + self.damping

    def apply(self, gradient: torch.Tensor) -> torch.Tensor:
        """``P⁻¹`` applied to the rows of ``gradient (n, m)`` (the head's gradient), same shape."""
        basis = self.basis.to(gradient)
        eigenvalues = self.eigenvalues.to(gradient)
        floor = self._floor()
        inverse = 1.0 / (eigenvalues + self.damping).clamp(min=floor)
        tail = 1.0 / max(float(eigenvalues[-1]) + self.damping, floor)
        projected = gradient @ basis
        return (projected * inverse) @ basis.t() + (gradient - projected @ basis.t()) * tail


def gaussian_sketch(size: int, rank: int, *, seed: int = 0, dtype=torch.float64, device=None) -> torch.Tensor:
    """An orthonormal Gaussian test matrix ``Ω (size, rank)``, the same for a seed on every process."""
    generator = torch.Generator().manual_seed(seed)
    gaussian = torch.randn(size, rank, generator=generator, dtype=dtype)
    return torch.linalg.qr(gaussian).Q.to(device)


def sketched_preconditioner(multiply: Callable[[torch.Tensor], torch.Tensor], size: int, rank: int, *,
                            damping: float = 0.0, tail_iterations: int = 4, tail_block: int = 4, seed: int = 0,
                            dtype=torch.float64, device=None) -> SketchedPreconditioner:
    """The rank-``r`` preconditioner of a PSD ``H (size, size)`` known through ``multiply: V -> H V``.

    ``2 + tail_iterations - 1`` calls of ``multiply`` (each one pass over the data): ``HΩ``; then ``HQ``
    with the first tail block beside it; then the remaining tail blocks.
    """
    rank = min(rank, size)
    sketch = gaussian_sketch(size, rank, seed=seed, dtype=dtype, device=device)
    range_basis = torch.linalg.qr(multiply(sketch)).Q
    outside = lambda matrix: matrix - range_basis @ (range_basis.t() @ matrix)  # noqa: E731
    block = min(tail_block, size - rank) if tail_iterations > 0 else 0
    probes = torch.linalg.qr(outside(gaussian_sketch(size, block, seed=seed + 1, dtype=dtype, device=device))).Q \
        if block > 0 else sketch.new_zeros(size, 0)
    product = multiply(torch.cat([range_basis, probes], dim=1))
    ritz = range_basis.t() @ product[:, :rank]
    eigenvalues, rotation = torch.linalg.eigh((ritz + ritz.t()) / 2)
    eigenvalues, rotation = eigenvalues.flip(0).clamp(min=0.0), rotation.flip(1)
    tail, image = 0.0, product[:, rank:]
    for iteration in range(tail_iterations if block > 0 else 0):
        image = outside(image)
        tail = max(tail, float(torch.linalg.eigvalsh((probes.t() @ image + image.t() @ probes) / 2).max()))
        if iteration + 1 < tail_iterations:
            probes = torch.linalg.qr(image).Q
            image = multiply(probes)
    return SketchedPreconditioner(range_basis @ rotation, eigenvalues, damping, tail)


def exact_preconditioner(matrix: torch.Tensor, *, damping: float = 0.0) -> SketchedPreconditioner:
    """The preconditioner of a PSD ``H (m, m)`` known in full: every eigenpair, no tail. What a sketch of rank
    ``>= m`` reaches with two passes of ``m``-wide products, from one pass that forms ``H``."""
    values, vectors = torch.linalg.eigh((matrix + matrix.mT) / 2)
    return SketchedPreconditioner(vectors.flip(1), values.flip(0).clamp(min=0.0), damping, 0.0)


@dataclass(frozen=True)
class FeedbackCoordinates:
    """Coordinates ``θ' = θ R⁻¹`` in which the block ``states`` holds ``M = A - B K`` (``B`` the block ``inputs``,
    ``K (k, n)`` the gain): the columns of ``A`` become ``A - B K``, the regressors of ``B`` become ``u + K x``.
    The ball ``||M||_2 <= r`` is then a constraint on one block, projected exactly."""

    states: slice
    inputs: slice
    gain: torch.Tensor

    def to_feedback(self, theta: torch.Tensor) -> torch.Tensor:
        """``θ (n, m) ↦ θ'``: ``A ↦ A - B K``."""
        result = theta.clone()
        result[:, self.states] -= theta[:, self.inputs] @ self.gain.to(theta)
        return result

    def from_feedback(self, theta: torch.Tensor) -> torch.Tensor:
        """``θ' ↦ θ``: ``M ↦ M + B K``."""
        result = theta.clone()
        result[:, self.states] += theta[:, self.inputs] @ self.gain.to(theta)
        return result

    def gradient(self, gradient: torch.Tensor) -> torch.Tensor:
        """``∇θ' = ∇θ Rᵀ``: ``∇B ↦ ∇B + ∇A Kᵀ``."""
        result = gradient.clone()
        result[:, self.inputs] += gradient[:, self.states] @ self.gain.to(gradient).t()
        return result

    def regressors(self, values: torch.Tensor) -> torch.Tensor:
        """``w' = R w`` for regressors ``(N, m)``: ``u ↦ u + K x``."""
        result = values.clone()
        result[:, self.inputs] += values[:, self.states] @ self.gain.to(values).t()
        return result


class PreconditionedGradientDescent(torch.optim.Optimizer):
    """The (proximal) Gauss-Newton step on the blocks of one linear head, heavy-ball ``momentum`` optional::

        x₀ = θ - lr P⁻¹ ∇θ / 2 + momentum (θ - θ_prev),     θ⁺ = prox^Q_h(x₀),  Q = (2 / lr) P

    ``h`` (``proximal``, :class:`~p2t.train.proximal.ProximalTerm`): L1 weights per column and an optional ball,
    the prox solved in the metric ``Q`` (:func:`~p2t.train.proximal.metric_prox`); without it ``θ⁺ = x₀``.
    With ``feedback`` the step runs in the coordinates where the ball's block is ``A - B K``
    (:class:`FeedbackCoordinates`; the preconditioner must then be the sketch of the shifted regressors).

    ``params`` are the head's blocks in column order (``Observer.linear_head()``), each ``(n, m_i)`` or
    ``(n,)`` (the offset, one column); :attr:`preconditioner` is set (and refreshed) by the trainer before
    the first step. Without one the step is refused.
    """

    def __init__(self, params, lr: float = 1.0, momentum: float = 0.0, proximal: ProximalTerm | None = None,
                 feedback: FeedbackCoordinates | None = None, inner_tol: float = 1e-6, inner_max_iter: int = 500):
        super().__init__(params, {"lr": lr, "momentum": momentum})
        if len(self.param_groups) != 1:
            raise OptionError("params: one group, the linear head's blocks in column order")
        self.preconditioner: SketchedPreconditioner | None = None
        self.proximal, self.feedback = proximal, feedback
        self.inner_tol, self.inner_max_iter = inner_tol, inner_max_iter
        self.prox_state = MetricProxState()
        self.columns: torch.Tensor | None = None  # the live columns the preconditioner holds (None: all)
        self._restricted: tuple | None = None

    def restrict(self, columns: torch.Tensor | None) -> None:
        """Step only ``columns`` (sorted indices of the head's columns, with the ball's blocks among them); the
        preconditioner then holds those. The others keep their values: their regressors are zero on every
        training sample, so the loss does not depend on them."""
        self.columns, self._restricted = columns, None
        self.prox_state = MetricProxState()

    def _terms(self) -> tuple[ProximalTerm | None, FeedbackCoordinates | None]:
        """The proximal term and feedback coordinates on the live columns."""
        if self.columns is None:
            return self.proximal, self.feedback
        if self._restricted is None:
            position = torch.full((int(self.columns.max()) + 1,), -1, dtype=torch.long)
            position[self.columns.cpu()] = torch.arange(len(self.columns))

            def moved(where: slice) -> slice:
                start, stop = int(position[where.start]), int(position[where.stop - 1]) + 1
                if start < 0 or stop - start != where.stop - where.start:
                    raise OptionError("columns: the ball's blocks must be live columns")
                return slice(start, stop)

            proximal = feedback = None
            if self.proximal is not None:
                term = self.proximal
                proximal = ProximalTerm(term.l1[self.columns.to(term.l1.device)],
                                        None if term.ball is None else moved(term.ball), term.radius)
            if self.feedback is not None:
                feedback = FeedbackCoordinates(moved(self.feedback.states), moved(self.feedback.inputs),
                                               self.feedback.gain)
            self._restricted = (proximal, feedback)
        return self._restricted

    @staticmethod
    def _columns(parameter: torch.Tensor) -> torch.Tensor:
        return parameter.unsqueeze(1) if parameter.ndim == 1 else parameter

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        if self.preconditioner is None:
            raise OptionError("optimizer: the Gauss-Newton preconditioner is not built yet (ObserverTraining builds it "
                              "at the start of each epoch)")
        group = self.param_groups[0]
        blocks = group["params"]
        whole = torch.cat([self._columns(p) for p in blocks], dim=1)
        gradient = torch.cat([self._columns(p.grad if p.grad is not None else torch.zeros_like(p)) for p in blocks],
                             dim=1)
        theta = whole
        if self.columns is not None:
            theta, gradient = whole[:, self.columns], gradient[:, self.columns]
        proximal, feedback = self._terms()
        if feedback is not None:
            theta, gradient = feedback.to_feedback(theta), feedback.gradient(gradient)
        point = theta - group["lr"] * self.preconditioner.apply(gradient) / 2
        state = self.state[blocks[0]]
        if group["momentum"] > 0 and "previous" in state:
            point = point + group["momentum"] * (theta - state["previous"])
        state["previous"] = theta
        if proximal is not None:
            basis, curvatures, tail = self.preconditioner.metric()
            scale = 2.0 / group["lr"]
            point = metric_prox(point, basis, scale * curvatures, scale * tail, proximal, self.prox_state,
                                tol=self.inner_tol, max_iter=self.inner_max_iter)
        if feedback is not None:
            point = feedback.from_feedback(point)
        if self.columns is not None:
            whole = whole.clone()
            whole[:, self.columns] = point
            point = whole
        start = 0
        for parameter in blocks:
            width = self._columns(parameter).shape[1]
            parameter.copy_(point[:, start:start + width].reshape(parameter.shape))
            start += width
        return loss


def head_blocks(observer: nn.Module) -> list[nn.Parameter]:
    """The observer's linear head (``linear_head()``), refused with a clear error when it has none."""
    head = observer.linear_head()
    if not head:
        raise OptionError(f"optimizer: 'gauss-newton' needs an observer linear in its parameters (LinearObserver, "
                          f"or an encoded one); {type(observer).__name__} is not")
    return head


__all__ = ["FeedbackCoordinates", "PreconditionedGradientDescent", "SketchedPreconditioner", "gaussian_sketch",
           "head_blocks", "sketched_preconditioner"]
