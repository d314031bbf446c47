"""Transformed copies of a fit's data (a scene's symmetries) and the closed form on their sufficient statistics.

A :class:`Copy` maps every sample of a demonstration to a transformed one::

    x' = M x + c,   u' = U u,   y'_j = y_{s(j)}  (0 where s(j) = -1)

(a mirror: ``M = -I``, ``U = -I``, ``s`` flips each row of the frame; a move along the rail by ``d`` pixels:
``c = d · metres-per-pixel`` on ``x``, ``s(j) = j - d`` within the row, 0 entering). Fitting the linear observer
on the union of copies needs no copies: its closed form reads only the Grams and cross-products

    Z^T Z,  Z^T Y,  Z^T T,  Y^T Y,  Y^T T,  ||T||^2      (Z = [x_k, u_k, 1], Y = y_{k+1}, T = x_{k+1})

and a copy's are the plain ones transformed: ``Z' = Z A^T`` (``A`` affine in ``M, c, U``), ``T' = T M^T + 1 c^T``,
``Y' = Y S`` for the 0/1 selection ``S`` of ``s``, so ``Y'^T Y' = S^T (Y^T Y) S`` is a gather of the plain pixel
Gram. One Gram over the plain samples (on the pixels that the copies read) and one gather per copy replace a
Gram over ``len(copies)`` times the samples: the same fit, to rounding (:func:`copy_statistics`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.linalg import code_product, psd_solve, transposed_product
from p2t_torch.pixels import (
    LEVELS,
    as_intensities,
    centred_gram,
    code_column_sums,
    code_gram,
    pixel_gram,
    varying_pixels,
)


@dataclass(frozen=True)
class Copy:
    """One transformed copy of the data (see the module): ``pixel_source (p,)`` long, ``-1`` for a pixel filled
    with 0; ``state_matrix M (n, n)``, ``state_offset c (n,)``, ``input_matrix U (m, m)``, float64."""

    pixel_source: torch.Tensor
    state_matrix: torch.Tensor
    state_offset: torch.Tensor
    input_matrix: torch.Tensor

    def __post_init__(self):
        source = self.pixel_source
        if not isinstance(source, torch.Tensor) or source.dim() != 1 or source.dtype != torch.long:
            raise ShapeError(f"pixel_source: expected a 1-d long tensor, found {getattr(source, 'shape', source)!r}")
        if source.numel() and (int(source.min()) < -1 or int(source.max()) >= source.numel()):
            raise OptionError(f"pixel_source: expected indices in [-1, {source.numel()}), found "
                              f"[{int(source.min())}, {int(source.max())}]")
        n = self.state_matrix.shape[0] if self.state_matrix.dim() == 2 else -1
        if self.state_matrix.shape != (n, n) or self.state_offset.shape != (n,):
            raise ShapeError(f"state_matrix, state_offset: expected (n, n) and (n,), found "
                             f"{tuple(self.state_matrix.shape)} and {tuple(self.state_offset.shape)}")
        m = self.input_matrix.shape[0] if self.input_matrix.dim() == 2 else -1
        if self.input_matrix.shape != (m, m):
            raise ShapeError(f"input_matrix: expected (m, m), found {tuple(self.input_matrix.shape)}")

    @classmethod
    def identity(cls, obs_dim: int, state_dim: int, input_dim: int) -> Copy:
        """The data themselves."""
        eye = lambda k: torch.eye(k, dtype=torch.float64)  # noqa: E731
        return cls(torch.arange(obs_dim), eye(state_dim), torch.zeros(state_dim, dtype=torch.float64), eye(input_dim))

    def then(self, other: Copy) -> Copy:
        """``other`` applied after ``self`` (``y'' = other(self(y))``)."""
        source = torch.where(other.pixel_source >= 0, self.pixel_source[other.pixel_source.clamp(min=0)],
                             torch.full_like(other.pixel_source, -1))
        return Copy(source, other.state_matrix @ self.state_matrix,
                    other.state_matrix @ self.state_offset + other.state_offset, other.input_matrix @ self.input_matrix)

    def images(self, observations: torch.Tensor) -> torch.Tensor:
        """The copy's frames ``(..., p)`` of ``observations (..., p)``."""
        filled = torch.cat([observations, observations.new_zeros(*observations.shape[:-1], 1)], dim=-1)
        return filled[..., torch.where(self.pixel_source >= 0, self.pixel_source, observations.shape[-1])]

    def states(self, states: torch.Tensor) -> torch.Tensor:
        """``M x + c`` for ``states (..., n)``."""
        return states @ self.state_matrix.to(states).mT + self.state_offset.to(states)

    def inputs(self, inputs: torch.Tensor) -> torch.Tensor:
        """``U u`` for ``inputs (..., m)``."""
        return inputs @ self.input_matrix.to(inputs).mT


