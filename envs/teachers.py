"""Teachers for the pixel cart-pole, designed on the nominal model (the plant differs: see PixelCartPole), and
the recipes by which collection workers build them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.envs.swing_up import SwingUpReference
from torch import nn

from p2t_torch.control import ExtendedKalmanFilter, KalmanFilter, LQGPolicy, TrajectoryTracker, dlqr, linearize
from p2t_torch.errors import OptionError
from p2t_torch.validation import check_number

f64 = dict(dtype=torch.float64)


def lqg_teacher(nominal: CartPoleParameters | None = None, *, dt: float = 1.0 / 60.0, substeps: int = 2,
                state_weights=(50.0, 100.0, 1.0, 1.0), control_weight: float = 0.1,
                process_cov=(1.0, 1.0, 5.0, 5.0), measurement_cov=(2.0, 2.0)) -> LQGPolicy:
    """The paper's LQG teacher: LQR ``Q = diag(50, 100, 1, 1)``, ``R = 0.1`` on the nominal model linearised
    at upright, and a Kalman filter on the two encoders with the authors' covariances; ``|u| <= 10 N``."""
    nominal = nominal or CartPoleParameters.dm_control()
    a, b = linearize(discrete_cartpole(nominal, dt, substeps), torch.zeros(4, **f64), torch.zeros(1, **f64))
    gain = dlqr(a, b, torch.diag(torch.tensor(state_weights, **f64)), torch.tensor([[control_weight]], **f64)).K
    c = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]], **f64)
    kalman = KalmanFilter(a, b, c, torch.diag(torch.tensor(process_cov, **f64)),
                          torch.diag(torch.tensor(measurement_cov, **f64)))
    return LQGPolicy(kalman, gain, limit=nominal.force_limit)


class SwingUpTeacher(TrajectoryTracker):
    """The swing-up teacher: TVLQR along a :class:`~p2t.envs.swing_up.SwingUpReference` with an EKF on the encoders,
    then the LQR at upright.

    The encoders read ``θ`` wrapped to ``[-π, π)`` while the reference runs from ``π`` down to ``0``, so each
    encoder angle is unwrapped to within ``π`` of the estimate (at reset: of the reference's start), and
    the estimates stay continuous along the swing; the student regresses on them.

    ``excitation``: the standard deviation (N) of white noise added to the command once the reference has
    ended (seeded by ``seed`` at every reset; the noisy, clipped command is what the filter is fed and what
    a demonstration records). Demonstrations that only hold the pole still leave the images near upright
    almost constant, and a student fitted on them trusts its own prediction there over the camera.
    ``swing_excitation``: the same along the reference (the TVLQR corrects what it pushes off): the
    demonstrations then cover a tube around the reference instead of one path (noise injected into the
    supervisor, as DART does: Laskey et al. 2017).
    """

    def __init__(self, *args, excitation: float = 0.0, swing_excitation: float = 0.0, seed: int = 0, **kwargs):
        super().__init__(*args, **kwargs)
        self.excitation, self.seed = float(check_number(excitation, "excitation", low=0.0)), int(seed)
        self.swing_excitation = float(check_number(swing_excitation, "swing_excitation", low=0.0))
        self.generator = torch.Generator().manual_seed(self.seed)

    def reset(self, initial_estimate: torch.Tensor, cov: torch.Tensor | None = None) -> torch.Tensor:
        start = initial_estimate.clone()
        start[..., 1] = _unwrap(start[..., 1], self.x_ref[0, 1])
        self.generator.manual_seed(self.seed)
        return super().reset(start, cov)

    def _control(self) -> torch.Tensor:
        u = super()._control()
        scale = self.excitation if self.time >= self.u_ref.shape[0] else self.swing_excitation
        if scale > 0:
            noise = torch.randn(u.shape, generator=self.generator, dtype=torch.float64).to(u)
            u = u + scale * noise
            if self.limit is not None:
                u = u.clamp(-self.limit, self.limit)
            self.last_control = u
        return u

    def step(self, measurement: torch.Tensor) -> torch.Tensor:
        measurement = measurement.clone()
        measurement[..., 1] = _unwrap(measurement[..., 1], self.filter.mean[..., 1])
        return super().step(measurement)


