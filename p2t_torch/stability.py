"""Stability by construction and by analysis: the Lyapunov refit, and the linear closed loop of a student.

- :func:`refit_until_certified`: keep an observer's own fit when its dynamics are stable (``ρ < 1``: then
  its own Lyapunov ``P`` certifies it, see :mod:`p2t_torch.certify`), else refit under
  ``||P^{1/2} M P^{-1/2}||_2 <= 1`` in the metric of the current fit's dynamics scaled to ``ρ = 0.99``
  (the paper's plain ball ``||M||_2 <= 1`` is the special case ``P = I``, which cost every success).
- :func:`closed_loop_matrix`: the nominal plant with a linear student in the loop, for eigenvalue checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.errors import OptionError
from p2t_torch.linalg import solve_discrete_lyapunov, spectral_radius
from p2t_torch.observers.base import Observer
from p2t_torch.validation import check_int, check_number, check_shape

LYAPUNOV_TARGET_RADIUS = 0.99  # the current dynamics are scaled to this radius before solving for P


@dataclass(frozen=True)
class Refits:
    """What :func:`refit_until_certified` did: how many weighted refits, and the last radius seen."""

    refits: int
    spectral_radius: float


def lyapunov_metric(dynamics: torch.Tensor, target_radius: float = LYAPUNOV_TARGET_RADIUS) -> torch.Tensor:
    """``P (n, n)``, symmetric, solving ``S^T P S - P + I = 0`` for ``S = M · target_radius / ρ(M)``.

    ``S`` is stable by construction, so ``P`` exists for any ``M`` with ``ρ(M) > 0``; the ball
    ``||P^{1/2} M' P^{-1/2}||_2 <= 1`` then contains dynamics close to ``M`` in its own metric.
    """
    radius = float(spectral_radius(dynamics))
    scaled = dynamics * (target_radius / max(radius, 1e-300))
    weight = solve_discrete_lyapunov(scaled, torch.eye(dynamics.shape[0], dtype=scaled.dtype, device=scaled.device))
    return 0.5 * (weight + weight.mT)


def refit_until_certified(observer: Observer, states, inputs, observations, *, gain: torch.Tensor | None = None,
                          max_refits: int = 3, target_radius: float = LYAPUNOV_TARGET_RADIUS,
                          **fit_options) -> Refits:
    """Refit ``observer`` (already fitted) in its own dynamics' Lyapunov metric while ``ρ(M) >= 1``.

    Each refit is ``observer.fit(..., max_norm=1.0, gain=gain, weight=lyapunov_metric(M), **fit_options)``
    with ``M = observer.internal_dynamics(gain)``, at most ``max_refits`` times.

    Args:
        observer: an observer whose fit takes the stability constraint
            (:attr:`~p2t_torch.observers.Observer.takes_stability_constraint`, e.g. ``LinearObserver``).
        gain: the teacher's ``K`` for an unfolded observer (``M = A - B K``); ``None`` when folded.
        fit_options: the fit's other options (``l1``, ``ridge``, ``tol``, ...).

    Raises:
        OptionError: for an observer whose fit takes no stability constraint.
    """
    if not observer.takes_stability_constraint:
        raise OptionError(f"observer: {type(observer).__name__}'s fit takes no stability constraint (max_norm, "
                          "weight); refit_until_certified needs one that does, e.g. LinearObserver")
    check_int(max_refits, "max_refits", low=0)
    check_number(target_radius, "target_radius", low=0.0, strict=True)
    if target_radius >= 1.0:
        raise OptionError(f"target_radius: expected a number in (0, 1), found {target_radius!r}")
    refits = 0
    while True:
        dynamics = observer.internal_dynamics(gain)
        radius = float(spectral_radius(dynamics))
        if radius < 1.0 or refits >= max_refits:
            return Refits(refits=refits, spectral_radius=radius)
        observer.fit(states, inputs, observations, max_norm=1.0, gain=gain,
                     weight=lyapunov_metric(dynamics, target_radius), **fit_options)
        refits += 1


def closed_loop_matrix(plant_a: torch.Tensor, plant_b: torch.Tensor, gain: torch.Tensor,
                       observer_dynamics: torch.Tensor, pixel_gain: torch.Tensor,
                       pixel_map: torch.Tensor) -> torch.Tensor:
    """The plant ``x' = A x + B u`` with a linear pixel student in the loop, ``(2n, 2n)``::

        [[A,         -B K                 ],
         [L C A,     M - L C B K          ]]

    for images ``y ≈ C x + c`` (``C = pixel_map (p, n)``), the student's ``x̂' = M x̂ + L y' + d`` with
    ``M = observer_dynamics`` (``A_s - B_s K`` of the observer) and ``u = -K x̂``. Its spectral radius
    predicts the loop's stability near the linearisation point; the estimation error alone evolves
    by ``(I - L C) A``.
    """
    n = plant_a.shape[-1]
    check_shape(plant_a, (n, n), "plant_a")
    m = check_shape(plant_b, (n, None), "plant_b").shape[1]
    check_shape(gain, (m, n), "gain")
    check_shape(observer_dynamics, (n, n), "observer_dynamics")
    p = check_shape(pixel_gain, (n, None), "pixel_gain").shape[1]
    check_shape(pixel_map, (p, n), "pixel_map")
    lc = pixel_gain @ pixel_map
    top = torch.cat([plant_a, -plant_b @ gain], dim=1)
    bottom = torch.cat([lc @ plant_a, observer_dynamics - lc @ plant_b @ gain], dim=1)
    return torch.cat([top, bottom], dim=0)
