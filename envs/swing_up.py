"""Cart-pole swing-up planning: an energy-pumping initial guess refined by iLQR within the force limit."""

from __future__ import annotations

import math

import torch

from envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t_torch.control.trajectory import ILQRResult, ilqr


def pole_energy(params: CartPoleParameters, x: torch.Tensor) -> torch.Tensor:
    """The pole's energy relative to upright at rest, ``½ (I + m l^2) θ̇^2 + m g l (cos θ - 1)``; ``x (..., 4)``."""
    pivot_inertia = params.pole_inertia + params.pole_mass * params.com_distance**2
    height = params.pole_mass * params.gravity * params.com_distance
    return 0.5 * pivot_inertia * x[..., 3] ** 2 + height * (torch.cos(x[..., 1]) - 1.0)


def energy_pumping_controls(params: CartPoleParameters, dynamics, x0: torch.Tensor, horizon: int, *,
                            gain: float = 30.0, centring: tuple[float, float] = (2.0, 1.0)) -> torch.Tensor:
    """Controls ``(T, 1)`` of the pumping law ``u = sat(gain E sign(θ̇ cos θ) - k_p p - k_d ṗ)``.

    ``E < 0`` below upright, so the cart pushes against the pole's swing and feeds it energy until
    ``E ≈ 0``; the centring terms keep the cart near the middle of the rail.
    """
    limit = params.force_limit if math.isfinite(params.force_limit) else 10.0
    x, controls = x0, []
    for _ in range(horizon):
        pumping = gain * pole_energy(params, x) * torch.sign(x[3] * torch.cos(x[1]) + 1e-9)
        u = (pumping - centring[0] * x[0] - centring[1] * x[2]).clamp(-limit, limit).reshape(1)
        controls.append(u)
        x = dynamics(x, u)
    return torch.stack(controls)


def plan_swing_up(params: CartPoleParameters, *, seconds: float, rate: float = 30.0, substeps: int = 3,
                  max_iter: int = 300) -> ILQRResult:
    """iLQR swing-up from hanging at rest to upright at rest in ``seconds``, ``|u| <= force_limit``.

    The paper's weights scaled for dm-control's slower pole: running ``Q = diag(100, 10, 1, 1) / 100``
    and ``R = 0.01`` (both times ``dt``), terminal ``Q_f = 1000 diag(100, 10, 1, 1)``; the start is the
    energy-pumping guess, without which iLQR stalls in local minima on dm-control's cart-pole.
    """
    dt = 1.0 / rate
    dynamics = discrete_cartpole(params, dt, substeps)
    horizon = round(seconds * rate)
    x0 = torch.tensor([0.0, math.pi, 0.0, 0.0], dtype=torch.float64)
    limit = params.force_limit if math.isfinite(params.force_limit) else None
    guess = energy_pumping_controls(params, dynamics, x0, horizon)
    if limit is not None:
        guess = guess.clamp(-0.99 * limit, 0.99 * limit)
    weights = torch.diag(torch.tensor([100.0, 10.0, 1.0, 1.0], dtype=torch.float64))
    return ilqr(dynamics, x0, guess, weights / 100 * dt, 0.01 * dt * torch.eye(1, dtype=torch.float64),
                1000 * weights, torch.zeros(4, dtype=torch.float64), control_limit=limit, max_iter=max_iter,
                tol=1e-8)