def filter_along(teacher: TrajectoryTracker, encoders: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """The teacher's estimates along rollouts that another policy drove: its filter fed the encoder readings
    ``(B, T, 2)`` and the commands that were applied ``(B, T-1, m)`` instead of its own, ``(B, T, n)``.

    It starts, as in a demonstration, from the first readings with zero rates; on the teacher's own rollout
    (its commands) this is the demonstration's estimates. What DAgger labels a student's rollouts with.
    """
    return filter_path(teacher, encoders, commands)[0].numpy()


def filter_path(teacher: TrajectoryTracker, encoders: np.ndarray, commands: np.ndarray
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`filter_along` with the filter's covariances: means ``(B, T, n)`` and covariances ``(B, T, n, n)``."""
    encoders, commands = np.asarray(encoders, dtype=np.float64), np.asarray(commands, dtype=np.float64)
    if encoders.ndim != 3 or encoders.shape[2] != 2:
        raise OptionError(f"encoders: expected shape (B, T, 2), found {encoders.shape}")
    batch, horizon, _ = encoders.shape
    if commands.ndim != 3 or commands.shape[:2] != (batch, horizon - 1):
        raise OptionError(f"commands: expected shape ({batch}, {horizon - 1}, m), found {commands.shape}")
    readings, applied = torch.from_numpy(encoders), torch.from_numpy(commands)
    teacher.reset(torch.cat([readings[:, 0], readings.new_zeros(batch, 2)], dim=1))
    means, covs = [teacher.estimate.clone()], [teacher.filter.cov.clone()]
    for k in range(1, horizon):
        teacher.last_control = applied[:, k - 1]
        teacher.step(readings[:, k])
        means.append(teacher.estimate.clone())
        covs.append(teacher.filter.cov.clone())
    return torch.stack(means, dim=1), torch.stack(covs, dim=1)


def _unwrap(angle: torch.Tensor, near: torch.Tensor) -> torch.Tensor:
    """``angle + 2π j`` with the integer ``j`` that brings it within ``π`` of ``near``."""
    return angle + 2 * math.pi * torch.round((near - angle) / (2 * math.pi))


def swing_up_teacher(reference: SwingUpReference, nominal: CartPoleParameters | None = None, *,
                     substeps: int = 3, process_cov=(0.1, 0.1, 1.0, 1.0), measurement_cov=(0.01, 0.01),
                     excitation: float = 0.0, swing_excitation: float = 0.0, seed: int = 0) -> SwingUpTeacher:
    """The authors' swing-up teacher on the nominal model at the reference's rate: EKF with process
    covariance ``diag(0.1, 0.1, 1, 1)`` and measurement covariance ``diag(0.01, 0.01)``; ``|u| <= 10 N``;
    ``excitation``, ``swing_excitation`` and ``seed`` as :class:`SwingUpTeacher`."""
    nominal = nominal or CartPoleParameters.dm_control()
    dynamics = discrete_cartpole(nominal, 1.0 / reference.rate, substeps)
    ekf = ExtendedKalmanFilter(dynamics, _encoders, state_dim=4,
                               process_cov=torch.diag(torch.tensor(process_cov, **f64)),
                               measurement_cov=torch.diag(torch.tensor(measurement_cov, **f64)))
    return SwingUpTeacher(ekf, reference.states, reference.controls, reference.gains, limit=nominal.force_limit,
                          final_gain=reference.final_gain, excitation=excitation,
                          swing_excitation=swing_excitation, seed=seed)


def _encoders(x: torch.Tensor) -> torch.Tensor:
    return x[:2]


@runtime_checkable
class TeacherRecipe(Protocol):
    """Builds a teacher in a collection worker (a recipe pickles; a filter with autograd closures does not).

    ``identity`` names what it builds, and is stored with every collected trajectory.
    """

    identity: str

    def build(self, config: PixelCartPoleConfig, seed: int = 0) -> nn.Module: ...


class DitheredLQG(LQGPolicy):
    """The LQG teacher with white noise of standard deviation ``excitation`` (N) added to every command, seeded
    by ``seed`` at every reset: ``u_k = clip(-K x̂_k + σ e_k)``, ``e_k ~ N(0, 1)``. The noisy, clipped command is
    what the filter predicts with and what a demonstration records, so the commands are no longer a fixed
    linear function of the estimates and an input matrix ``B`` can be identified from the data."""

    def __init__(self, filter, gain: torch.Tensor, limit: float | None = None, *, excitation: float, seed: int = 0):
        super().__init__(filter, gain, limit)
        self.excitation, self.seed = float(check_number(excitation, "excitation", low=0.0)), int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)

    def reset(self, initial_estimate: torch.Tensor, cov: torch.Tensor | None = None) -> torch.Tensor:
        self.generator.manual_seed(self.seed)
        return super().reset(initial_estimate, cov)

    def _control(self) -> torch.Tensor:
        u = -self.filter.mean @ self.K.mT
        u = u + self.excitation * torch.randn(u.shape, generator=self.generator, dtype=torch.float64).to(u)
        if self.limit is not None:
            u = u.clamp(-self.limit, self.limit)
        self.last_control = u
        return u


@dataclass(frozen=True)
class LQGRecipe:
    """How a collection worker builds the stabilisation teacher, :func:`lqg_teacher`, at the config's rate;
    with ``excitation > 0`` (N), the dithered teacher (:class:`DitheredLQG`, seeded by the trajectory's seed)."""

    excitation: float = 0.0

    def __post_init__(self) -> None:
        check_number(self.excitation, "excitation", low=0.0)

    @property
    def identity(self) -> str:
        return "lqg_teacher()" if self.excitation == 0 else f"lqg_teacher(excitation={self.excitation:g})"

    def build(self, config: PixelCartPoleConfig, seed: int = 0) -> LQGPolicy:
        teacher = lqg_teacher(dt=config.dt, substeps=config.substeps)
        if self.excitation == 0:
            return teacher
        return DitheredLQG(teacher.filter, teacher.K, teacher.limit, excitation=self.excitation, seed=seed)


@dataclass(frozen=True)
class SwingUpRecipe:
    """How a collection worker builds :func:`swing_up_teacher` on ``reference`` (planned once, shipped as arrays),
    with ``excitation`` (N) after the reference and ``swing_excitation`` (N) along it, seeded by the trajectory's
    seed."""

    reference: SwingUpReference
    excitation: float = 0.0
    swing_excitation: float = 0.0

    @property
    def identity(self) -> str:
        swing = f", swing_excitation={self.swing_excitation:g}" if self.swing_excitation > 0 else ""
        return f"swing_up_teacher({self.reference.fingerprint()}, excitation={self.excitation:g}{swing})"

    def build(self, config: PixelCartPoleConfig, seed: int = 0) -> SwingUpTeacher:
        if abs(config.control_rate - self.reference.rate) > 1e-9:
            raise OptionError(f"control_rate: the reference was planned at {self.reference.rate:g} Hz, the "
                              f"environment runs at {config.control_rate:g} Hz")
        return swing_up_teacher(self.reference, substeps=config.substeps, excitation=self.excitation,
                                swing_excitation=self.swing_excitation, seed=seed)
