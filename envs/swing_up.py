"""Cart-pole swing-up planning: an energy-pumping initial guess refined by iLQR within the force limit,
and the teacher's reference: that plan with TVLQR gains along it and the LQR that takes over at upright."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole
from torch.func import jacrev, vmap

from p2t_torch.control import dlqr, linearize
from p2t_torch.control.trajectory import ILQRResult, ilqr, tvlqr
from p2t_torch.errors import DatasetError, OptionError
from p2t_torch.validation import check_number, check_path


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


# The authors' tracking weights: Q = diag(100, 10, 1, 1), R = 1, Q_f = 1000 Q.
TRACKING_WEIGHTS = (100.0, 10.0, 1.0, 1.0)


@dataclass(frozen=True)
class SwingUpReference:
    """What the swing-up teacher tracks, and the student after it.

    Attributes:
        states: ``x̄_0..x̄_T`` from hanging (``θ = π``) to upright (``θ = 0``), unwrapped, ``(T + 1, 4)``.
        controls: ``ū_0..ū_{T-1}`` (N), ``(T, 1)``.
        gains: TVLQR ``K_k`` along the plan, ``u_k = ū_k - K_k (x̂_k - x̄_k)``, ``(T, 1, 4)``.
        final_gain: the LQR at upright that takes over once the reference ends, ``u = -K x̂``, ``(1, 4)``.
        rate: control rate (Hz). planning_limit: the force bound of the plan (N), below the motor's so
            that the feedback has authority left. converged: whether iLQR met its tolerance.
    """

    states: torch.Tensor
    controls: torch.Tensor
    gains: torch.Tensor
    final_gain: torch.Tensor
    rate: float
    planning_limit: float
    converged: bool

    @property
    def horizon(self) -> int:
        """``T``, the reference's steps."""
        return int(self.controls.shape[0])

    def fingerprint(self) -> str:
        """A short hash of the arrays: what a cached collection was made with."""
        digest = hashlib.sha256()
        for tensor in (self.states, self.controls, self.gains, self.final_gain):
            digest.update(np.ascontiguousarray(tensor.numpy()).tobytes())
        return digest.hexdigest()[:16]

    def save(self, path: str | Path) -> Path:
        path = check_path(path, "path")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name).numpy() for name in ("states", "controls", "gains", "final_gain")}
        np.savez(path, rate=self.rate, planning_limit=self.planning_limit, converged=self.converged, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SwingUpReference:
        path = check_path(path, "path")
        try:
            with np.load(path) as saved:
                arrays = {name: torch.from_numpy(saved[name].copy()) for name in
                          ("states", "controls", "gains", "final_gain")}
                return cls(**arrays, rate=float(saved["rate"]), planning_limit=float(saved["planning_limit"]),
                           converged=bool(saved["converged"]))
        except (OSError, KeyError, ValueError) as error:
            raise DatasetError(f"reference: {path} is not a saved swing-up reference ({error})") from None


def swing_up_reference(params: CartPoleParameters | None = None, *, seconds: float = 3.0, rate: float = 30.0,
                       substeps: int = 3, planning_limit: float = 8.0, max_iter: int = 300,
                       terminal: str = "lqr") -> SwingUpReference:
    """Plan from hanging to upright on the nominal model within ``planning_limit`` and design its tracking.

    The plan keeps ``|ū| <= planning_limit`` (8 N of the motor's 10 N by default: measured, a plan at the
    full 10 N left TVLQR no authority and the teacher held 6 of 10 noisy rollouts, at 8 N 20 of 20). TVLQR
    uses the authors' ``Q = diag(100, 10, 1, 1)`` and ``R = 1`` on the plan's linearisations; the hand-over
    LQR the same ``Q, R`` at upright. ``terminal``: the TVLQR's final weight ``Q_f``, ``"lqr"`` (the hand-over
    LQR's cost-to-go ``S``, so the gains run smoothly into the LQR's) or ``"1000Q"`` (the authors'; on this
    plan their gains peak at norm 195 in the last half second, against 66 with ``"lqr"``, and multiply an
    estimate's error by as much).
    """
    params = params or CartPoleParameters.dm_control()
    check_number(seconds, "seconds", low=0.0, strict=True)
    check_number(planning_limit, "planning_limit", low=0.0, strict=True)
    if terminal not in ("lqr", "1000Q"):
        raise OptionError(f"terminal: unknown option {terminal!r}; expected 'lqr' or '1000Q'")
    if math.isfinite(params.force_limit) and planning_limit > params.force_limit:
        raise OptionError(f"planning_limit: {planning_limit} N is above the motor's {params.force_limit} N")
    plan = plan_swing_up(dataclasses.replace(params, force_limit=planning_limit), seconds=seconds, rate=rate,
                         substeps=substeps, max_iter=max_iter)
    dynamics = discrete_cartpole(params, 1.0 / rate, substeps)
    a, b = vmap(jacrev(dynamics, argnums=(0, 1)))(plan.states[:-1], plan.controls)
    f64 = dict(dtype=torch.float64)
    q, r = torch.diag(torch.tensor(TRACKING_WEIGHTS, **f64)), torch.eye(1, **f64)
    upright = dlqr(*linearize(dynamics, torch.zeros(4, **f64), torch.zeros(1, **f64)), q, r)
    tracking = tvlqr(a, b, q, r, upright.S if terminal == "lqr" else 1000.0 * q)
    return SwingUpReference(states=plan.states.detach().clone(), controls=plan.controls.detach().clone(),
                            gains=tracking.K.detach().clone(), final_gain=upright.K.detach().clone(),
                            rate=float(rate), planning_limit=float(planning_limit), converged=plan.converged)
