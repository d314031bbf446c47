"""Kalman filters as ``nn.Module``s, batched over trajectories: linear (time-varying covariance) and extended.

Both keep a mean ``x̂ (B, n)`` and a covariance ``P (B, n, n)`` and alternate

    predict(u):  x̂ ← F(x̂, u),              P ← A P A^T + W      (A = ∂F/∂x at x̂)
    update(y):   K = P H^T (H P H^T + V)^{-1},  x̂ ← x̂ + K (y - h(x̂)),  P ← (I - K H) P (I - K H)^T + K V K^T

(the Joseph form keeps ``P`` symmetric positive definite). ``step(u, y)`` is one predict + update:
the filter-form estimate ``x̂_{k|k}`` from ``x̂_{k-1|k-1}``, the control ``u_{k-1}`` and the reading ``y_k``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.func import jacrev, vmap

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.validation import (
    as_matrices,
    as_tensor,
    check_finite,
    check_int,
    check_shape,
    check_system,
    check_weight,
)


class _GaussianFilter(nn.Module):
    """Shared state and the measurement update."""

    def __init__(self, state_dim: int, process_cov: torch.Tensor, measurement_cov: torch.Tensor):
        super().__init__()
        check_int(state_dim, "state_dim", low=1)
        process_cov = check_weight(process_cov, state_dim, "process_cov", definite=False)
        measurement_cov = as_tensor(measurement_cov, "measurement_cov")
        if measurement_cov.ndim != 2:
            raise ShapeError(f"measurement_cov: expected a matrix (p, p), found shape {tuple(measurement_cov.shape)}")
        measurement_cov = check_weight(measurement_cov.to(process_cov), measurement_cov.shape[-1], "measurement_cov",
                                       definite=True)
        self.state_dim = state_dim
        self.register_buffer("W", process_cov.clone())
        self.register_buffer("V", measurement_cov.clone())
        self.register_buffer("mean", process_cov.new_zeros(0, state_dim), persistent=False)
        self.register_buffer("cov", process_cov.new_zeros(0, state_dim, state_dim), persistent=False)

    def reset(self, mean: torch.Tensor, cov: torch.Tensor | None = None) -> torch.Tensor:
        """Start ``B`` filters at ``mean (B, n)`` with ``cov (B, n, n)`` or ``(n, n)`` (default ``W``)."""
        mean = check_finite(check_shape(mean, (None, self.state_dim), "mean"), "mean")
        self.mean = mean.to(self.W).clone()
        if cov is not None:
            cov = check_weight(cov, self.state_dim, "cov", definite=False)
            if cov.ndim not in (2, 3) or (cov.ndim == 3 and cov.shape[0] != mean.shape[0]):
                raise ShapeError(f"cov: expected shape ({self.state_dim}, {self.state_dim}) or "
                                 f"({mean.shape[0]}, {self.state_dim}, {self.state_dim}), found {tuple(cov.shape)}")
        cov = self.W if cov is None else cov.to(self.W)
        self.cov = cov.expand(mean.shape[0], self.state_dim, self.state_dim).clone()
        return self.mean

    def _running(self, name: str) -> int:
        """The number of running filters; refuses before :meth:`reset`."""
        if self.mean.shape[0] == 0:
            raise OptionError(f"{name}: no filter is running; call reset(mean) first")
        return self.mean.shape[0]

    def _update(self, y: torch.Tensor, predicted: torch.Tensor, jacobian: torch.Tensor) -> torch.Tensor:
        innovation_cov = jacobian @ self.cov @ jacobian.mT + self.V
        gain = torch.linalg.solve(innovation_cov, jacobian @ self.cov).mT  # P H^T S^{-1}
        self.mean = self.mean + (gain @ (y - predicted).unsqueeze(-1)).squeeze(-1)
        eye = torch.eye(self.state_dim, dtype=self.cov.dtype, device=self.cov.device)
        joseph = eye - gain @ jacobian
        self.cov = joseph @ self.cov @ joseph.mT + gain @ self.V @ gain.mT
        return self.mean

    def step(self, u: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Predict with ``u_{k-1} (B, m)``, update with ``y_k (B, p)``; returns ``x̂_{k|k} (B, n)``."""
        self.predict(u)
        return self.update(y)