@dataclass
class Statistics:
    """The closed form's sufficient statistics summed over copies, on the ``q`` kept pixels.

    ``free_gram = Σ Z^T Z (f, f)``, ``free_pixels = Σ Z^T Y (f, q)``, ``free_targets = Σ Z^T T (f, n)``,
    ``pixel_gram = Σ Y^T Y (q, q)``, ``pixel_targets = Σ Y^T T (q, n)``, ``targets_gram = Σ T^T T (n, n)`` and
    ``targets_sq = Σ ||T||_F^2``, over ``num_samples`` rows in all; ``kept (p,)`` the mask of the pixels that vary
    in the union of the copies; the column sums ``free_sums = Σ Z^T 1 (f,)``, ``pixel_sums = Σ Y^T 1 (q,)`` and
    ``target_sums = Σ T^T 1 (n,)`` (what a disturbance's mean images need,
    :func:`~p2t_torch.robust.marginalised_statistics`); ``exact_codes``: the pixel Gram and sums are those of
    ``uint8`` codes (integers over ``255²`` and ``255``), so :func:`solve_statistics` centres them exactly.
    """

    free_gram: torch.Tensor
    free_pixels: torch.Tensor
    free_targets: torch.Tensor
    pixel_gram: torch.Tensor
    pixel_targets: torch.Tensor
    targets_sq: float
    num_samples: int
    kept: torch.Tensor
    targets_gram: torch.Tensor | None = None
    free_sums: torch.Tensor | None = None
    pixel_sums: torch.Tensor | None = None
    target_sums: torch.Tensor | None = None
    exact_codes: bool = False


def union_varying_pixels(future_images: torch.Tensor, copies: list[Copy],
                         varying: torch.Tensor | None = None) -> torch.Tensor:
    """Mask ``(p,)`` of the pixels that vary over the union of the copies of ``future_images (B, T, p)``: those
    reading a varying pixel in some copy, and those constant in every copy at values that differ between copies.
    ``varying``: the mask of the pixels that vary in the data themselves, when known."""
    varying = varying_pixels(future_images) if varying is None else varying
    first = future_images[0, 0]
    kept = torch.zeros_like(varying)
    constants = []
    for copy in copies:
        source = copy.pixel_source
        inside = source >= 0
        reads_varying = torch.zeros_like(varying)
        reads_varying[inside] = varying[source[inside]]
        kept |= reads_varying
        value = torch.zeros_like(first)
        value[inside] = first[source[inside]]
        constants.append(value)
    stacked = torch.stack(constants)
    return kept | (stacked != stacked[0]).any(0)


