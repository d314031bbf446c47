"""Marginalised image disturbances: the fit's expected loss under a disturbance model, in closed form.

An observer linear in its pixels, ``x̂ = a + L ỹ``, fitted on disturbed images ``ỹ`` has the expected loss::

    E Σ_k ||t_k - a_k - L ỹ_k||^2 = Σ_k ||t_k - a_k - L ȳ_k||^2 + tr(L R Lᵀ),   ȳ_k = E ỹ_k,   R = Σ_k Cov(ỹ_k)

so the robust fit is the plain fit on the mean images ``ȳ`` with the quadratic penalty ``R`` beside the
ridge: one solve, no copies of the images (van der Maaten et al. 2013, "Learning with marginalized
corrupted features"). The models, on intensities in ``[0, 1]`` (grey levels / 255):

- :class:`NoiseModel`: ``ỹ = y + ε``, ``ε ~ N(0, σ² I)``: ``ȳ = y``, ``R = N σ² I`` (a ridge on ``L``).
- :class:`DropoutModel`: every pixel independently replaced by the grey ``c`` with probability ``q``.
- :class:`OcclusionModel`: one ``h x w`` rectangle of grey ``c`` at a uniformly random place (as
  ``envs.image_ops.Occlusion`` draws it, ``h, w`` from the area and the frame's aspect ratio).

A mask model writes ``ỹ = y + m ∘ d`` with ``d = c - y`` and a random 0/1 mask ``m`` of mean ``π`` and
second moment ``Π = E[m mᵀ]``: ``ȳ = y + π ∘ d`` and ``Cov(ỹ) = (Π - π πᵀ) ∘ d dᵀ``, summed
``R = (Π - π πᵀ) ∘ DᵀD``. For the rectangle ``Π`` factorises over rows and columns:
``Π_ij = P_rows(r_i, r_j) P_cols(c_i, c_j)``, each the fraction of the patch's placements covering both.
Noise composes with one mask model (independent, added after it). What is not modelled: the uint8
rounding and clipping of the disturbed image, and the camera pipeline after the disturbance (the
blur smooths a patch's edges): the models act on the observed image.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from p2t_torch.copies import Statistics
from p2t_torch.errors import OptionError
from p2t_torch.pixels import pixel_gram
from p2t_torch.validation import check_int


def _check_grey(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 255:
        raise OptionError(f"{name}: expected a grey level in [0, 255], found {value!r}")
    return float(value)


@dataclass(frozen=True)
class NoiseModel:
    """Additive pixel noise of ``std`` grey levels, independent per pixel and frame."""

    std: float

    def __post_init__(self):
        if isinstance(self.std, bool) or not isinstance(self.std, int | float) or not 0 <= self.std < math.inf:
            raise OptionError(f"std: expected a noise level >= 0 in grey levels, found {self.std!r}")

    def sample(self, values: torch.Tensor, positions: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One draw on ``values (N, q)`` (intensities); the Monte Carlo reference of :func:`expected_moments`."""
        noise = torch.randn(values.shape, generator=generator, dtype=values.dtype)
        return values + (self.std / 255.0) * noise


