"""Discrete algebraic Riccati equations, LQR and steady-state Kalman gains (our own solver, batched).

``solve_dare(A, B, Q, R)`` returns the stabilising ``X`` of

    X = A^T X A - A^T X B (R + B^T X B)^{-1} B^T X A + Q

by the structure-preserving doubling algorithm (SDA; Chu, Fan, Lin & Wang 2004), which converges
quadratically: ``A_{k+1} = A_k W^{-1} A_k``, ``G_{k+1} = G_k + A_k W^{-1} G_k A_k^T``,
``H_{k+1} = H_k + A_k^T H_k W^{-1} A_k`` with ``W = I + G_k H_k``, from ``A, B R^{-1} B^T, Q``; ``H → X``.

``dlqr`` and ``dlqe`` take python-control's call styles: numpy arrays or tensors, a scalar for a
``1 x 1`` matrix (``R = 0.1``), ``dlqr(A, B, Q, R[, N])``, ``dlqe(A, C, W, V)`` or python-control's
``dlqe(A, G, C, QN, RN)``, and results that unpack and index as python-control's (``K, S, E``;
``L, P, E`` with ``L`` the predictor gain). Results are tensors (``np.asarray`` reads them).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.errors import OptionError, ShapeError, SolverError
from p2t_torch.validation import as_matrices, check_finite, check_int, check_number, check_system, check_weight


def _symmetric(m: torch.Tensor) -> torch.Tensor:
    return 0.5 * (m + m.mT)


def _check_iteration(tol: float, max_iter: int) -> None:
    check_number(tol, "tol", low=0.0, strict=True)
    check_int(max_iter, "max_iter", low=1)


def _doubling(a: torch.Tensor, b: torch.Tensor, q: torch.Tensor, r: torch.Tensor, *, tol: float, max_iter: int,
              failure: str) -> torch.Tensor:
    """SDA on checked inputs; ``failure`` says, in the caller's names, why a solution can be missing."""
    n = a.shape[-1]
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
        raise SolverError(f"Riccati equation (SDA): diverged: {failure}")
    gain = torch.linalg.solve(r + b.mT @ h_k @ b, b.mT @ h_k @ a)
    radius = torch.linalg.eigvals(a - b @ gain).abs().amax(-1)
    if float(radius.max()) >= 1.0:
        raise SolverError(f"Riccati equation (SDA): no stabilising solution (closed-loop spectral radius "
                          f"{float(radius.max()):.6f}): {failure}")
    return h_k


def solve_dare(a: torch.Tensor, b: torch.Tensor, q: torch.Tensor, r: torch.Tensor, *,
               tol: float = 1e-13, max_iter: int = 100) -> torch.Tensor:
    """Stabilising solution ``X (..., n, n)`` of the DARE for ``A (..., n, n)``, ``B (..., n, m)``,
    ``Q (..., n, n)`` PSD and ``R (..., m, m)`` PD; batched over leading dimensions.

    Raises:
        SolverError: when the iteration does not converge or the result does not stabilise
            ``A - B K`` (the pair is not stabilisable, or ``(Q, A)`` has unobservable modes on the
            unit circle).
    """
    a, b, q, r = as_matrices(A=a, B=b, Q=q, R=r)
    _check_iteration(tol, max_iter)
    n, m = check_system(a, b)
    check_weight(q, n, "Q", definite=False)
    check_weight(r, m, "R", definite=True)
    return _doubling(a, b, q, r, tol=tol, max_iter=max_iter,
                     failure="(A, B) is not stabilisable or (Q, A) has unobservable modes on the unit circle")


def dare_residual(a, b, q, r, x) -> torch.Tensor:
    """``||A^T X A - A^T X B (R + B^T X B)^{-1} B^T X A + Q - X||_F`` (for checks and benchmarks)."""
    gain_term = a.mT @ x @ b @ torch.linalg.solve(r + b.mT @ x @ b, b.mT @ x @ a)
    return torch.linalg.matrix_norm(a.mT @ x @ a - gain_term + q - x)


class _Unpackable:
    """Unpacks and indexes as the tuple python-control returns (``_fields`` in order)."""

    _fields: tuple[str, ...] = ()

    def __iter__(self):
        return iter(tuple(getattr(self, field) for field in self._fields))

    def __getitem__(self, index):
        return tuple(self)[index]

    def __len__(self) -> int:
        return len(self._fields)


@dataclass(frozen=True)
class LQRSolution(_Unpackable):
    """``u = -K x`` minimises ``sum x^T Q x + u^T R u + 2 x^T N u``; ``S`` the cost-to-go ``x^T S x``.

    ``K, S, E = dlqr(...)`` and ``dlqr(...)[0]`` work as in python-control.
    """

    K: torch.Tensor  # (..., m, n)
    S: torch.Tensor  # (..., n, n)
    eigenvalues: torch.Tensor  # (..., n), of A - B K
    _fields = ("K", "S", "eigenvalues")