def linear_features(states: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
    """The linear observer's free regressors ``Z = [x_k, u_k, 1] (N, n + m + 1)``."""
    return torch.cat([states, inputs, states.new_ones(states.shape[0], 1)], dim=1)


def affine_features_map(copy: Copy) -> torch.Tensor:
    """``A (f, f)`` with ``linear_features(M x + c, U u) = linear_features(x, u) A^T`` (``f = n + m + 1``)."""
    n, m = copy.state_matrix.shape[0], copy.input_matrix.shape[0]
    matrix = torch.zeros(n + m + 1, n + m + 1, dtype=torch.float64)
    matrix[:n, :n], matrix[:n, -1] = copy.state_matrix, copy.state_offset
    matrix[n:n + m, n:n + m], matrix[-1, -1] = copy.input_matrix, 1.0
    return matrix


def distinct_frames(frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The distinct rows of ``frames (N, k)``: ``(U, k)``, each sample's row ``(N,)`` and each row's count
    ``(U,)``. Repeated frames (a relabelled copy reuses its frame; a pole at rest shows the same one) then
    enter the pixel Gram once, weighted."""
    if frames.shape[1] == 0:
        return frames[:1], torch.zeros(frames.shape[0], dtype=torch.long), torch.tensor([frames.shape[0]])
    unique, inverse, counts = torch.unique(frames, dim=0, return_inverse=True, return_counts=True)
    return unique, inverse, counts


def weighted_code_sums(codes: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """``Σ_i c_i q_i (k,)`` of ``uint8 codes (U, k)`` with counts ``c (U,)``, exactly (int64), as float64."""
    smallest = int(counts.min()) if counts.numel() else 1
    total = code_column_sums(codes) * smallest
    repeated = (counts > smallest).nonzero().squeeze(1)
    if repeated.numel():
        total += ((counts[repeated] - smallest).unsqueeze(1) * codes[repeated].to(torch.int64)).sum(0)
    return total.to(torch.float64)


def weighted_pixel_gram(values: torch.Tensor | None, codes: torch.Tensor | None, counts: torch.Tensor) -> torch.Tensor:
    """``Σ_i c_i y_i y_i^T (k, k)`` over the rows of ``values (U, k)`` with counts ``c (U,)``: one
    :func:`~p2t_torch.pixels.pixel_gram` of every row, times the smallest count ``c_0`` (exact in integers for
    ``uint8`` codes), plus ``(c_i - c_0) y_i y_i^T`` of the rows seen more often (few: a pole at rest), in float64
    on the codes (exact too). ``values`` may be ``None`` with codes (then read as ``code / 255``)."""
    smallest = int(counts.min()) if counts.numel() else 1
    total = code_gram(codes) if values is None else pixel_gram(values, codes)
    total.mul_(smallest)  # every frame as often (relabelled copies): one Gram
    repeated = (counts > smallest).nonzero().squeeze(1)
    if repeated.numel():
        rows = values[repeated] if codes is None else codes[repeated].to(total.dtype)
        extra = (rows * (counts[repeated] - smallest).to(rows.dtype).unsqueeze(1)).mT @ rows
        total += extra if codes is None else extra / (LEVELS * LEVELS)
    return total


def copy_statistics(states: torch.Tensor, inputs: torch.Tensor, observations: torch.Tensor,
                    copies: list[Copy], features=linear_features, targets=None) -> Statistics:
    """:class:`Statistics` of a regression on ``[features(x_k, u_k), y_{k+1}]`` over the union of ``copies``.

    Args:
        states: ``x̂_1..x̂_T (B, T, n)``; inputs: ``u (B, T-1, m)`` (``m = 0``: an empty tensor); observations:
            ``(B, T, p)`` intensities or ``uint8`` codes (the pixel Gram then exact in integers), ``y_1`` unused.
        copies: the copies to sum over (:meth:`Copy.identity` for the data themselves).
        features: ``Z = features(x (N, n), u (N, m)) (N, f)`` float64, the free regressors of a copy's
            samples (default :func:`linear_features`; the Koopman observer's lifted ones).
        targets: ``T' = targets(x̂' (N, n)) (N, t)``, the regression's targets from a copy's next estimates
            (default: those estimates; a Koopman observer propagated in its lifted space, their lifting).

    The plain Gram is formed once, on the distinct frames (:func:`distinct_frames`) and the varying pixels
    that some copy reads (the plain fit's, and those the moves bring in); the constant pixels read
    (``y_j = v_j``) follow from the column sums. Each copy adds ``S^T G_E S`` (a gather), its own
    ``Z'^T Z'``, ``Z'^T T'`` and ``Z'^T Y S`` (the last on the distinct frames, ``Z'`` summed over each
    frame's samples).
    """
    if not copies:
        raise OptionError("copies: expected at least one copy (Copy.identity for the data themselves)")
    batch, horizon, width = observations.shape
    n, m = states.shape[-1], inputs.shape[-1]
    for copy in copies:
        if copy.pixel_source.numel() != width or copy.state_matrix.shape[0] != n or copy.input_matrix.shape[0] != m:
            raise ShapeError(f"copies: each copy must map {width} pixels, {n} states and {m} inputs; found "
                             f"{copy.pixel_source.numel()}, {copy.state_matrix.shape[0]}, {copy.input_matrix.shape[0]}")
    future = observations[:, 1:]
    varying_in_data = varying_pixels(future)
    kept = union_varying_pixels(future, copies, varying_in_data)
    kept_index = kept.nonzero().squeeze(1)
    sources = torch.stack([copy.pixel_source[kept_index] for copy in copies])  # (S, q), -1: filled with 0
    read = torch.unique(sources[sources >= 0])  # the plain pixels that some copy reads
    varying = varying_in_data[read]
    read = torch.cat([read[varying], read[~varying]])  # E: the varying ones first, then the constant ones
    position = torch.full((width + 1,), read.numel(), dtype=torch.long)  # pixel -> its column in E; -1 -> the zero
    position[read] = torch.arange(read.numel())
    gathers = position[torch.where(sources >= 0, sources, width)]  # (S, q) columns of the zero-padded E

    samples = batch * (horizon - 1)
    split = int(varying.sum())
    # only the varying pixels are read sample by sample, and each distinct frame once
    codes, frame_of, counts = distinct_frames(future[..., read[:split]].reshape(samples, split))
    exact = codes.dtype == torch.uint8
    values = None if exact else as_intensities(codes, torch.float64)  # the codes alone where they are exact
    weights = counts.to(torch.float64)
    frame_sums = weighted_code_sums(codes, counts) / LEVELS if exact else weights @ values  # Σ_i c_i y_i (split,)
    constant = as_intensities(future[0, 0, read[split:]], torch.float64)  # v: a constant pixel is v 1
    now = states[:, :-1].reshape(samples, n).double()
    commands = inputs.reshape(samples, m).double()
    next_states = states[:, 1:].reshape(samples, n).double()
    # The constant columns' products follow from sums: Y_c = 1 v^T, so Y^T Y_c = (1^T Y)^T v^T,
    # Y_c^T Y_c = N v v^T, Z^T Y_c = (Z^T 1) v^T, Y_c^T T = v (1^T T).
    varying_gram = weighted_pixel_gram(values, codes if exact else None, counts)
    cross = frame_sums.unsqueeze(1) * constant.unsqueeze(0)
    gram = torch.cat([torch.cat([varying_gram, cross], 1),
                      torch.cat([cross.mT, samples * constant.unsqueeze(1) * constant.unsqueeze(0)], 1)])
    gram = torch.nn.functional.pad(gram, (0, 1, 0, 1))  # the zero column of filled pixels
    column_sums = torch.nn.functional.pad(torch.cat([frame_sums, samples * constant]), (0, 1))

    def pixel_products(rows: torch.Tensor) -> torch.Tensor:  # Y^T rows (split, k), to one rounding from codes
        return code_product(codes, rows) / LEVELS if exact else transposed_product(values, rows)

    per_frame = lambda rows: rows.new_zeros(codes.shape[0], rows.shape[1]).index_add_(0, frame_of, rows)  # noqa: E731
    moved = []  # (Z', T') of each copy
    for copy in copies:
        moved_targets = copy.states(next_states)
        moved.append((features(copy.states(now), copy.inputs(commands)),
                      moved_targets if targets is None else targets(moved_targets)))
    if features is linear_features and targets is None:
        # Z' = Z A^T and T' = T M^T + 1 c^T: every copy's Y^T Z', Y^T T' from the plain ones, one pass in all
        plain = pixel_products(per_frame(torch.cat([linear_features(now, commands), next_states], 1)))
        on_free, on_targets = plain[:, :n + m + 1], plain[:, n + m + 1:]
        products = [product for copy in copies for product in (
            on_free @ affine_features_map(copy).mT,
            on_targets @ copy.state_matrix.mT + on_free[:, -1:] * copy.state_offset.unsqueeze(0))]
    else:  # every copy's Y^T Z' and Y^T T' in one pass over the codes
        products = pixel_products(torch.cat([per_frame(part) for pair in moved for part in pair], 1))
        products = products.split([part.shape[1] for pair in moved for part in pair], 1)
    products = iter(products)
    total = None
    for (free, moved_targets), columns in zip(moved, gathers, strict=True):
        free_pixels = torch.nn.functional.pad(torch.cat([next(products).mT,
                                                         free.sum(0).unsqueeze(1) * constant], 1), (0, 1))
        pixel_targets = torch.nn.functional.pad(torch.cat([next(products),
                                                           constant.unsqueeze(1) * moved_targets.sum(0)]),
                                                (0, 0, 0, 1))
        if total is None:
            f, q = free.shape[1], kept_index.numel()
            t = moved_targets.shape[1]
            total = Statistics(free_gram=free.new_zeros(f, f), free_pixels=free.new_zeros(f, q),
                               free_targets=free.new_zeros(f, t), pixel_gram=free.new_zeros(q, q),
                               pixel_targets=free.new_zeros(q, t), targets_sq=0.0,
                               num_samples=len(copies) * samples, kept=kept, targets_gram=free.new_zeros(t, t),
                               free_sums=free.new_zeros(f), pixel_sums=free.new_zeros(q), target_sums=free.new_zeros(t),
                               exact_codes=exact)
        total.free_gram += free.mT @ free
        total.free_pixels += free_pixels[:, columns]
        total.free_targets += free.mT @ moved_targets
        # one flat gather (43 against 95 ms for gram[columns][:, columns] at 2,546 px, which copies twice)
        total.pixel_gram += gram.view(-1).take(columns.unsqueeze(1) * gram.shape[1] + columns.unsqueeze(0))
        total.pixel_targets += pixel_targets[columns]
        total.targets_gram += moved_targets.mT @ moved_targets
        total.free_sums += free.sum(0)
        total.pixel_sums += column_sums[columns]
        total.target_sums += moved_targets.sum(0)
        total.targets_sq += float(moved_targets.square().sum())
    return total


def square_root_rows(statistics: Statistics, max_tries: int = 8) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rows ``Z_r (s, f)``, ``T_r (s, t)``, ``Y_r (s, q)`` whose Grams and cross-products are the statistics', for
    ``s = f + t + q``: any solver that reads rows (ADMM, FISTA, cvxpy, with L1 and the ball) then fits the union
    of the copies on ``s`` rows instead of ``num_samples``, to the same objective at every point.

    ``R^T R = J`` for the joint Gram ``J`` of ``[Z, T, Y]``, ``R`` the Cholesky factor of ``J`` scaled to a unit
    diagonal. Where ``J`` is singular (pixels that always move together), that scaled matrix gets
    ``s · eps`` on its diagonal, then ten times more per failed try: a relative ridge of ``~1e-12`` at most.
    """
    if statistics.targets_gram is None:
        raise OptionError("statistics: targets_gram is needed for square-root rows (copy_statistics sets it)")
    joint = torch.cat([
        torch.cat([statistics.free_gram, statistics.free_targets, statistics.free_pixels], 1),
        torch.cat([statistics.free_targets.mT, statistics.targets_gram, statistics.pixel_targets.mT], 1),
        torch.cat([statistics.free_pixels.mT, statistics.pixel_targets, statistics.pixel_gram], 1)])
    joint = 0.5 * (joint + joint.mT)
    scale = joint.diagonal().clamp(min=0.0).sqrt()
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))  # an all-zero column stays all zero
    scaled = joint / scale.unsqueeze(1) / scale.unsqueeze(0)
    jitter = 0.0
    for _ in range(max_tries):
        factor, info = torch.linalg.cholesky_ex(scaled)
        if int(info) == 0:
            break
        step = scaled.shape[0] * torch.finfo(scaled.dtype).eps if jitter == 0.0 else 9.0 * jitter
        scaled.diagonal().add_(step)
        jitter += step
    else:
        raise OptionError(f"statistics: the joint Gram has no Cholesky factor even with a relative jitter of "
                          f"{jitter:.1e} (not positive semidefinite?)")
    rows = factor.mT * scale.unsqueeze(0)  # R (s, s): R^T R = J
    f, t = statistics.free_gram.shape[0], statistics.targets_gram.shape[0]
    return rows[:, :f], rows[:, f:f + t], rows[:, f + t:]


def solve_statistics(statistics: Statistics, ridge: float, free_ridge: torch.Tensor | None = None,
                     penalty: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The partial-ridge closed form ``min ||Z a + Y b - T||^2 + a^T R a + ridge ||b||^2`` from its statistics:
    the free coefficients ``(n, f)``, the pixel gains ``(n, q)`` and the objective. ``free_ridge``: the
    diagonal of ``R (f,)`` (default 0: ``Z`` free). ``penalty``: a PSD ``P (q, q)`` adding ``tr(b^T P b)`` (a
    marginalised disturbance's, :func:`~p2t_torch.robust.marginalised_statistics`).

    ``Z`` is projected out through ``D^{-1} (Z^T Z + R) D^{-1} = V Λ V^T`` (``D`` its column norms; ``U^T Y =
    Λ^{-1/2} V^T D^{-1} Z^T Y`` for the orthonormal ``U = Z D^{-1} V Λ^{-1/2}``, directions with ``Λ`` below
    ``f · eps · max Λ`` dropped, as a pseudo-inverse), then
    ``(Y^T Π Y + ridge I) b = Y^T Π T`` and ``a = (Z^T Z)^+ (Z^T T - Z^T Y b)``.

    Where ``Z`` holds a constant column (an offset, unpenalised) and the statistics carry their column sums,
    the constant is projected out first by centring (:func:`centred_statistics`; the pixel Gram exactly, with
    ``exact_codes``), as the fit on samples does (:func:`~p2t_torch.regression.partial_ridge_lstsq`), and its
    coefficient follows from the means.
    """
    constant = offset_column(statistics)
    if constant is not None and (free_ridge is None or float(free_ridge[constant]) == 0.0):
        others = [column for column in range(statistics.free_gram.shape[0]) if column != constant]
        centred = centred_statistics(statistics, constant)
        rest_ridge = None if free_ridge is None else free_ridge[others]
        rest, gains, _ = solve_statistics(centred, ridge, rest_ridge, penalty)
        offset = (statistics.target_sums - rest @ statistics.free_sums[others]
                  - gains @ statistics.pixel_sums) / statistics.num_samples
        free = torch.zeros(rest.shape[0], statistics.free_gram.shape[0], dtype=rest.dtype)
        free[:, others], free[:, constant] = rest, offset
        return free, gains, statistics_objective(statistics, free.mT, gains.mT, ridge, free_ridge, penalty)
    free_gram = statistics.free_gram
    if free_ridge is not None:
        free_ridge = free_ridge.to(free_gram)
        free_gram = free_gram + torch.diag(free_ridge)
    scale = free_gram.diagonal().sqrt().clamp(min=1e-300)  # columns of Z to unit norm first
    values, vectors = torch.linalg.eigh(free_gram / scale.unsqueeze(1) / scale.unsqueeze(0))
    cutoff = max(float(values.max()), 1e-300) * values.numel() * torch.finfo(values.dtype).eps
    keep = values > cutoff
    whiten = vectors[:, keep] / values[keep].sqrt() / scale.unsqueeze(1)  # D^{-1} V Λ^{-1/2} (f, r)
    pixels_on_basis = whiten.mT @ statistics.free_pixels  # U^T Y (r, q)
    targets_on_basis = whiten.mT @ statistics.free_targets  # U^T T (r, n)
    system = statistics.pixel_gram - pixels_on_basis.mT @ pixels_on_basis
    if penalty is not None:
        system = system + penalty
    rhs = statistics.pixel_targets - pixels_on_basis.mT @ targets_on_basis
    gains = psd_solve(system, rhs, ridge)  # b (q, n)
    free = whiten @ (whiten.mT @ (statistics.free_targets - statistics.free_pixels @ gains))  # a (f, n)
    value = statistics_objective(statistics, free, gains, ridge, free_ridge, penalty)
    return free.mT.contiguous(), gains.mT.contiguous(), value


def statistics_objective(statistics: Statistics, free: torch.Tensor, gains: torch.Tensor, ridge: float,
                         free_ridge: torch.Tensor | None = None, penalty: torch.Tensor | None = None) -> float:
    """The objective of :func:`solve_statistics` at ``a = free (f, n)``, ``b = gains (q, n)``, from the statistics."""
    linear = float((free * statistics.free_targets).sum() + (gains * statistics.pixel_targets).sum())
    quadratic = float((free * (statistics.free_gram @ free)).sum() + (gains * (statistics.pixel_gram @ gains)).sum()
                      + 2.0 * (free * (statistics.free_pixels @ gains)).sum())
    value = statistics.targets_sq - 2.0 * linear + quadratic + ridge * float(gains.square().sum())
    if penalty is not None:
        value += float((gains * (penalty @ gains)).sum())
    if free_ridge is not None:
        value += float((free_ridge.to(free).unsqueeze(1) * free.square()).sum())
    return value


def offset_column(statistics: Statistics) -> int | None:
    """The free column that is 1 in every sample (``Σ z_c^2 = Σ z_c = N``, so ``Σ (z_c - 1)^2 = 0``), where the
    statistics carry their column sums; else ``None``."""
    if statistics.free_sums is None or statistics.pixel_sums is None or statistics.target_sums is None:
        return None
    count = float(statistics.num_samples)
    ones = (statistics.free_gram.diagonal() == count) & (statistics.free_sums == count)
    found = ones.nonzero()
    return int(found[0]) if found.numel() else None


def centred_statistics(statistics: Statistics, constant: int) -> Statistics:
    """The statistics of the regression with the offset column ``constant`` projected out: every other column,
    the pixels and the targets centred on their means (``A^T B - (A^T 1)(B^T 1)^T / N``; the pixel Gram by
    :func:`~p2t_torch.pixels.centred_gram`, exactly in integers with ``exact_codes``)."""
    count = statistics.num_samples
    others = [column for column in range(statistics.free_gram.shape[0]) if column != constant]
    free_sums, pixel_sums, target_sums = statistics.free_sums[others], statistics.pixel_sums, statistics.target_sums
    centre = lambda product, left, right: product - torch.outer(left, right / count)  # noqa: E731
    targets_gram = None if statistics.targets_gram is None else centre(statistics.targets_gram, target_sums,
                                                                       target_sums)
    return Statistics(
        free_gram=centre(statistics.free_gram[others][:, others], free_sums, free_sums),
        free_pixels=centre(statistics.free_pixels[others], free_sums, pixel_sums),
        free_targets=centre(statistics.free_targets[others], free_sums, target_sums),
        pixel_gram=centred_gram(statistics.pixel_gram, pixel_sums, count, exact=statistics.exact_codes),
        pixel_targets=centre(statistics.pixel_targets, pixel_sums, target_sums),
        targets_sq=statistics.targets_sq - float(target_sums.square().sum()) / count, num_samples=count,
        kept=statistics.kept, targets_gram=targets_gram, free_sums=torch.zeros_like(free_sums),
        pixel_sums=torch.zeros_like(pixel_sums), target_sums=torch.zeros_like(target_sums))


__all__ = ["Copy", "Statistics", "centred_statistics", "copy_statistics", "distinct_frames", "linear_features",
           "offset_column", "solve_statistics", "square_root_rows", "statistics_objective", "union_varying_pixels",
           "weighted_pixel_gram"]