def _check_probability(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise OptionError(f"{name}: expected the fraction of frames disturbed, in [0, 1], found {value!r}")
    return float(value)


def _sometimes(mean: torch.Tensor, second: torch.Tensor, probability: float) -> tuple[torch.Tensor, torch.Tensor]:
    """A mask applied to a ``probability`` fraction of frames: ``(p π, p Π - p² π πᵀ)`` (or its diagonal);
    ``second`` is overwritten."""
    mean = probability * mean
    if second.ndim == 1:
        return mean, second.mul_(probability).sub_(mean.square())
    return mean, second.mul_(probability).sub_(torch.outer(mean, mean))


@dataclass(frozen=True)
class DropoutModel:
    """Every pixel independently replaced by the grey ``value`` with probability ``rate``, in a ``probability``
    fraction of the frames (the others clean)."""

    rate: float
    value: float = 0.0
    probability: float = 1.0

    def __post_init__(self):
        if isinstance(self.rate, bool) or not isinstance(self.rate, int | float) or not 0 <= self.rate < 1:
            raise OptionError(f"rate: expected a dropout probability in [0, 1), found {self.rate!r}")
        _check_grey(self.value, "value")
        _check_probability(self.probability, "probability")

    def coverage(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``π (q,)`` and ``Π - π πᵀ``: its diagonal ``(q,)`` when every frame is disturbed (independent pixels),
        else ``(q, q)`` (whether a frame is disturbed couples its pixels: ``Π_ij = p rate²``)."""
        q = positions.shape[0]
        mean = torch.full((q,), float(self.rate), dtype=torch.float64, device=positions.device)
        if self.probability == 1.0:
            return _sometimes(mean, mean.clone(), 1.0)
        second = torch.full((q, q), float(self.rate) ** 2, dtype=torch.float64, device=positions.device)
        second.diagonal().copy_(mean)
        return _sometimes(mean, second, self.probability)

    def sample(self, values: torch.Tensor, positions: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        mask = torch.rand(values.shape, generator=generator, dtype=values.dtype) < self.rate
        mask &= torch.rand((values.shape[0], 1), generator=generator, dtype=values.dtype) < self.probability
        return torch.where(mask, values.new_tensor(self.value / 255.0), values)


@dataclass(frozen=True)
class OcclusionModel:
    """One rectangle of grey ``value`` covering ``area`` of a ``height x width`` frame, uniformly placed.

    The rectangle is ``max(1, round(sqrt(area) height)) x max(1, round(sqrt(area) width))``, as
    ``envs.image_ops.Occlusion(area)`` draws it, or ``size = (rows, columns)`` when given; in a
    ``probability`` fraction of the frames (the others clean).
    """

    area: float
    height: int
    width: int
    value: float = 0.0
    size: tuple[int, int] | None = None
    probability: float = 1.0

    def __post_init__(self):
        if isinstance(self.area, bool) or not isinstance(self.area, int | float) or not 0 <= self.area < 1:
            raise OptionError(f"area: expected an occluded fraction in [0, 1), found {self.area!r}")
        check_int(self.height, "height", low=1)
        check_int(self.width, "width", low=1)
        _check_grey(self.value, "value")
        _check_probability(self.probability, "probability")
        if self.size is not None:
            if (len(self.size) != 2 or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in self.size)):
                raise OptionError(f"size: expected (rows, columns) >= 1, found {self.size!r}")
            if self.size[0] > self.height or self.size[1] > self.width:
                raise OptionError(f"size: a {self.size[0]}x{self.size[1]} patch does not fit the "
                                  f"{self.height}x{self.width} frame")

    @property
    def patch(self) -> tuple[int, int]:
        if self.size is not None:
            return tuple(self.size)
        scale = math.sqrt(self.area)
        return max(1, round(scale * self.height)), max(1, round(scale * self.width))

    @staticmethod
    def _pair_coverage(size: int, patch: int, device) -> torch.Tensor:
        """``P (size, size)``: the fraction of the ``size - patch + 1`` placements covering both of two rows."""
        index = torch.arange(size, device=device)
        low = (torch.maximum(index[:, None], index[None, :]) - patch + 1).clamp(min=0)
        high = torch.minimum(index[:, None], index[None, :]).clamp(max=size - patch)
        return (high - low + 1).clamp(min=0).to(torch.float64) / (size - patch + 1)

    def coverage(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``π (q,)`` and ``Π - π πᵀ (q, q)`` for pixels at ``positions (q, 2)`` (row, column)."""
        if self.area == 0 and self.size is None:
            q = positions.shape[0]
            zeros = torch.zeros(q, dtype=torch.float64, device=positions.device)
            return zeros, torch.zeros(q, q, dtype=torch.float64, device=positions.device)
        box_h, box_w = self.patch
        rows = self._pair_coverage(self.height, box_h, positions.device)[positions[:, 0]][:, positions[:, 0]]
        columns = self._pair_coverage(self.width, box_w, positions.device)[positions[:, 1]][:, positions[:, 1]]
        second = rows.mul_(columns)
        return _sometimes(second.diagonal().clone(), second, self.probability)

    def sample(self, values: torch.Tensor, positions: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        if self.area == 0 and self.size is None:
            return values
        box_h, box_w = self.patch
        count = values.shape[0]
        tops = torch.randint(0, self.height - box_h + 1, (count, 1), generator=generator)
        lefts = torch.randint(0, self.width - box_w + 1, (count, 1), generator=generator)
        rows, columns = positions[:, 0][None, :], positions[:, 1][None, :]
        covered = (rows >= tops) & (rows < tops + box_h) & (columns >= lefts) & (columns < lefts + box_w)
        covered &= torch.rand((count, 1), generator=generator, dtype=values.dtype) < self.probability
        return torch.where(covered, values.new_tensor(self.value / 255.0), values)


MODELS = (NoiseModel, DropoutModel, OcclusionModel)
Disturbance = NoiseModel | DropoutModel | OcclusionModel


def check_disturbances(disturbances: Sequence[Disturbance] | Disturbance | None) -> tuple[Disturbance, ...]:
    """The models as a tuple: noise models and at most one mask model (dropout or occlusion)."""
    if disturbances is None:
        return ()
    if isinstance(disturbances, MODELS):
        disturbances = (disturbances,)
    disturbances = tuple(disturbances)
    for model in disturbances:
        if not isinstance(model, MODELS):
            raise OptionError(f"disturbances: unknown disturbance {model!r}; expected NoiseModel, DropoutModel or "
                              "OcclusionModel (p2t_torch.robust)")
    if sum(not isinstance(model, NoiseModel) for model in disturbances) > 1:
        raise OptionError("disturbances: at most one mask model (DropoutModel or OcclusionModel); two masks do "
                          "not compose in closed form")
    return disturbances


def pixel_positions(kept_index: torch.Tensor, width: int) -> torch.Tensor:
    """``(q, 2)`` (row, column) of flattened row-major pixel indices."""
    return torch.stack([kept_index // width, kept_index % width], dim=1)


def noise_ridge(num_samples: int, disturbances: Sequence[Disturbance]) -> float:
    """``N Σ σ²`` (intensities) of the noise models: additive noise is exactly this ridge on ``L``."""
    return sum(num_samples * (model.std / 255.0) ** 2 for model in check_disturbances(disturbances)
               if isinstance(model, NoiseModel))


def mask_moments(values: torch.Tensor, positions: torch.Tensor, disturbances: Sequence[Disturbance], *,
                 codes: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """``(ȳ (N, q), R (q, q), ȲᵀȲ (q, q))`` of the mask model among ``disturbances``; ``(values, None, None)``
    without one, or when it covers nothing (the plain fit, exactly).

    Both Grams come from the one pixel Gram ``G = YᵀY`` (exact integers from ``codes``) and the column sums
    ``s = Yᵀ1``: with ``K = diag(1 - π)``, ``ȲᵀȲ = K G K + c (K s πᵀ + π sᵀ K) + N c² π πᵀ`` and
    ``DᵀD = G - c (s 1ᵀ + 1 sᵀ) + N c² 1 1ᵀ``, so the robust fit costs one Gram, as the plain one.
    """
    masks = [model for model in check_disturbances(disturbances) if not isinstance(model, NoiseModel)]
    if not masks:
        return values, None, None
    covered, spread = masks[0].coverage(positions)
    if not bool(covered.any()):
        return values, None, None
    values = values.to(torch.float64)
    fill = masks[0].value / 255.0
    mean = values * (1.0 - covered) + fill * covered
    penalty, mean_gram = _mask_grams(pixel_gram(values, codes), values.sum(0), values.shape[0], covered, spread, fill)
    return mean, penalty, mean_gram


def _mask_grams(gram: torch.Tensor, sums: torch.Tensor, count: int, covered: torch.Tensor, spread: torch.Tensor,
                fill: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(R, ȲᵀȲ)`` from ``G = YᵀY`` (overwritten), ``s = Yᵀ1``, ``N = count``, ``π = covered``, ``Π - ππᵀ = spread``
    (or its diagonal; overwritten) and the grey ``c = fill`` (see :func:`mask_moments`)."""
    kept = 1.0 - covered
    if spread.ndim == 1:  # independent pixels: diagonal
        penalty = torch.diag(spread * (gram.diagonal() - 2 * fill * sums + count * fill ** 2))
    else:
        # (Π - ππᵀ) ∘ DᵀD with DᵀD = G - c (s1ᵀ + 1sᵀ) + N c² (for c = 0, G itself)
        deviations = gram if fill == 0 else gram - fill * (sums[:, None] + sums[None, :] - count * fill)
        penalty = spread.mul_(deviations)
    mean_gram = gram.mul_(kept[:, None]).mul_(kept[None, :])  # K G K, in place of G
    if fill != 0:
        weighted = kept * sums
        mean_gram += fill * (torch.outer(weighted, covered) + torch.outer(covered, weighted)
                             + count * fill * torch.outer(covered, covered))
    return penalty, mean_gram


def marginalised_statistics(statistics: Statistics, positions: torch.Tensor, disturbances: Sequence[Disturbance]
                            ) -> tuple[Statistics, torch.Tensor | None, float]:
    """The statistics of the expected loss under ``disturbances``, for a closed form on copies' statistics
    (:func:`~p2t_torch.copies.solve_statistics`): ``(statistics of the mean images, R (q, q) or None, N σ²)``.

    The mean images ``Ȳ = Y K + 1 (c π)ᵀ`` (``K = diag(1 - π)``) are affine in ``Y``, so every statistic follows
    from the plain ones and the column sums: ``Zᵀ Ȳ = ZᵀY K + (Zᵀ1)(c π)ᵀ``, ``ȲᵀT = K YᵀT + c π (1ᵀT)ᵀ``,
    and ``ȲᵀȲ``, ``R`` as in :func:`mask_moments`. ``positions (q, 2)``: the kept pixels' (row, column).
    """
    noise = noise_ridge(statistics.num_samples, disturbances)
    masks = [model for model in check_disturbances(disturbances) if not isinstance(model, NoiseModel)]
    if not masks:
        return statistics, None, noise
    if statistics.pixel_sums is None or statistics.free_sums is None or statistics.target_sums is None:
        raise OptionError("statistics: the column sums are needed for a disturbance's mean images "
                          "(copy_statistics sets them)")
    covered, spread = masks[0].coverage(positions)
    if not bool(covered.any()):
        return statistics, None, noise
    fill, kept = masks[0].value / 255.0, 1.0 - covered
    penalty, mean_gram = _mask_grams(statistics.pixel_gram.clone(), statistics.pixel_sums, statistics.num_samples,
                                     covered, spread, fill)
    shift = fill * covered  # c π
    mean = dataclasses.replace(
        statistics, pixel_gram=mean_gram,
        free_pixels=statistics.free_pixels * kept + torch.outer(statistics.free_sums, shift),
        pixel_targets=statistics.pixel_targets * kept[:, None] + torch.outer(shift, statistics.target_sums),
        pixel_sums=statistics.pixel_sums * kept + statistics.num_samples * shift, exact_codes=False)
    return mean, penalty, noise


def expected_moments(values: torch.Tensor, positions: torch.Tensor,
                     disturbances: Sequence[Disturbance]) -> tuple[torch.Tensor, torch.Tensor]:
    """``(ȳ (N, q), R (q, q))`` of the images ``values (N, q)`` (intensities) under ``disturbances``: the mask
    model's moments plus the noise's ``N σ² I``."""
    mean, penalty, _ = mask_moments(values, positions, disturbances)
    q = values.shape[1]
    noise = noise_ridge(values.shape[0], disturbances) * torch.eye(q, dtype=torch.float64, device=values.device)
    return mean.to(torch.float64), noise if penalty is None else penalty + noise


__all__ = ["Disturbance", "DropoutModel", "NoiseModel", "OcclusionModel", "check_disturbances", "expected_moments",
           "marginalised_statistics", "mask_moments", "noise_ridge", "pixel_positions"]