def dlqr(A, B, Q, R, N=None) -> LQRSolution:  # noqa: N803 - the control literature's names
    """Discrete LQR: ``K = (R + B^T S B)^{-1} (B^T S A + N^T)`` with ``u = -K x`` (python-control's convention).

    Args:
        A: ``(..., n, n)``; B: ``(..., n, m)``; Q: ``(..., n, n)``; R: ``(..., m, m)`` positive definite;
        N: cross weight ``(..., n, m)`` (default 0), with ``[[Q, N], [N^T, R]]`` positive semi-definite.
            Tensors or numpy arrays; a scalar for a ``1 x 1`` matrix.

    Raises:
        ShapeError, NonFiniteError, OptionError: naming ``A``, ``B``, ``Q``, ``R`` or ``N``.
        SolverError: when no stabilising solution exists.
    """
    named = dict(A=A, B=B, Q=Q, R=R) | ({} if N is None else dict(N=N))
    matrices = as_matrices(**named)
    a, b, q, r = matrices[:4]
    n, m = check_system(a, b)
    check_weight(r, m, "R", definite=True)
    if N is None:
        check_weight(q, n, "Q", definite=False)
        a_bar, q_bar, cross = a, q, None
    else:
        cross = matrices[4]
        if cross.shape[-2:] != (n, m):
            raise ShapeError(f"N: expected shape (..., {n}, {m}), found {tuple(cross.shape)}")
        check_finite(cross, "N")
        check_weight(q, n, "Q", definite=False)
        r_inv_nt = torch.linalg.solve(r, cross.mT)  # R^{-1} N^T
        a_bar, q_bar = a - b @ r_inv_nt, _symmetric(q - cross @ r_inv_nt)
        if float(torch.linalg.eigvalsh(q_bar.double()).min()) < -1e-10 * (float(q.abs().max()) + 1e-300):
            raise OptionError("N: [[Q, N], [N^T, R]] is not positive semi-definite (Q - N R^-1 N^T has a negative "
                              "eigenvalue)")
    s = _doubling(a_bar, b, q_bar, r, tol=1e-13, max_iter=100,
                  failure="(A, B) is not stabilisable or (Q, A) has unobservable modes on the unit circle")
    k = torch.linalg.solve(r + b.mT @ s @ b, b.mT @ s @ a + (0 if cross is None else cross.mT))
    return LQRSolution(K=k, S=s, eigenvalues=torch.linalg.eigvals(a - b @ k))


@dataclass(frozen=True)
class KalmanGains(_Unpackable):
    """Steady-state Kalman filter for ``x_{k+1} = A x_k + B u_k + w_k``, ``y_k = C x_k + v_k``.

    - filter form: ``x̂_{k|k} = x̂_{k|k-1} + L (y_k - C x̂_{k|k-1})``, ``L = P C^T (C P C^T + V)^{-1}``;
    - predictor form: ``x̂_{k+1|k} = A x̂_{k|k-1} + B u_k + L_p (y_k - C x̂_{k|k-1})``, ``L_p = A L``;
    - ``P``: the a-priori (predicted) error covariance, ``P_post = (I - L C) P`` the a-posteriori one.

    ``L, P, E = dlqe(...)`` unpacks as python-control's: its ``L`` is the **predictor** gain ``L_p``
    here (``E`` the eigenvalues of ``A - L_p C``); the filter gain is :attr:`filter_gain`.
    """

    filter_gain: torch.Tensor  # L (..., n, p)
    predictor_gain: torch.Tensor  # A L (..., n, p)
    P: torch.Tensor  # (..., n, n)
    P_post: torch.Tensor  # (..., n, n)
    eigenvalues: torch.Tensor  # (..., n), of A - L_p C
    _fields = ("predictor_gain", "P", "eigenvalues")


def dlqe(A, *matrices) -> KalmanGains:  # noqa: N803 - the control literature's names
    """Steady-state Kalman gains from the dual DARE ``P = A P A^T - A P C^T (C P C^T + V)^{-1} C P A^T + W``.

    Two call styles:

    - ``dlqe(A, C, W, V)``: process covariance ``W (..., n, n)`` PSD, measurement covariance
      ``V (..., p, p)`` PD, ``C (..., p, n)``;
    - ``dlqe(A, G, C, QN, RN)`` (python-control): ``W = G QN G^T`` for noise ``G w`` with ``w ~ N(0, QN)``,
      ``V = RN``.

    Tensors or numpy arrays; a scalar for a ``1 x 1`` matrix. Errors name the arguments as passed.

    Raises:
        ShapeError, NonFiniteError, OptionError: naming the argument.
        SolverError: when ``(A, C)`` is not detectable (or the noise leaves modes on the unit circle unexcited).
    """
    if len(matrices) == 3:
        a, c, w, v = as_matrices(A=A, C=matrices[0], W=matrices[1], V=matrices[2])
        w_name, v_name = "W", "V"
    elif len(matrices) == 4:
        a, g, c, qn, v = as_matrices(A=A, G=matrices[0], C=matrices[1], QN=matrices[2], RN=matrices[3])
        check_system(a, g, "A", "G")
        check_weight(qn, g.shape[-1], "QN", definite=False)
        w, w_name, v_name = _symmetric(g @ qn @ g.mT), "G QN G^T", "RN"
    else:
        raise OptionError(f"dlqe: expected dlqe(A, C, W, V) or dlqe(A, G, C, QN, RN), found {1 + len(matrices)} "
                          "arguments")
    if a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ShapeError(f"A: expected a square matrix (..., n, n), found {tuple(a.shape)}")
    n = a.shape[-1]
    if c.shape[-1] != n:
        raise ShapeError(f"C: expected shape (..., p, {n}) to match A, found {tuple(c.shape)}")
    check_finite(a, "A")
    check_finite(c, "C")
    check_weight(w, n, w_name, definite=False)
    check_weight(v, c.shape[-2], v_name, definite=True)
    p = _doubling(a.mT, c.mT, w, v, tol=1e-13, max_iter=100,
                  failure=f"(A, C) is not detectable or ({w_name}, A) leaves modes on the unit circle unexcited")
    gain = torch.linalg.solve(c @ p @ c.mT + v, c @ p).mT  # P C^T (C P C^T + V)^{-1}
    eye = torch.eye(n, dtype=a.dtype, device=a.device)
    predictor = a @ gain
    return KalmanGains(filter_gain=gain, predictor_gain=predictor, P=p, P_post=_symmetric((eye - gain @ c) @ p),
                       eigenvalues=torch.linalg.eigvals(a - predictor @ c))
