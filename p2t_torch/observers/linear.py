"""The pixel-based Luenberger observer of the paper as an ``nn.Module``."""

from __future__ import annotations

import time

import torch
from torch import nn

from p2t_torch.copies import linear_features, square_root_rows
from p2t_torch.errors import OptionError
from p2t_torch.linalg import (
    project_spectral_ball,
    spd_power,
)
from p2t_torch.observers.base import Observer, Regression, register_observer
from p2t_torch.pixels import gram_path_of
from p2t_torch.regression import BallConstraint, PixelBlock, RegressionProblem, Regressors
from p2t_torch.robust import NoiseModel, check_disturbances, noise_ridge
from p2t_torch.solvers import SOLVERS
from p2t_torch.validation import check_choice, check_nonnegative


@register_observer("linear")
class LinearObserver(Observer):
    """``x̂_{k+1} = A x̂_k + B u_k + L y_{k+1} + d``, learned directly from a teacher's estimates.

    ``A = (I - LC) A_true`` and ``B = (I - LC) B_true`` in the paper's derivation; here they are free
    parameters. With ``input_dim = 0`` (the folded form) the teacher's feedback ``u = -K x̂`` is inside
    ``A``, which then plays ``A - B K``, and ``u`` is absent.

    Parameters are registered (``A (n, n)``, ``B (n, m)``, ``L (n, p)``, ``d (n,)``) and start at zero,
    so the observer runs (and trains by gradient descent) right after construction.

    Args:
        state_dim: ``n``.
        obs_dim: ``p``, pixels per image (images flattened row-major).
        input_dim: ``m``; 0 for the folded form.
    """

    takes_stability_constraint = True

    def __init__(self, *, state_dim: int, obs_dim: int, input_dim: int = 0):
        super().__init__(state_dim=state_dim, obs_dim=obs_dim, input_dim=input_dim)
        self.A = nn.Parameter(torch.zeros(state_dim, state_dim))
        self.B = nn.Parameter(torch.zeros(state_dim, input_dim))
        self.L = nn.Parameter(torch.zeros(state_dim, obs_dim))
        self.d = nn.Parameter(torch.zeros(state_dim))

    def spec(self) -> dict:
        return {"kind": self.kind, "state_dim": self.state_dim, "obs_dim": self.obs_dim, "input_dim": self.input_dim}

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``A x + L y + d (+ B u)`` on checked inputs (``y`` intensities of the parameters' dtype)."""
        x_next = x @ self.A.t() + y_next @ self.L.t() + self.d
        if self.input_dim > 0:
            x_next = x_next + u @ self.B.t()
        return x_next

    def linear_head(self) -> list[nn.Parameter]:
        """``[A, B, L, d]``: ``advance = [x, u, y, 1] @ [A B L d]ᵀ``."""
        return [self.A, self.B, self.L, self.d]

    def constrained_head(self) -> tuple[int, int | None]:
        """The ball is on ``A - B K``: blocks 0 and 1 of the head (``A`` alone when folded)."""
        return (0, 1 if self.input_dim > 0 else None)

    def regressors(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``[x, u, y, 1]``, shape ``(B, n + m + p + 1)`` (``u`` absent when folded), on checked inputs."""
        parts = [x, u, y_next] if self.input_dim > 0 else [x, y_next]
        return torch.cat([*parts, x.new_ones(x.shape[0], 1)], dim=1)

    def fit(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor, *,
            l1: float = 0.0, ridge: float = 0.0, max_norm: float | None = None,
            gain: torch.Tensor | None = None, weight: torch.Tensor | None = None,
            disturbances=None, copies=None, solver: str = "auto", **solver_options) -> LinearObserver:
        """Regress ``x̂_{k+1}`` on ``[x̂_k, u_k, y_{k+1}, 1]`` over every step of every trajectory.

        Minimises ``sum ||θ w_k - x̂_{k+1}||^2 + l1 ||L||_1 + ridge ||L||_F^2`` (a plain sum, not a
        mean), subject to ``||P^{1/2} (A - B K) P^{-1/2}||_2 <= max_norm`` when ``max_norm`` is set
        (``P = weight``, default ``I``; ``A`` alone in the folded form). Pixels that never change are
        dropped inside the solve: they get ``L = 0`` and their constant value lives in ``d``. The
        solve runs in float64 on the data's device; parameters keep the module's dtype and device.

        Args:
            states: the teacher's estimates ``x̂_1..x̂_T``, shape ``(B, T, n)``, ``T >= 2``.
            inputs: its controls ``u_1..u_{T-1}``, shape ``(B, T-1, m)``; ``None`` iff ``input_dim = 0``.
            observations: images ``y_1..y_T`` flattened, shape ``(B, T, p)``; ``y_1`` is not used.
                Floating intensities, or ``uint8`` codes read as ``code / 255``: a quarter of float32's
                memory, and the pixel Gram is then formed exactly in integer arithmetic (faster).
            l1: weight of the L1 penalty on ``L``.
            ridge: weight of the squared Frobenius penalty on ``L``.
            max_norm: radius of the spectral-norm constraint on the policy's internal dynamics.
            gain: the teacher's ``K (m, n)`` (``u = -K x̂``); needed with ``max_norm`` when ``m > 0``.
            weight: positive-definite ``P (n, n)`` of the Lyapunov-weighted constraint.
            disturbances: image disturbance models (:mod:`p2t_torch.robust`: ``NoiseModel``, ``DropoutModel``,
                ``OcclusionModel``): minimise the expected loss over disturbed images instead, in closed form
                (noise is the ridge ``N σ²``; a mask model replaces the images by their means and adds
                ``tr(L R Lᵀ)``, which only the closed form solves). ``None``: the clean fit.
            copies: fit on the union of these transformed copies of the data (:class:`~p2t_torch.copies.Copy`,
                a scene's symmetries; :meth:`~p2t_torch.copies.Copy.identity` for the data themselves), from
                their sufficient statistics: the same observer as a fit on the copies written out, at about
                the cost of a plain fit (:mod:`p2t_torch.copies`). The closed form solves the statistics
                directly; with ``l1``, ``max_norm`` (and ``weight``) or an iterative ``solver`` the regression
                is posed on their square-root rows (:func:`~p2t_torch.copies.square_root_rows`: as many rows as
                regressors, the same objective). With ``disturbances``, their expected loss on the copies: noise
                as its ridge, a mask model (closed form only) through the copies' mean images and penalty.
            solver: ``"auto"`` (closed form when ``l1 = 0`` and no constraint, else ADMM), ``"lstsq"``,
                ``"admm"``, ``"fista"``, ``"cvxpy"`` (Clarabel) or ``"cvxpy-scs"``.
            **solver_options: passed to the solver: ``tol`` (relative duality gap, default ``1e-3``),
                ``max_iter``, ``check_every`` for ADMM and FISTA, plus ``rho``, ``relaxation`` for
                ADMM; ``tol``, ``verbose`` for cvxpy. Unknown options are refused.

        Returns:
            ``self``, with :attr:`fit_report` set.
        """
        if copies is not None:
            closed_form = l1 == 0 and max_norm is None and solver in ("auto", "lstsq") and not solver_options
            masked = any(not isinstance(model, NoiseModel) for model in check_disturbances(disturbances))
            if not closed_form:
                if masked:
                    raise OptionError("disturbances: the marginalised (robust) fit under a mask model is solved in "
                                      "closed form only (l1 = 0, no max_norm), on copies as on samples")
                return self._fit_on_copy_rows(states, inputs, observations, copies, solver=solver,
                                              solver_options=solver_options, l1=l1, ridge=ridge, max_norm=max_norm,
                                              gain=gain, weight=weight, disturbances=disturbances)
            n, m = self.state_dim, self.input_dim
            return self.fit_on_copies(states, inputs, observations, copies, ridge=check_nonnegative(ridge, "ridge"),
                                      gain=gain, features=linear_features,
                                      free_blocks=[("states", n, 0.0), ("inputs", m, 0.0), ("offset", 1, 0.0)],
                                      disturbances=disturbances)
        return self.fit_regression(states, inputs, observations, solver=solver, solver_options=solver_options,
                                   l1=l1, ridge=ridge, max_norm=max_norm, gain=gain, weight=weight,
                                   disturbances=disturbances)

    def load_solution(self, coefficients: dict, pixel_gain: torch.Tensor, context: dict) -> torch.Tensor:
        """``A, B, L, d`` from the blocks ``states``, ``inputs``, ``offset`` and the pixel gain; returns ``A - B K``
        (``A`` when folded or without a gain)."""
        a, b = coefficients["states"], coefficients["inputs"]
        offset = coefficients["offset"][:, 0]
        for parameter, value in ((self.A, a), (self.B, b), (self.L, pixel_gain), (self.d, offset)):
            parameter.copy_(value.to(parameter))
        gain = context["gain"]
        return a - b @ (gain if gain is not None else a.new_zeros(self.input_dim, self.state_dim))

    def pixel_gains(self) -> list[nn.Parameter]:
        return [self.L]

    def projection(self) -> LinearObserver:
        return self

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        """``A - B K`` (``A`` when folded or without a gain), shape ``(n, n)``, detached."""
        dynamics = self.A.detach()
        if gain is not None:
            dynamics = dynamics - self.B.detach() @ self._check_feedback_gain(gain).to(dynamics)
        return dynamics

    @torch.no_grad()
    def project_(self, max_norm: float, gain: torch.Tensor | None = None,
                 weight: torch.Tensor | None = None) -> LinearObserver:
        """Project in place onto ``||P^{1/2}(A - B K)P^{-1/2}||_2 <= max_norm`` (for projected gradient).

        Clips the singular values of ``S = P^{1/2}(A - B K)P^{-1/2}`` and sets ``A = P^{-1/2} S P^{1/2} + B K``;
        ``B``, ``L`` and ``d`` are unchanged.
        """
        gain, weight = self._check_constraint(max_norm, gain, weight)
        gain_term = self.B @ gain.to(self.A) if gain is not None else torch.zeros_like(self.A)
        eye = torch.eye(self.state_dim, dtype=self.A.dtype, device=self.A.device)
        weight = weight.to(self.A) if weight is not None else eye
        sqrt_w, inv_sqrt_w = spd_power(weight, 0.5), spd_power(weight, -0.5)
        scaled = project_spectral_ball(sqrt_w @ (self.A - gain_term) @ inv_sqrt_w, float(max_norm))
        self.A.copy_(inv_sqrt_w @ scaled @ sqrt_w + gain_term)
        return self

    def regression(self, states, inputs, observations, *, l1=0.0, ridge=0.0, max_norm=None, gain=None, weight=None,
                   disturbances=None) -> Regression:
        """Blocks ``states`` (``x̂_k``), ``inputs`` (``u_k``), ``offset`` (1) and the pixels, with the ball on
        ``states`` less ``inputs`` K when ``max_norm`` is set."""
        states, inputs, observations, batch, horizon = self._check_fit_data(states, inputs, observations)
        l1 = check_nonnegative(l1, "l1")
        ridge = check_nonnegative(ridge, "ridge")
        gain, weight = self._check_constraint(max_norm, gain, weight)
        work = dict(dtype=torch.float64, device=observations.device)
        pixels, kept = self._pixel_block(observations, l1=l1, ridge=ridge)
        pixels = self._marginalised(pixels, kept, disturbances)
        n, m = self.state_dim, self.input_dim
        regressors = states[:, :-1].reshape(-1, n).to(**work)
        commands = (inputs.reshape(-1, m).to(**work) if inputs is not None
                    else torch.zeros(batch * (horizon - 1), 0, **work))
        free = linear_features(regressors, commands)
        return self._posed(free, states[:, 1:].reshape(-1, n).to(**work), pixels, kept, max_norm=max_norm, gain=gain,
                           weight=weight)

    def _posed(self, free: torch.Tensor, targets: torch.Tensor, pixels: PixelBlock, kept: torch.Tensor, *,
               max_norm: float | None, gain: torch.Tensor | None, weight: torch.Tensor | None) -> Regression:
        """The regression on rows ``free = [x, u, 1] (N, n + m + 1)`` (float64), ``targets (N, n)`` and ``pixels``:
        blocks ``states``, ``inputs``, ``offset``, with the ball on ``states`` less ``inputs`` K when ``max_norm``
        is set (checked ``gain`` and ``weight``)."""
        n, m = self.state_dim, self.input_dim
        work = dict(dtype=torch.float64, device=free.device)
        blocks = [Regressors("states", free[:, :n]), Regressors("inputs", free[:, n:n + m]),
                  Regressors("offset", free[:, n + m:])]
        constraint = None
        if max_norm is not None:  # ||P^{1/2} (A - B K) P^{-1/2}||_2 <= r: the "states" block less "inputs" K
            constraint = BallConstraint(block="states", radius=float(max_norm),
                                        weight=weight.to(**work) if weight is not None else None,
                                        feedback={"inputs": gain.to(**work)} if gain is not None else {})
        problem = RegressionProblem(targets=targets, blocks=blocks, pixels=pixels, constraint=constraint)
        return Regression(problem, kept, {"gain": gain.to(**work) if gain is not None else None, "max_norm": max_norm})

    def _fit_on_copy_rows(self, states, inputs, observations, copies, *, solver: str, solver_options: dict,
                          l1: float, ridge: float, max_norm: float | None, gain: torch.Tensor | None,
                          weight: torch.Tensor | None, disturbances=None) -> LinearObserver:
        """The regression on the union of ``copies``, posed on the square-root rows of their statistics
        (:func:`~p2t_torch.copies.square_root_rows`) and solved by ``solver``; the pixel Gram is the statistics'
        own (exact from ``uint8`` codes). Noise ``disturbances`` (the only kind an iterative fit takes) add their
        ridge ``N σ²``."""
        started = time.perf_counter()
        check_choice(solver, SOLVERS, "solver")
        l1, ridge = check_nonnegative(l1, "l1"), check_nonnegative(ridge, "ridge")
        gain, weight = self._check_constraint(max_norm, gain, weight)
        statistics = self.copies_statistics(states, inputs, observations, copies, linear_features)
        free, targets, pixel_rows = square_root_rows(statistics)
        ridge = ridge + noise_ridge(statistics.num_samples, check_disturbances(disturbances))
        pixels = PixelBlock(values=pixel_rows, l1=l1, ridge=ridge, gram_matrix=statistics.pixel_gram)
        regression = self._posed(free, targets, pixels, statistics.kept, max_norm=max_norm, gain=gain, weight=weight)
        return self.fit_posed(regression, solver, solver_options, started, num_samples=statistics.num_samples,
                              path_note=" (square-root rows of the copies' statistics)",
                              gram_path=gram_path_of(observations if observations.dtype == torch.uint8 else None))
