"""What a fit leaves on an observer: :class:`FitReport`."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class FitReport:
    """Facts of the last fit.

    Attributes:
        solver: the concrete solver that ran (``"lstsq"``, ``"fista"``, ``"cvxpy-clarabel"``, ...).
        objective: sum of squares + ``l1 ||L||_1`` + ``ridge ||L||_F^2`` at the fitted parameters.
        iterations: solver iterations (0 for the closed form).
        seconds: wall-clock time of the solve, including problem assembly.
        spectral_norm: ``||A - B K||_2`` (``||A||_2`` in the folded form or without a gain).
        spectral_radius: ``rho(A - B K)``.
        weighted_norm: ``||P^{1/2}(A - B K)P^{-1/2}||_2`` when a ``weight`` was given, else ``None``.
        max_norm: the constraint's radius, or ``None``.
        gap: the iterative solver's final duality-gap bound on the suboptimality, ``None`` for cvxpy.
        converged: whether the solver met its tolerance.
        num_samples: regression rows (steps over all trajectories).
        kept_pixels: pixels that vary over the data; the others get ``L = 0`` and live in ``d``.
        gram_path: how the pixel Gram was formed: ``"int8"`` (int8 products of uint8 codes), ``"float32"``
            (exact float32 products of centred codes) or ``"float64"``; see :mod:`p2t_torch.gram_path`.
        gram_path_reason: why that path (forced, calibrated with both timings, or float frames).
        path: the route the solver took (:mod:`p2t_torch.solvers.paths`): ``"lstsq"``, ``"admm/eigenbasis"``,
            ``"admm/sample-space"``, ``"fista/ball-only"``, ...
    """

    solver: str
    objective: float
    iterations: int
    seconds: float
    spectral_norm: float
    spectral_radius: float
    weighted_norm: float | None
    max_norm: float | None
    gap: float | None
    converged: bool
    num_samples: int
    kept_pixels: int
    gram_path: str = "float64"
    gram_path_reason: str = ""
    path: str = ""

    def as_dict(self) -> dict:
        return asdict(self)
