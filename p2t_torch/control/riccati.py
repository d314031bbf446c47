"""Discrete algebraic Riccati equations, LQR and steady-state Kalman gains (our own solver, batched).

``solve_dare(A, B, Q, R)`` returns the stabilising ``X`` of

    X = A^T X A - A^T X B (R + B^T X B)^{-1} B^T X A + Q

by the structure-preserving doubling algorithm (SDA; Chu, Fan, Lin & Wang 2004), which converges
quadratically: ``A_{k+1} = A_k W^{-1} A_k``, ``G_{k+1} = G_k + A_k W^{-1} G_k A_k^T``,
``H_{k+1} = H_k + A_k^T H_k W^{-1} A_k`` with ``W = I + G_k H_k``, from ``A, B R^{-1} B^T, Q``; ``H → X``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.errors import OptionError, ShapeError, SolverError
from p2t_torch.validation import check_finite


def _symmetric(m: torch.Tensor) -> torch.Tensor:
    return 0.5 * (m + m.mT)


def check_weight(matrix: torch.Tensor, size: int, name: str, *, definite: bool) -> torch.Tensor:
    """Check a weight or covariance: shape ``(..., size, size)``, finite, symmetric, PSD (PD if ``definite``)."""
    if not isinstance(matrix, torch.Tensor) or matrix.shape[-2:] != (size, size):
        found = tuple(matrix.shape) if isinstance(matrix, torch.Tensor) else type(matrix).__name__
        raise ShapeError(f"{name}: expected shape (..., {size}, {size}), found {found}")
    check_finite(matrix, name)
    if not torch.allclose(matrix, matrix.mT, rtol=1e-8, atol=1e-10 * float(matrix.abs().max() + 1)):
        raise OptionError(f"{name}: expected a symmetric matrix")
    smallest = float(torch.linalg.eigvalsh(_symmetric(matrix).double()).min())
    scale = float(matrix.abs().max()) + 1e-300
    if (definite and smallest <= 0) or smallest < -1e-10 * scale:
        kind = "positive definite" if definite else "positive semi-definite"
        raise OptionError(f"{name}: expected a {kind} matrix, smallest eigenvalue {smallest:.3g}")
    return matrix


def check_system(a: torch.Tensor, b: torch.Tensor, a_name: str = "A", b_name: str = "B") -> tuple[int, int]:
    """Check ``A (..., n, n)`` and ``B (..., n, m)``; returns ``(n, m)``."""
    if not isinstance(a, torch.Tensor) or a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ShapeError(f"{a_name}: expected a square matrix (..., n, n), found "
                         f"{tuple(a.shape) if isinstance(a, torch.Tensor) else type(a).__name__}")
    if not isinstance(b, torch.Tensor) or b.ndim < 2 or b.shape[-2] != a.shape[-1]:
        raise ShapeError(f"{b_name}: expected shape (..., {a.shape[-1]}, m), found "
                         f"{tuple(b.shape) if isinstance(b, torch.Tensor) else type(b).__name__}")
    check_finite(a, a_name)
    check_finite(b, b_name)
    return a.shape[-1], b.shape[-1]


def solve_dare(a: torch.Tensor, b: torch.Tensor, q: torch.Tensor, r: torch.Tensor, *,
               tol: float = 1e-13, max_iter: int = 100) -> torch.Tensor:
    """Stabilising solution ``X (..., n, n)`` of the DARE for ``A (..., n, n)``, ``B (..., n, m)``,
    ``Q (..., n, n)`` PSD and ``R (..., m, m)`` PD; batched over leading dimensions.

    Raises:
        SolverError: when the iteration does not converge or the result does not stabilise
            ``A - B K`` (the pair is not stabilisable, or ``(Q, A)`` has unobservable modes on the
            unit circle).
    """
    n, m = check_system(a, b)
    check_weight(q, n, "Q", definite=False)
    check_weight(r, m, "R", definite=True)
    eye = torch.eye(n, dtype=a.dtype, device=a.device)
    a_k = a
    g_k = _symmetric(b @ torch.linalg.solve(r, b.mT))
    h_k = _symmetric(q)
    for _ in range(max_iter):
        w = eye + g_k @ h_k
        w_inv_a = torch.linalg.solve(w, a_k)  # W^{-1} A_k
        w_inv_g = torch.linalg.solve(w, g_k)  # W^{-1} G_k
        h_next = _symmetric(h_k + a_k.mT @ h_k @ w_inv_a)
        g_k = _symmetric(g_k + a_k @ w_inv_g @ a_k.mT)
        a_k = a_k @ w_inv_a
        change = torch.linalg.matrix_norm(h_next - h_k) / torch.linalg.matrix_norm(h_next).clamp(min=1e-300)
        h_k = h_next
        if not bool(torch.isfinite(h_k).all()):
            break
        if float(change.max()) <= tol:
            break
    if not bool(torch.isfinite(h_k).all()):
        raise SolverError("solve_dare (SDA): diverged: (A, B) is not stabilisable or (Q, A) is not detectable")
    gain = torch.linalg.solve(r + b.mT @ h_k @ b, b.mT @ h_k @ a)
    radius = torch.linalg.eigvals(a - b @ gain).abs().amax(-1)
    if float(radius.max()) >= 1.0:
        raise SolverError(f"solve_dare (SDA): no stabilising solution, rho(A - B K) = {float(radius.max()):.6f}; "
                          "(A, B) is not stabilisable or (Q, A) has unobservable modes on the unit circle")
    return h_k


def dare_residual(a, b, q, r, x) -> torch.Tensor:
    """``||A^T X A - A^T X B (R + B^T X B)^{-1} B^T X A + Q - X||_F`` (for checks and benchmarks)."""
    gain_term = a.mT @ x @ b @ torch.linalg.solve(r + b.mT @ x @ b, b.mT @ x @ a)
    return torch.linalg.matrix_norm(a.mT @ x @ a - gain_term + q - x)


@dataclass(frozen=True)
class LQRSolution:
    """``u = -K x`` minimises ``sum x^T Q x + u^T R u``; ``S`` the cost-to-go ``x^T S x``."""

    K: torch.Tensor  # (..., m, n)
    S: torch.Tensor  # (..., n, n)
    eigenvalues: torch.Tensor  # (..., n), of A - B K

    def __iter__(self):  # K, S, E = dlqr(...), as python-control
        return iter((self.K, self.S, self.eigenvalues))


def dlqr(a: torch.Tensor, b: torch.Tensor, q: torch.Tensor, r: torch.Tensor) -> LQRSolution:
    """Discrete LQR: ``K = (R + B^T S B)^{-1} B^T S A`` with ``u = -K x`` (python-control's convention).

    Args:
        a: ``A (..., n, n)``; b: ``B (..., n, m)``; q: ``Q (..., n, n)`` PSD; r: ``R (..., m, m)`` PD.
    """
    s = solve_dare(a, b, q, r)
    k = torch.linalg.solve(r + b.mT @ s @ b, b.mT @ s @ a)
    return LQRSolution(K=k, S=s, eigenvalues=torch.linalg.eigvals(a - b @ k))


@dataclass(frozen=True)
class KalmanGains:
    """Steady-state Kalman filter for ``x_{k+1} = A x_k + B u_k + w_k``, ``y_k = C x_k + v_k``.

    - filter form: ``x̂_{k|k} = x̂_{k|k-1} + L (y_k - C x̂_{k|k-1})``, ``L = P C^T (C P C^T + V)^{-1}``;
    - predictor form: ``x̂_{k+1|k} = A x̂_{k|k-1} + B u_k + L_p (y_k - C x̂_{k|k-1})``, ``L_p = A L``;
    - ``P``: the a-priori (predicted) error covariance, ``P_post = (I - L C) P`` the a-posteriori one.
    """

    filter_gain: torch.Tensor  # L (..., n, p)
    predictor_gain: torch.Tensor  # A L (..., n, p)
    P: torch.Tensor  # (..., n, n)
    P_post: torch.Tensor  # (..., n, n)


def dlqe(a: torch.Tensor, c: torch.Tensor, w: torch.Tensor, v: torch.Tensor) -> KalmanGains:
    """Steady-state Kalman gains from the dual DARE ``P = A P A^T - A P C^T (C P C^T + V)^{-1} C P A^T + W``.

    Args:
        a: ``A (..., n, n)``; c: ``C (..., p, n)``; w: process covariance ``W (..., n, n)`` PSD;
        v: measurement covariance ``V (..., p, p)`` PD.
    """
    if not isinstance(c, torch.Tensor) or c.ndim < 2:
        raise ShapeError("C: expected a matrix (..., p, n)")
    p = solve_dare(a.mT, c.mT, w, v)
    gain = torch.linalg.solve(c @ p @ c.mT + v, c @ p).mT  # P C^T (C P C^T + V)^{-1}
    eye = torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
    return KalmanGains(filter_gain=gain, predictor_gain=a @ gain, P=p, P_post=_symmetric((eye - gain @ c) @ p))
