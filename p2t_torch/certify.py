"""A posteriori stability certificates for a fitted observer's internal dynamics ``M = A - B K``."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.errors import NonFiniteError, NotFittedError, OptionError, ShapeError, UnstableError
from p2t_torch.linalg import solve_discrete_lyapunov, spectral_norm, spectral_radius, weighted_spectral_norm
from p2t_torch.observers.base import Observer
from p2t_torch.validation import as_tensor, check_finite, check_floating


@dataclass(frozen=True)
class Certificate:
    """What certifies ``x̂_{k+1} = M x̂_k + (bounded input)`` as stable.

    Attributes:
        spectral_radius: ``rho(M)``; stable iff ``< 1``.
        spectral_norm: ``||M||_2``; ``< 1`` is sufficient (and unit-dependent), not necessary.
        lyapunov_norm: ``||P^{1/2} M P^{-1/2}||_2`` for the ``P`` below, ``< 1`` when ``rho < 1``;
            ``None`` when ``rho >= 1``.
        weight: ``P (n, n)`` solving ``M^T P M - P + I = 0``, or ``None`` when ``rho >= 1``
            (:attr:`lyapunov_weight` is the same, but refuses to be ``None``).
    """

    spectral_radius: float
    spectral_norm: float
    lyapunov_norm: float | None
    weight: torch.Tensor | None

    @property
    def certified(self) -> bool:
        """Whether a weight certifies ``||P^{1/2} M P^{-1/2}||_2 < 1``."""
        return self.lyapunov_norm is not None and self.lyapunov_norm < 1.0

    @property
    def lyapunov_weight(self) -> torch.Tensor:
        """``P (n, n)``, for a Lyapunov-weighted fit: ``fit(..., max_norm=1.0, weight=P)``.

        Raises:
            UnstableError: when ``rho(M) >= 1``: no such ``P`` exists, and passing ``weight=None``
                instead would silently make the weighted fit the plain ``||M||_2 <= max_norm`` one.
        """
        if self.weight is None:
            raise UnstableError(f"lyapunov_weight: none exists, the dynamics are unstable "
                                f"(rho = {self.spectral_radius:.4g} >= 1); fit with max_norm alone (the plain "
                                "||A - BK||_2 ball), or check Certificate.weight for None")
        return self.weight


def certify_dynamics(dynamics: torch.Tensor) -> Certificate:
    """Certificate of ``M (n, n)``; the Lyapunov weight gives ``||P^{1/2} M P^{-1/2}||_2 = sqrt(1 - 1/λmax(P))``."""
    dynamics = check_floating(as_tensor(dynamics, "dynamics"), "dynamics")
    if dynamics.ndim != 2 or dynamics.shape[0] != dynamics.shape[1] or dynamics.shape[0] == 0:
        raise ShapeError(f"dynamics: expected a square matrix (n, n) with n >= 1, found shape {tuple(dynamics.shape)}")
    check_finite(dynamics, "dynamics")  # LAPACK's eigenvalue routines crash the process on NaN
    m = dynamics.detach().double()
    radius = float(spectral_radius(m))
    weight = norm = None
    if radius < 1.0:
        weight = solve_discrete_lyapunov(m, torch.eye(m.shape[0], dtype=m.dtype, device=m.device))
        norm = float(weighted_spectral_norm(m, weight))
    return Certificate(spectral_radius=radius, spectral_norm=float(spectral_norm(m)),
                       lyapunov_norm=norm, weight=weight)


def certify(observer: Observer, gain: torch.Tensor | None = None) -> Certificate:
    """Certificate of any observer's internal dynamics (``A - B K`` of the linear one, ``A`` when folded).

    Raises:
        NotFittedError: for an observer that still holds its initial values (never fitted nor trained):
            its ``A = 0`` is trivially stable, which certifies nothing about a policy.
    """
    if not isinstance(observer, Observer):
        raise OptionError(f"observer: expected an Observer (LinearObserver, ...), found {type(observer).__name__}")
    try:
        _ = observer.fit_report
    except NotFittedError:
        if all(not bool(parameter.detach().ne(0).any()) for parameter in observer.parameters()):
            raise NotFittedError("observer: still holds its initial values (all zero); fit or train it "
                                 "before certifying it") from None
    dynamics = observer.internal_dynamics(gain)
    bad = int((~torch.isfinite(dynamics)).sum())
    if bad:
        raise NonFiniteError(f"observer: its internal dynamics ({type(observer).__name__}) hold {bad} non-finite "
                             f"value(s); its parameters are not finite (a diverged training or a corrupt file?)")
    return certify_dynamics(dynamics)