class KalmanFilter(_GaussianFilter):
    """Linear Kalman filter for ``x_{k+1} = A x_k + B u_k + w``, ``y_k = C x_k + v``, ``w ~ N(0, W)``, ``v ~ N(0, V)``.

    Args:
        A: ``(n, n)``; B: ``(n, m)``; C: ``(p, n)``; process_cov: ``W (n, n)``; measurement_cov: ``V (p, p)``.
    """

    def __init__(self, A: torch.Tensor, B: torch.Tensor, C: torch.Tensor, process_cov: torch.Tensor,
                 measurement_cov: torch.Tensor):
        A, B, C, process_cov, measurement_cov = as_matrices(A=A, B=B, C=C, process_cov=process_cov,  # noqa: N806
                                                            measurement_cov=measurement_cov)
        n, _ = check_system(A, B)
        if C.ndim != 2 or C.shape[1] != n:
            raise ShapeError(f"C: expected shape (p, {n}), found {tuple(C.shape)}")
        if measurement_cov.shape[-2:] != (C.shape[0], C.shape[0]):
            raise ShapeError(f"measurement_cov: expected shape ({C.shape[0]}, {C.shape[0]}) to match C's "
                             f"{C.shape[0]} outputs, found {tuple(measurement_cov.shape)}")
        super().__init__(n, process_cov, measurement_cov)
        self.register_buffer("A", A.clone())
        self.register_buffer("B", B.clone())
        self.register_buffer("C", C.clone())

    def predict(self, u: torch.Tensor) -> torch.Tensor:
        """Time update with ``u (B, m)``; returns the predicted ``x̂ (B, n)``."""
        u = check_shape(u, (self._running("u"), self.B.shape[1]), "u")
        self.mean = self.mean @ self.A.mT + u.to(self.A) @ self.B.mT
        self.cov = self.A @ self.cov @ self.A.mT + self.W
        return self.mean

    def update(self, y: torch.Tensor) -> torch.Tensor:
        """Measurement update with ``y (B, p)``; returns ``x̂_{k|k} (B, n)``."""
        y = check_finite(check_shape(y, (self._running("y"), self.C.shape[0]), "y"), "y")
        return self._update(y.to(self.A), self.mean @ self.C.mT, self.C.expand(self.mean.shape[0], *self.C.shape))


class ExtendedKalmanFilter(_GaussianFilter):
    """EKF for ``x_{k+1} = F(x_k, u_k) + w``, ``y_k = h(x_k) + v``; Jacobians by autograd (``torch.func``).

    Args:
        dynamics: discrete ``F(x (n,), u (m,)) -> (n,)`` (batched by ``vmap``).
        measurement: ``h(x (n,)) -> (p,)``.
        state_dim: ``n``; process_cov: ``W (n, n)``; measurement_cov: ``V (p, p)``.
    """

    def __init__(self, dynamics: Callable, measurement: Callable, *, state_dim: int, process_cov: torch.Tensor,
                 measurement_cov: torch.Tensor):
        super().__init__(state_dim, process_cov, measurement_cov)
        self.dynamics, self.measurement = dynamics, measurement
        self._dynamics_jacobian = vmap(jacrev(dynamics, argnums=0))
        self._measurement_jacobian = vmap(jacrev(measurement))

    def predict(self, u: torch.Tensor) -> torch.Tensor:
        u = u.to(self.W)
        jacobian = self._dynamics_jacobian(self.mean, u)
        self.mean = vmap(self.dynamics)(self.mean, u)
        self.cov = jacobian @ self.cov @ jacobian.mT + self.W
        return self.mean

    def update(self, y: torch.Tensor) -> torch.Tensor:
        return self._update(y.to(self.W), vmap(self.measurement)(self.mean), self._measurement_jacobian(self.mean))
