"""A virtual sensor feeding a steady-state Kalman filter: the camera replaces the teacher's encoders.

The sensor reads the measurement the teacher's encoders would give from each image, ``s(y) = W y + c``
(``q`` outputs, ridge least squares on the demonstrations), and a Kalman filter on a *given* model of
the plant (the teacher's nominal ``A, B``, its measurement matrix ``C`` and process covariance) fuses
those readings with its prediction:

    x̂⁻ = A x̂_k + B u_k,    x̂_{k+1} = x̂⁻ + M (s(y_{k+1}) - C x̂⁻),

with ``M`` the steady-state filter-form gain of ``(A, C, W, V)`` (:func:`~p2t_torch.control.dlqe`) and the
measurement covariance ``V`` read from the sensor's residuals on held-out trajectories. Unlike the
paper's observer, which regresses the dynamics from pixels, this one regresses only the read-out and
takes the dynamics from the model (torchfilter's "virtual sensor" pattern, in its linear form). Put an
encoder in front (``p2t.models.EncodedObserver``) for a neural sensor on its features.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from p2t_torch.control import dlqe
from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.observers.base import Observer, Regression, register_observer
from p2t_torch.pixels import as_intensities
from p2t_torch.regression import RegressionProblem, Regressors
from p2t_torch.validation import as_matrices, check_finite, check_nonnegative, check_shape, check_system, check_weight


@register_observer("sensor-filter")
class SensorFilterObserver(Observer):
    """``x̂_{k+1} = x̂⁻ + M (W y_{k+1} + c - C x̂⁻)``, ``x̂⁻ = A x̂_k + B u_k`` (see the module docstring).

    Args:
        A: the model's ``(n, n)``; B: ``(n, m)``; C: the measured outputs ``(q, n)`` (for the cart-pole's
            encoders, the rows of ``x`` and ``θ``).
        process_cov: ``W (n, n)``, PSD, the filter's process covariance.
        obs_dim: ``p``, pixels (or features) per image.
        measurement_cov: ``V (q, q)`` until a fit measures it (default ``I``).

    The read-out ``W (q, p)`` and ``c (q,)`` are parameters and start at zero; ``A, B, C``, the covariances
    and the gain ``M (n, q)`` are buffers (saved with the state dict).
    """

    def __init__(self, *, A, B, C, process_cov, obs_dim: int, measurement_cov=None):  # noqa: N803
        a, b, c, w = as_matrices(A=A, B=B, C=C, process_cov=process_cov)
        n, m = check_system(a, b)
        if c.ndim != 2 or c.shape[1] != n:
            raise ShapeError(f"C: expected shape (q, {n}), found {tuple(c.shape)}")
        w = check_weight(w, n, "process_cov", definite=False)
        super().__init__(state_dim=n, obs_dim=obs_dim, input_dim=m)
        self.measurement_dim = q = c.shape[0]
        v = torch.eye(q, dtype=torch.float64) if measurement_cov is None else as_matrices(
            measurement_cov=measurement_cov)[0]
        v = check_weight(v.to(torch.float64), q, "measurement_cov", definite=True)
        for name, value in (("A", a), ("B", b), ("C", c), ("process_cov", w), ("measurement_cov", v)):
            self.register_buffer(name, value.to(torch.float64).clone())
        self.register_buffer("filter_gain", self._steady_gain(v))
        self.W = nn.Parameter(torch.zeros(q, obs_dim))
        self.c = nn.Parameter(torch.zeros(q))

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "obs_dim": self.obs_dim,
                **{name: getattr(self, name).tolist() for name in ("A", "B", "C", "process_cov", "measurement_cov")}}

    @classmethod
    def build(cls, **fields) -> SensorFilterObserver:
        return cls(**{name: torch.tensor(value, dtype=torch.float64) if isinstance(value, list) else value
                      for name, value in fields.items()})

    def _steady_gain(self, measurement_cov: torch.Tensor) -> torch.Tensor:
        """The filter-form steady-state gain ``M (n, q)`` of ``(A, C, W, V)``."""
        like = self.A
        gains = dlqe(self.A.to(torch.float64), self.C.to(torch.float64), self.process_cov.to(torch.float64),
                     measurement_cov.to(torch.float64))
        return gains.filter_gain.to(like)

    def set_measurement_cov(self, measurement_cov: torch.Tensor) -> SensorFilterObserver:
        """Set ``V (q, q)`` (positive definite) and the steady-state gain ``M`` that follows from it."""
        v = check_weight(torch.as_tensor(measurement_cov, dtype=torch.float64), self.measurement_dim,
                         "measurement_cov", definite=True)
        self.measurement_cov.copy_(v.to(self.measurement_cov))
        self.filter_gain.copy_(self._steady_gain(v))
        return self

    # -- running ---------------------------------------------------------------------------------

    def measure(self, y: torch.Tensor) -> torch.Tensor:
        """The sensor's reading ``W y + c``, shape ``(B, q)``, of intensities ``y (B, p)`` (cast to ``W``'s dtype)."""
        return y.to(self.W.dtype) @ self.W.t() + self.c

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        predicted = x @ self.A.t().to(x.dtype)
        if self.input_dim > 0:
            predicted = predicted + u @ self.B.t().to(x.dtype)
        innovation = y_next @ self.W.t() + self.c - predicted @ self.C.t().to(x.dtype)
        return predicted + innovation @ self.filter_gain.t().to(x.dtype)

    def pixel_gains(self) -> list[nn.Parameter]:
        return [self.W]

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        """``(I - M C)(A - B K)`` (``(I - M C) A`` without a gain), shape ``(n, n)``, detached."""
        dynamics = self.A.detach()
        if gain is not None:
            dynamics = dynamics - self.B.detach() @ self._check_feedback_gain(gain).to(dynamics)
        eye = torch.eye(self.state_dim, dtype=dynamics.dtype, device=dynamics.device)
        return (eye - self.filter_gain.detach().to(dynamics) @ self.C.to(dynamics)) @ dynamics

    # -- fitting ---------------------------------------------------------------------------------

    def fit(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor, *,
            measurements: torch.Tensor | None = None, l1: float = 0.0, ridge: float = 0.0, held_out: float = 0.2,
            solver: str = "auto", **solver_options) -> SensorFilterObserver:
        """Fit the read-out ``min ||W y_k + c - s_k||^2 + l1 ||W||_1 + ridge ||W||_F^2`` over every frame but the
        first of each trajectory, then set ``V`` and ``M``.

        Args:
            states: the teacher's estimates ``(B, T, n)``; the read-out's targets ``s = C x̂`` unless
                ``measurements`` are given.
            inputs: ``(B, T-1, m)`` (checked, not used: the dynamics are the model's).
            observations: images ``(B, T, p)`` (intensities or ``uint8`` codes).
            measurements: what the teacher's sensors read, ``(B, T, q)`` (e.g. its encoders).
            l1, ridge: penalties on ``W``; solver, solver_options: as :meth:`LinearObserver.fit
                <p2t_torch.observers.linear.LinearObserver.fit>`.
            held_out: the fraction of trajectories (the last ones) whose residuals give ``V``: the read-out
                is fitted without them first, ``V`` is their residuals' second moment, and the read-out is
                then refitted on every trajectory. ``0``: ``V`` from the training residuals (optimistic).

        Returns:
            ``self``, with :attr:`fit_report` (of the final fit on every trajectory).
        """
        states, inputs, observations, batch, horizon = self._check_fit_data(states, inputs, observations)
        if measurements is None:
            measurements = states @ self.C.to(states).mT
        measurements = check_finite(check_shape(measurements, (batch, horizon, self.measurement_dim),
                                                "measurements"), "measurements")
        held_out = check_nonnegative(held_out, "held_out")
        if held_out >= 1:
            raise OptionError(f"held_out: expected a fraction in [0, 1), found {held_out!r}")
        options = dict(solver=solver, solver_options=solver_options, measurements=measurements, l1=l1, ridge=ridge)
        count = math.ceil(held_out * batch) if held_out > 0 else 0
        if count and count >= batch:
            raise OptionError(f"held_out: {held_out} of {batch} trajectories leaves none to fit on; give more "
                              "trajectories or held_out=0")
        rows = slice(batch - count, batch) if count else slice(0, batch)
        if count:
            first = slice(0, batch - count)
            self.fit_regression(states[first], inputs[first] if inputs is not None else None, observations[first],
                                **{**options, "measurements": measurements[first]})
            residuals = self._residuals(observations[rows], measurements[rows])
        self.fit_regression(states, inputs, observations, **options)
        if not count:
            residuals = self._residuals(observations, measurements)
        covariance = residuals.mT @ residuals / max(residuals.shape[0], 1)
        floor = 1e-12 * max(float(covariance.diagonal().max()), 1e-12)
        self.set_measurement_cov(covariance + floor * torch.eye(self.measurement_dim, dtype=covariance.dtype))
        return self

    def _residuals(self, observations: torch.Tensor, measurements: torch.Tensor) -> torch.Tensor:
        """``W y_k + c - s_k`` over frames ``2..T`` of every trajectory, ``(N, q)``, in float64."""
        with torch.no_grad():
            images = as_intensities(observations[:, 1:], torch.float64).reshape(-1, self.obs_dim)
            readings = images @ self.W.detach().to(torch.float64).mT + self.c.detach().to(torch.float64)
        return readings - measurements[:, 1:].reshape(-1, self.measurement_dim).to(torch.float64)

    def regression(self, states, inputs, observations, *, measurements, l1=0.0, ridge=0.0) -> Regression:
        """Blocks ``offset`` (1) and the pixels ``y_{k+1}``; targets the measurements ``s_{k+1}``."""
        l1, ridge = check_nonnegative(l1, "l1"), check_nonnegative(ridge, "ridge")
        pixels, kept = self._pixel_block(observations, l1=l1, ridge=ridge)
        targets = measurements[:, 1:].reshape(-1, self.measurement_dim).to(dtype=torch.float64,
                                                                           device=observations.device)
        problem = RegressionProblem(targets=targets, blocks=[Regressors("offset", targets.new_ones(len(targets), 1))],
                                    pixels=pixels)
        return Regression(problem, kept)

    def load_solution(self, coefficients: dict, pixel_gain: torch.Tensor, context: dict) -> torch.Tensor:
        """``W, c`` from the pixel gain and the ``offset`` block; returns ``(I - M C) A`` for the report."""
        self.W.copy_(pixel_gain.to(self.W))
        self.c.copy_(coefficients["offset"][:, 0].to(self.c))
        return self.internal_dynamics()


__all__ = ["SensorFilterObserver"]
