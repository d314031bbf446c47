"""The teacher: LQR state feedback on a Kalman estimate from partial, noisy measurements (LQG)."""

from __future__ import annotations

import torch
from torch import nn

from p2t_torch.control.kalman import _GaussianFilter
from p2t_torch.errors import OptionError
from p2t_torch.validation import check_finite, check_number, check_shape


class LQGPolicy(nn.Module):
    """``u_k = clip(-K x̂_{k|k})`` with ``x̂`` from a Kalman filter (or EKF) on the measurements.

    Same interface as :class:`~p2t_torch.OutputFeedbackPolicy`, so teachers and students swap in a
    rollout: ``reset(x̂_0) -> u_0``; ``step(y_{k+1}) -> u_{k+1}`` (predict with the last control, update
    with the reading, feed back). :attr:`estimate` holds ``x̂ (B, n)``: what a demonstration records.

    Args:
        filter: a :class:`KalmanFilter` or :class:`ExtendedKalmanFilter`.
        gain: ``K (m, n)``, ``u = -K x̂``.
        limit: ``|u| <= limit`` applied to the commanded control (``None``: no limit).
    """

    def __init__(self, filter: _GaussianFilter, gain: torch.Tensor, limit: float | None = None):
        super().__init__()
        if not isinstance(filter, _GaussianFilter):
            raise OptionError(f"filter: expected a KalmanFilter or ExtendedKalmanFilter, found {type(filter).__name__}")
        gain = check_finite(check_shape(gain, (None, filter.state_dim), "gain"), "gain")
        if limit is not None:
            limit = check_number(limit, "limit", low=0.0, strict=True)
        self.filter = filter
        self.register_buffer("K", gain.to(filter.W).clone())
        self.limit = limit
        self.register_buffer("last_control", gain.new_zeros(0, gain.shape[0]), persistent=False)

    @property
    def estimate(self) -> torch.Tensor:
        return self.filter.mean

    def _control(self) -> torch.Tensor:
        u = -self.filter.mean @ self.K.mT
        if self.limit is not None:
            u = u.clamp(-self.limit, self.limit)
        self.last_control = u
        return u

    def reset(self, initial_estimate: torch.Tensor, cov: torch.Tensor | None = None) -> torch.Tensor:
        """Start ``B`` loops at ``x̂_0 (B, n)``; returns ``u_0 (B, m)``."""
        self.filter.reset(initial_estimate, cov)
        return self._control()

    def step(self, measurement: torch.Tensor) -> torch.Tensor:
        """Read ``y_{k+1} (B, p)``; returns ``u_{k+1} (B, m)``."""
        self.filter.step(self.last_control, measurement)
        return self._control()

    def forward(self, measurement: torch.Tensor) -> torch.Tensor:
        return self.step(measurement)
