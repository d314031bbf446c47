"""The observer contract: what the policy, the certificate, saving, training and the closed loops rely on.

Every observer is an ``nn.Module`` mapping an estimate, a control and the next image to the next estimate,

    x̂_{k+1} = observer(x̂_k, u_k, y_{k+1}),

and is fitted on a teacher's demonstrations. A new observer subclasses :class:`Observer`, implements
the abstract methods below, and registers its kind with :func:`register_observer`; nothing else in the
library needs to know about it (the policy, ``certify``, saving by :meth:`Observer.spec`, gradient training
and ``p2t.envs.closed_loop`` all go through this contract).

An observer fitted by one regression uses the template :meth:`Observer.fit_regression`: the base checks the
data, builds the pixel block, solves, scatters ``L`` over the kept pixels, loads the solution and writes the
:class:`FitReport`; the subclass declares its regression blocks (:meth:`Observer.regression`) and how it loads a
solution (:meth:`Observer.load_solution`). Optional abilities are declared here, with defaults, so that generic
code calls them: :meth:`Observer.pixel_gains`, :meth:`Observer.projection` (and ``project_``),
:meth:`Observer.linear_head`, :attr:`Observer.takes_stability_constraint`.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import torch
from torch import nn

from p2t_torch.copies import Copy, Statistics, copy_statistics, solve_statistics
from p2t_torch.errors import BlindFitWarning, NotFittedError, OptionError, ShapeError
from p2t_torch.gram_path import GramPath
from p2t_torch.linalg import spectral_norm, spectral_radius, weighted_spectral_norm
from p2t_torch.observers.fit_report import FitReport
from p2t_torch.pixels import as_intensities, check_pixel_values, gram_path_of, varying_pixels
from p2t_torch.regression import PixelBlock, RegressionProblem, objective
from p2t_torch.robust import (
    OcclusionModel,
    check_disturbances,
    marginalised_statistics,
    mask_moments,
    noise_ridge,
    pixel_positions,
)
from p2t_torch.solvers import SOLVERS, solve
from p2t_torch.validation import check_choice, check_finite, check_floating, check_int, check_shape

_REGISTRY: dict[str, type[Observer]] = {}
ObserverType = TypeVar("ObserverType", bound="type[Observer]")


MAX_GAIN_ENTRIES = 2**32  # a pixel gain beyond this (16 GiB in float32) is a mistake, not a model


def register_observer(kind: str) -> Callable[[ObserverType], ObserverType]:
    """Class decorator: save and load observers of this class under ``kind`` (:meth:`Observer.from_spec`)."""

    def register(cls: ObserverType) -> ObserverType:
        if kind in _REGISTRY and _REGISTRY[kind] is not cls:
            raise OptionError(f"kind: {kind!r} is already registered by {_REGISTRY[kind].__name__}")
        cls.kind = kind
        _REGISTRY[kind] = cls
        return cls

    return register


def registered_observers() -> dict[str, type[Observer]]:
    """``kind -> class`` of every registered observer."""
    return dict(_REGISTRY)


@dataclass
class Regression:
    """What :meth:`Observer.regression` declares: the problem, the mask ``(p,)`` of the pixels it keeps, and
    whatever :meth:`Observer.load_solution` needs besides the coefficients (e.g. the teacher's gain)."""

    problem: RegressionProblem
    kept: torch.Tensor
    context: dict[str, Any] = field(default_factory=dict)



def warn_if_blind(kept: torch.Tensor, frames: int) -> None:
    """A :class:`~p2t_torch.errors.BlindFitWarning` when no pixel of ``kept (p,)`` varies over the ``frames`` fitted."""
    if not bool(kept.any()):
        warnings.warn(f"observations: no pixel varies over the {frames} frames fitted, so the observer ignores "
                      "the camera (L = 0) and predicts from its dynamics alone", BlindFitWarning, stacklevel=3)

class Observer(nn.Module):
    """Base class of the observers: dimensions, checked ``forward``, ``rollout``, the fit report, specs.

    Subclasses implement :meth:`advance` (the update, TorchScript-compatible: the exported policy calls
    it), :meth:`fit`, :meth:`internal_dynamics` and :meth:`spec`, and call ``super().__init__`` with
    their dimensions. ``input_dim = 0`` is the folded form (the teacher's feedback inside the dynamics,
    no control input).

    Attributes:
        state_dim: ``n``, the estimate's size.
        obs_dim: ``p``, pixels (or features) per image, flattened row-major.
        input_dim: ``m``, controls; 0 when folded.
        frames: images per observation (1; ``C`` for an observer reading a stack of the last ``C`` frames,
            ``obs_dim = C * frame size``, the oldest first: the policy keeps that stack).
    """

    kind: ClassVar[str] = ""
    takes_stability_constraint: ClassVar[bool] = False  # fit(..., max_norm=, gain=, weight=): p2t_torch.stability
    # Python-side facts, not part of what TorchScript compiles for the exported policy. TorchScript skips
    # only the ignored properties found in a class's own ``vars``, so __init_subclass__ puts them there.
    __jit_ignored_attributes__: ClassVar[list[str]] = ["_fit_report", "fit_report", "folded"]
    __jit_unused_properties__: ClassVar[list[str]] = ["fit_report", "folded"]

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        for name in ("fit_report", "folded"):
            if name not in vars(cls):
                setattr(cls, name, vars(Observer)[name])

    def __init__(self, *, state_dim: int, obs_dim: int, input_dim: int = 0):
        super().__init__()
        self.state_dim = check_int(state_dim, "state_dim", low=1)
        self.obs_dim = check_int(obs_dim, "obs_dim", low=1)
        if self.state_dim * self.obs_dim > MAX_GAIN_ENTRIES:
            entries = self.state_dim * self.obs_dim
            raise OptionError(f"obs_dim: {self.obs_dim:,} pixels give a pixel gain of {entries:,} entries, above "
                              f"{MAX_GAIN_ENTRIES:,} (16 GiB in float32); crop or downsample the frames")
        self.input_dim = check_int(input_dim, "input_dim", low=0)
        self.frames = 1
        self._fit_report: FitReport | None = None

    @property
    def folded(self) -> bool:
        """Whether the feedback is folded into the dynamics (``input_dim = 0``): no control input."""
        return self.input_dim == 0

    # -- what each observer implements ------------------------------------------------------------

    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """The update of the carried state on checked inputs: ``x (B, n')`` (the estimate itself, ``n' = n``,
        unless the observer carries more, :attr:`carried_dim`), ``u (B, m)`` (ignored when folded), intensities
        ``y_next (B, p)`` of the parameters' dtype; returns the next carried state ``(B, n')``. Mark it
        ``@torch.jit.export`` in a subclass: the exported policy runs it."""
        raise NotImplementedError

    @property
    def carried_dim(self) -> int:
        """``n'``, the width of what the observer carries from step to step: ``n``, the estimate itself, unless
        a subclass carries more (a Koopman observer propagated in its lifted space carries ``z``)."""
        return self.state_dim

    def lift_estimate(self, x: torch.Tensor) -> torch.Tensor:
        """The carried state ``(B, n')`` that starts from the estimate ``x (B, n)`` (the estimate itself here)."""
        return x

    def read_estimate(self, carried: torch.Tensor) -> torch.Tensor:
        """The estimate ``x̂ (B, n)`` in a carried state ``(B, n')`` (the carried state itself here)."""
        return carried

    def fit(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor,
            **options) -> Observer:
        """Fit on ``states (B, T, n)``, ``inputs (B, T-1, m)`` (``None`` when folded) and
        ``observations (B, T, p)``; returns ``self`` with :attr:`fit_report` set."""
        raise NotImplementedError

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        """``M (n', n')``, the policy's own dynamics with ``u = -K x̂`` (what ``certify`` judges), detached."""
        raise NotImplementedError

    def linear_head(self) -> list[nn.Parameter] | None:
        """``[θ_1, ..., θ_j]`` when the update is linear in them, ``advance = regressors(x, u, y) @ θᵀ`` with
        ``θ = [θ_1 ... θ_j]`` (each ``(n, m_i)``, concatenated by columns); ``None`` otherwise (the default).
        What a Gauss-Newton preconditioner of the squared loss needs (``p2t.train.preconditioning``)."""
        return None

    def dynamics_gains(self) -> list[nn.Parameter]:
        """The dynamics blocks that an ``l1_dynamics`` / ``ridge_dynamics`` weighs in gradient training (the Koopman
        observer's ``A, B, C, d``, as its closed form); none by default (their weights are then refused)."""
        return []

    def constrained_head(self) -> tuple[int, int | None] | None:
        """Where the spectral-norm ball sits in :meth:`linear_head`: ``(i, j)`` with the ball on ``θ_i - θ_j K``
        (``j = None``: on ``θ_i`` alone), so that a proximal step can project onto it exactly; ``None`` (default)
        when the ball is not a block of the head."""
        return None

    def pixel_gains(self) -> list[nn.Parameter]:
        """The pixel gains ``L`` that L1 and ridge terms weigh: by default those of the observers this one wraps
        (its child modules), none for a plain observer without one."""
        return [gain for child in self.children() if isinstance(child, Observer) for gain in child.pixel_gains()]

    def projection(self) -> Observer | None:
        """The observer (this one, or one it wraps) whose ``project_(max_norm, gain, weight)`` projects the
        policy's internal dynamics onto the spectral-norm ball (projected gradient); ``None`` (the default)
        when there is none. By default: the first projection among the observers this one wraps."""
        return next((found for child in self.children() if isinstance(child, Observer)
                     if (found := child.projection()) is not None), None)

    def regression(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor,
                   **options) -> Regression:
        """The fit's regression on checked data (for :meth:`fit_regression`): the blocks, the pixel block
        (:meth:`_pixel_block`) and the mask of kept pixels. Only observers fitted by one regression implement it."""
        raise NotImplementedError(f"{type(self).__name__} is not fitted by one regression")

    def load_solution(self, coefficients: dict[str, torch.Tensor], pixel_gain: torch.Tensor,
                      context: dict[str, Any]) -> torch.Tensor:
        """Copy a solution into the parameters: ``coefficients`` by block name, ``pixel_gain (rows, p)`` scattered
        over every pixel (0 on the dropped ones); returns the dynamics matrix the :class:`FitReport` judges."""
        raise NotImplementedError(f"{type(self).__name__} is not fitted by one regression")

    def regressors(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``w (B, m_1 + ... + m_j)`` with ``advance(x, u, y_next) = w @ θᵀ`` on checked inputs (see
        :meth:`linear_head`); only observers with a linear head implement it."""
        raise NotImplementedError(f"{type(self).__name__} is not linear in its parameters")

    def spec(self) -> dict[str, Any]:
        """A plain description (``kind`` and constructor arguments) from which :meth:`from_spec` rebuilds
        this observer (its parameters then load by ``load_state_dict``)."""
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------------

    @staticmethod
    def from_spec(spec: dict[str, Any]) -> Observer:
        """A new observer (parameters at their initial values) of the description ``spec``.

        Raises:
            OptionError: when ``spec`` is not a mapping or names no registered kind.
        """
        if not isinstance(spec, dict) or "kind" not in spec:
            raise OptionError(f"spec: expected a mapping with a 'kind', found {spec!r}")
        fields = dict(spec)
        kind = fields.pop("kind")
        if kind not in _REGISTRY:
            raise OptionError(f"spec: unknown observer kind {kind!r}; registered: {sorted(_REGISTRY)}")
        return _REGISTRY[kind].build(**fields)

    @classmethod
    def build(cls, **fields) -> Observer:
        """The observer of :meth:`spec`'s fields (default: the constructor's keyword arguments)."""
        return cls(**fields)

    @property
    def fit_report(self) -> FitReport:
        """The :class:`FitReport` of the last :meth:`fit`.

        Raises:
            NotFittedError: before any fit.
        """
        if self._fit_report is None:
            raise NotFittedError(f"fit_report: this {type(self).__name__} has not been fitted yet; "
                                 "call fit(...) first")
        return self._fit_report

    def parameter_like(self) -> torch.Tensor:
        """A tensor of the observer's dtype and device (its first parameter or buffer)."""
        for tensor in (*self.parameters(), *self.buffers()):
            return tensor
        return torch.zeros(())

    @torch.jit.unused
    def forward(self, x: torch.Tensor, u: torch.Tensor | None, y_next: torch.Tensor) -> torch.Tensor:
        """One checked step.

        Args:
            x: estimates ``x̂_k``, shape ``(B, n)``.
            u: controls ``u_k``, shape ``(B, m)``, or ``None`` in the folded form.
            y_next: images ``y_{k+1}``, flattened, shape ``(B, p)``: intensities, or ``uint8`` codes
                (read as ``code / 255``, see :mod:`p2t_torch.pixels`).

        Returns:
            ``x̂_{k+1}``, shape ``(B, n)``: from the state carried from ``x̂_k`` (:meth:`lift_estimate`), one
            update, read back (:meth:`read_estimate`); the update itself for an observer that carries ``x̂``.
        """
        x = check_floating(check_shape(x, (None, self.state_dim), "x"), "x")
        y_next = check_pixel_values(check_shape(y_next, (x.shape[0], self.obs_dim), "y_next"), "y_next")
        if u is not None:
            u = check_shape(u, (x.shape[0], self.input_dim), "u")
        elif not self.folded:
            raise OptionError(f"u: required, shape ({x.shape[0]}, {self.input_dim}), since input_dim={self.input_dim}")
        like = self.parameter_like()
        if u is None:
            u = x.new_zeros(x.shape[0], 0)
        carried = self.advance(self.lift_estimate(x), u, as_intensities(y_next, like.dtype))
        return self.read_estimate(carried)

    def rollout(self, x0: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor) -> torch.Tensor:
        """Run the observer along trajectories.

        Args:
            x0: initial estimates, shape ``(B, n)``.
            inputs: ``u_1..u_{T-1}``, shape ``(B, T-1, m)``, or ``None`` in the folded form.
            observations: ``y_1..y_T``, shape ``(B, T, p)``; ``y_1`` is not used.

        Returns:
            ``x̂_1..x̂_T``, shape ``(B, T, n)``, with ``x̂_1 = x0``; the carried state is propagated (for an
            observer that carries more than ``x̂``, :attr:`carried_dim`, what the policy runs).
        """
        observations = check_shape(observations, (None, None, self.obs_dim), "observations")
        batch, horizon = self._check_observations(observations, "observations")
        x0 = check_finite(check_floating(check_shape(x0, (batch, self.state_dim), "x0"), "x0"), "x0")
        inputs = self._check_inputs(inputs, batch, horizon)
        like = self.parameter_like()
        carried, estimates = self.lift_estimate(x0), [x0]
        for k in range(horizon - 1):
            u = inputs[:, k] if inputs is not None else x0.new_zeros(batch, 0)
            y_next = check_pixel_values(observations[:, k + 1], "observations")
            carried = self.advance(carried, u, as_intensities(y_next, like.dtype))
            estimates.append(self.read_estimate(carried))
        return torch.stack(estimates, dim=1)

    # -- the template fit ----------------------------------------------------------------------------

    def fit_regression(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor, *,
                       solver: str = "auto", solver_options: dict | None = None, **options) -> Observer:
        """Fit by one regression: :meth:`regression` (with ``options``) → solve with ``solver`` (and
        ``solver_options``) → :meth:`load_solution` → :attr:`fit_report`. Returns ``self``."""
        started = time.perf_counter()
        check_choice(solver, SOLVERS, "solver")  # an unknown solver is refused before any work
        regression = self.regression(states, inputs, observations, **options)
        return self.fit_posed(regression, solver, solver_options, started)

    def fit_posed(self, regression: Regression, solver: str, solver_options: dict | None, started: float, *,
                  num_samples: int | None = None, path_note: str = "", gram_path: GramPath | None = None) -> Observer:
        """Solve a posed ``regression`` with ``solver`` → :meth:`load_solution` → :attr:`fit_report` (its clock
        from ``started``; ``num_samples``, ``path_note`` and ``gram_path`` where the problem's rows stand for
        other samples, e.g. the square-root rows of copies' statistics). Returns ``self``."""
        problem, kept = regression.problem, regression.kept
        solution, solver_name = solve(problem, solver, **(solver_options or {}))
        gram_path = gram_path_of(problem.pixels.codes) if gram_path is None else gram_path
        if solver_name.startswith("cvxpy"):
            gram_path = GramPath("none", "cvxpy forms no pixel Gram")
        pixel_gain = solution.pixels.new_zeros(solution.pixels.shape[0], self.obs_dim)
        pixel_gain[:, kept] = solution.pixels
        with torch.no_grad():
            dynamics = self.load_solution(solution.coefficients, pixel_gain, regression.context)
        constraint = problem.constraint
        weight = constraint.weight if constraint is not None else None
        self._fit_report = FitReport(
            solver=solver_name, objective=objective(problem, solution), iterations=solution.iterations,
            seconds=time.perf_counter() - started, spectral_norm=float(spectral_norm(dynamics)),
            spectral_radius=float(spectral_radius(dynamics)),
            weighted_norm=float(weighted_spectral_norm(dynamics, weight)) if weight is not None else None,
            max_norm=regression.context.get("max_norm"), gap=solution.gap, converged=solution.converged,
            num_samples=problem.num_samples if num_samples is None else num_samples, kept_pixels=int(kept.sum()),
            gram_path=gram_path.name, gram_path_reason=gram_path.reason, path=solution.path + path_note)
        return self

    def fit_on_copies(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor,
                      copies, *, ridge: float, gain: torch.Tensor | None, features: Callable,
                      free_blocks: list[tuple[str, int, float]], targets: Callable | None = None,
                      disturbances=None) -> Observer:
        """The closed form on the union of ``copies`` of the data, from their sufficient statistics
        (:func:`~p2t_torch.copies.copy_statistics`): ``min Σ ||Z' a + Y' b - T'||^2 + Σ_b r_b ||a_b||^2
        + ridge ||b||^2`` over every copy, ``Z' = features(x', u') (N, f)``, its columns the ``free_blocks``
        ``(name, width, r_b)`` in order (the names :meth:`load_solution` reads); ``T' = targets(x̂'_{k+1})``
        (default the estimates themselves). With ``disturbances``, the expected loss under them
        (:func:`~p2t_torch.robust.marginalised_statistics`: the copies' mean images and penalty). Returns ``self``."""
        started = time.perf_counter()
        gain, _ = self._check_constraint(None, gain, None)
        statistics = self.copies_statistics(states, inputs, observations, copies, features, targets)
        free_ridge = torch.cat([torch.full((width,), float(weight), dtype=torch.float64)
                                for _, width, weight in free_blocks])
        penalty = None
        if disturbances:
            positions = self.disturbance_positions(statistics.kept, disturbances)
            statistics, penalty, noise = marginalised_statistics(statistics, positions, disturbances)
            ridge = ridge + noise
        free, gains, value = solve_statistics(statistics, ridge, free_ridge if bool((free_ridge > 0).any()) else None,
                                              penalty)
        pixel_gain = gains.new_zeros(gains.shape[0], self.obs_dim)
        pixel_gain[:, statistics.kept] = gains
        coefficients, start = {}, 0
        for name, width, _ in free_blocks:
            coefficients[name], start = free[:, start:start + width], start + width
        with torch.no_grad():
            context = {"gain": gain.double() if gain is not None else None}
            dynamics = self.load_solution(coefficients, pixel_gain, context)
        path = gram_path_of(observations if observations.dtype == torch.uint8 else None)
        self._fit_report = FitReport(
            solver="lstsq", objective=value, iterations=0, seconds=time.perf_counter() - started,
            spectral_norm=float(spectral_norm(dynamics)), spectral_radius=float(spectral_radius(dynamics)),
            weighted_norm=None, max_norm=None, gap=None, converged=True, num_samples=statistics.num_samples,
            kept_pixels=int(statistics.kept.sum()), gram_path=path.name, gram_path_reason=path.reason,
            path="lstsq/sufficient-statistics")
        return self

    def copies_statistics(self, states, inputs, observations, copies, features: Callable,
                          targets: Callable | None = None) -> Statistics:
        """The checked data's :func:`~p2t_torch.copies.copy_statistics` over ``copies`` (a sequence of
        :class:`~p2t_torch.copies.Copy`), warning when no pixel varies."""
        states, inputs, observations, batch, horizon = self._check_fit_data(states, inputs, observations)
        check_finite(observations, "observations")
        if isinstance(copies, Copy) or not all(isinstance(copy, Copy) for copy in copies):
            raise OptionError(f"copies: expected a sequence of Copy, found {copies!r:.80}")
        inputs = inputs if inputs is not None else states.new_zeros(batch, horizon - 1, 0)
        statistics = copy_statistics(states, inputs, observations, list(copies), features, targets)
        warn_if_blind(statistics.kept, statistics.num_samples)
        return statistics

    def record_fit_report(self, report: FitReport) -> None:
        """Set :attr:`fit_report` (an observer that fits through another, e.g. a wrapper, passes its report on)."""
        self._fit_report = report

    # -- shared by subclasses --------------------------------------------------------------------

    @staticmethod
    def _pixel_block(observations: torch.Tensor, *, l1: float, ridge: float) -> tuple[PixelBlock, torch.Tensor]:
        """The regression's pixel block from checked ``observations (B, T, p)``: ``y_2..y_T`` stacked
        ``(N, q)`` on the ``q`` pixels that vary (the others get ``L = 0``; their value lives in ``d``),
        ``uint8`` codes kept for exact Grams; and the mask ``(p,)`` of the kept pixels.

        Raises:
            NonFiniteError: for NaN or Inf anywhere in ``observations``.
        """
        batch, horizon, _ = observations.shape
        future_images = observations[:, 1:]
        kept = varying_pixels(future_images)
        if kept is None or not bool(torch.isfinite(observations[:, 0]).all()):
            check_finite(observations, "observations")  # raises, naming the first bad index
        warn_if_blind(kept, batch * (horizon - 1))
        kept_index = kept.nonzero().squeeze(1)
        kept_images = torch.gather(future_images, 2, kept_index.expand(batch, horizon - 1, -1))
        kept_images = kept_images.reshape(batch * (horizon - 1), -1)
        block = PixelBlock(values=as_intensities(kept_images, torch.float64),
                           codes=kept_images if kept_images.dtype == torch.uint8 else None, l1=l1, ridge=ridge)
        return block, kept

    def _marginalised(self, block: PixelBlock, kept: torch.Tensor, disturbances) -> PixelBlock:
        """The pixel block of the expected loss under ``disturbances`` (:mod:`p2t_torch.robust`): noise as the
        ridge ``N σ²``, a mask model as the mean images and the penalty ``R``; ``block`` itself without any."""
        models = check_disturbances(disturbances)
        if not models:
            return block
        positions = self.disturbance_positions(kept, models)
        mean, penalty, mean_gram = mask_moments(block.values, positions, models, codes=block.codes)
        ridge = block.ridge + noise_ridge(block.values.shape[0], models)
        if penalty is None:  # noise only (or nothing covered): the integer Gram path stays
            return dataclasses.replace(block, ridge=ridge)
        return dataclasses.replace(block, values=mean, codes=None, ridge=ridge, penalty=penalty, gram_matrix=mean_gram)

    def disturbance_positions(self, kept: torch.Tensor, disturbances) -> torch.Tensor:
        """``(q, 2)`` (row, column) in the frame of the ``kept (p,)`` pixels, for the models of ``disturbances``
        (checked: an occlusion's frame must be the observer's)."""
        models = check_disturbances(disturbances)
        for model in models:
            if isinstance(model, OcclusionModel) and model.height * model.width * self.frames != self.obs_dim:
                raise OptionError(f"disturbances: the occlusion's {model.height}x{model.width} frame has "
                                  f"{model.height * model.width} pixels; the observer reads obs_dim={self.obs_dim}")
        width = next((model.width for model in models if isinstance(model, OcclusionModel)), 1)
        return pixel_positions(kept.nonzero().squeeze(1) % (self.obs_dim // self.frames), width)

    # -- input checks shared by subclasses -------------------------------------------------------

    def _check_fit_data(self, states, inputs, observations):
        """``(states, inputs, observations, batch, horizon)`` checked for a fit: shapes, dtypes, finiteness
        of the states and inputs (the images' finiteness is checked by :meth:`_pixel_block`)."""
        observations = check_shape(observations, (None, None, self.obs_dim), "observations")
        if observations.shape[0] == 0:
            raise ShapeError(f"observations: expected at least one trajectory, found shape {tuple(observations.shape)}")
        batch, horizon = self._check_observations(observations, "observations")
        states = check_floating(check_shape(states, (batch, horizon, self.state_dim), "states"), "states")
        inputs = self._check_inputs(inputs, batch, horizon)
        check_finite(states, "states")
        if inputs is not None:
            check_finite(inputs, "inputs")
        return states, inputs, observations, batch, horizon

    def _check_feedback_gain(self, gain) -> torch.Tensor:
        """The teacher's ``K (m, n)`` for :meth:`internal_dynamics` (refused when folded)."""
        if self.folded:
            raise OptionError("gain: the folded observer (input_dim=0) already holds A - B K; pass no gain")
        gain = check_floating(check_shape(gain, (self.input_dim, self.state_dim), "gain"), "gain")
        return check_finite(gain, "gain")

    def _check_constraint(self, max_norm, gain, weight) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """The checked ``(gain, weight)`` of a constraint (numpy arrays become tensors)."""
        if max_norm is None:
            if gain is not None and self.folded:
                raise OptionError("gain: the folded observer (input_dim=0) already holds A - B K; pass no gain")
            if weight is not None:
                raise OptionError("weight: only used with max_norm; set max_norm as well")
            return (None if gain is None else check_shape(gain, (self.input_dim, self.state_dim), "gain")), None
        if not isinstance(max_norm, int | float) or not max_norm > 0 or max_norm == float("inf"):
            raise OptionError(f"max_norm: expected a finite number > 0, found {max_norm!r}")
        if self.folded:
            if gain is not None:
                raise OptionError("gain: the folded observer (input_dim=0) already holds A - B K; pass no gain")
        elif gain is None:
            raise OptionError(f"max_norm: constraining A - B K needs the teacher's gain K of shape "
                              f"({self.input_dim}, {self.state_dim}); pass gain=K")
        if gain is not None:
            gain = check_finite(check_shape(gain, (self.input_dim, self.state_dim), "gain"), "gain")
        if weight is not None:
            weight = check_shape(weight, (self.state_dim, self.state_dim), "weight")
            check_finite(weight, "weight")
            if not torch.allclose(weight, weight.mT):
                raise OptionError("weight: expected a symmetric positive-definite matrix, found an asymmetric one")
            if float(torch.linalg.eigvalsh(weight.double()).min()) <= 0:
                raise OptionError("weight: expected a positive-definite matrix, found eigenvalues <= 0")
        return gain, weight

    def _check_observations(self, observations: torch.Tensor, name: str) -> tuple[int, int]:
        check_shape(observations, (None, None, self.obs_dim), name)
        check_pixel_values(observations, name)
        batch, horizon, _ = observations.shape
        if horizon < 2:
            raise OptionError(f"{name}: trajectories need T >= 2 steps, found T={horizon}")
        return batch, horizon

    def _check_inputs(self, inputs: torch.Tensor | None, batch: int, horizon: int) -> torch.Tensor | None:
        if self.folded:
            if inputs is not None:
                raise OptionError("inputs: the folded observer (input_dim=0) takes no inputs; pass None")
            return None
        if inputs is None:
            raise OptionError(f"inputs: required, shape ({batch}, {horizon - 1}, {self.input_dim}), "
                              f"since input_dim={self.input_dim}")
        inputs = check_shape(inputs, (batch, horizon - 1, self.input_dim), "inputs")
        return check_floating(inputs, "inputs")
