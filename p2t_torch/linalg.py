"""Small dense linear-algebra helpers on ``torch.linalg``: norms, projections, Lyapunov, PSD solves."""

from __future__ import annotations

import math

import torch

from p2t_torch.errors import DtypeError, OptionError, ShapeError
from p2t_torch.gram_path import resolve_gram_path


def transposed_product(matrix: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``matrix^T rhs`` (``(q, k)``, a transposed view) for ``matrix (N, q)`` and ``rhs (N, k)``, formed as
    ``(rhs^T matrix)^T``: the same sums, but a product whose large left operand is transposed runs far below the
    memory bandwidth when ``rhs`` has few columns (measured with MKL on 2 AVX2 cores, float64: 334 ms against
    34 ms at 3,000 x 20,000 x 4, 24 ms against 3.3 ms at 3,000 x 2,000 x 4; equal at ``k = N``)."""
    return (rhs.mT @ matrix).mT


def columns_product(matrix: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``matrix @ rhs`` for a large ``matrix (M, K)`` and a few columns ``rhs (K, k)``, with ``rhs`` laid out
    column by column first: MKL multiplies a row-major ``rhs`` of 2-9 columns 2-4x below the memory bandwidth
    (measured on 2 AVX2 cores at 6,387 x 1,780: float32 8.8 against 1.9 ms for 4 columns, float64 8.1 against
    4.1 ms; equal from 16-48 columns). The copy is ``K k`` entries."""
    return matrix @ rhs.mT.contiguous().mT


def code_product(codes: torch.Tensor, values: torch.Tensor, block_bytes: int = 64 << 20) -> torch.Tensor:
    """``codes^T values (q, k)`` for ``uint8 codes (N, q)`` and float64 ``values (N, k)``, rounded once per term
    of a fixed-point split instead of once per sample: independent of the samples' order and of the BLAS kernel.

    Each column of ``values`` is split into ``L`` integer limbs, ``v = Σ_l s_l z_l + r`` with ``s_l`` powers of two,
    ``|z_l| < 2^b`` and ``|r| <= 2^-(L b + 1) max |v|`` (``b = 52 - 8 - ceil(log2(N + 1))``, so every partial sum of
    ``codes^T z_l`` is an integer below ``2^53``: exact in float64, in any order); ``L b >= 52``. A float64
    dot product over ``N`` samples instead errs by up to ``N u`` of its terms, and a ridge solve amplifies that
    (measured: fits on one data set in two sample orders 1.6e-8 apart in ``L``, 4e-10 with this product).
    """
    if codes.dtype != torch.uint8 or codes.dim() != 2:
        raise DtypeError(f"codes: expected a 2-d uint8 tensor, found {codes.dtype} of shape {tuple(codes.shape)}")
    if values.dim() != 2 or values.shape[0] != codes.shape[0]:
        raise ShapeError(f"values: expected ({codes.shape[0]}, k), found {tuple(values.shape)}")
    samples, width = codes.shape
    values = values.to(torch.float64)
    bits = 44 - math.ceil(math.log2(samples + 1))
    if bits < 8:
        raise OptionError(f"codes: {samples} samples is too many for an exact product in float64")
    largest = values.abs().amax(0) if samples else values.new_zeros(values.shape[1])
    scale = torch.exp2(torch.ceil(torch.log2(torch.where(largest > 0, largest, torch.ones_like(largest)))) - bits)
    limbs, scales, rest = [], [], values
    for _ in range(math.ceil(52 / bits)):
        limb = torch.round(rest / scale)
        limbs.append(limb)
        scales.append(scale)
        rest = rest - limb * scale  # exact: limb * scale is within half a step of rest
        scale = scale * 2.0 ** -bits
    stacked = torch.cat(limbs, 1)  # (N, L k) integers below 2^b
    total = values.new_zeros(width, stacked.shape[1])
    rows = max(1, block_bytes // max(1, 8 * width))
    for start in range(0, samples, rows):
        block = codes[start:start + rows].to(torch.float64)
        total += transposed_product(block, stacked[start:start + rows])
    parts = total.view(width, len(limbs), values.shape[1])
    return (parts * torch.stack(scales).unsqueeze(0)).sum(1)


def spectral_norm(matrix: torch.Tensor) -> torch.Tensor:
    """Largest singular value ``||M||_2`` of ``matrix``, shape ``(..., n, n)`` → ``(...)``."""
    return torch.linalg.matrix_norm(matrix, ord=2)


def spectral_radius(matrix: torch.Tensor) -> torch.Tensor:
    """Largest eigenvalue magnitude ``rho(M) = max |eig(M)|``, shape ``(..., n, n)`` → ``(...)``."""
    return torch.linalg.eigvals(matrix).abs().amax(dim=-1)


def project_spectral_ball(matrix: torch.Tensor, radius: float) -> torch.Tensor:
    """Frobenius-nearest matrix with ``||M||_2 <= radius``: clip singular values at ``radius``.

    Args:
        matrix: shape ``(..., n, k)``.
        radius: ``r >= 0``.
    """
    u, s, vh = torch.linalg.svd(matrix, full_matrices=False)
    return (u * s.clamp(max=radius).unsqueeze(-2)) @ vh


def gram(matrix: torch.Tensor, blocks: int = 4, min_size: int = 512) -> torch.Tensor:
    """``M^T M`` for ``M (N, q)``, shape ``(q, q)``, exactly symmetric by construction.

    For ``q >= min_size`` only the block rows of the upper triangle are multiplied (``blocks`` of them,
    ``(blocks + 1) / (2 blocks)`` of the full product's flops) and mirrored: measured 20-25% faster
    than one ``M^T @ M`` at ``3000 x 686`` on two cores (torch has no ``syrk``). A BLAS product
    ``X^T X`` is not bit-symmetric on every kernel, so each diagonal block is symmetrised as
    ``(D + D^T) / 2`` (IEEE addition commutes: the result equals its transpose exactly) and every
    off-diagonal block is copied to its mirror.
    """
    size = matrix.shape[-1]
    if size < min_size or blocks < 2:
        return _symmetrised(_product(matrix.mT, matrix))
    edges = [round(i * size / blocks) for i in range(blocks + 1)]
    result = matrix.new_empty(size, size)
    for start, stop in zip(edges[:-1], edges[1:], strict=True):
        row = _product(matrix[:, start:stop].mT, matrix[:, start:])
        width = stop - start
        result[start:stop, start:stop] = _symmetrised(row[:, :width])
        result[start:stop, stop:] = row[:, width:]
        result[stop:, start:stop] = row[:, width:].mT
    return result


def _product(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """The BLAS product behind :func:`gram` (a seam: tests stand in a kernel that is not bit-symmetric)."""
    return left @ right


def _symmetrised(square: torch.Tensor) -> torch.Tensor:
    """``(S + S^T) / 2``: exactly symmetric, whatever rounding made ``S``."""
    return 0.5 * (square + square.mT)


def integer_gram(codes: torch.Tensor, rows_per_block: int = 1 << 16, path: str = "auto") -> torch.Tensor:
    """Exact ``Q^T Q`` of ``uint8`` codes ``Q (N, q)``, as float64 ``(q, q)``, on the faster path of this CPU.

    Three paths give the same exact integers (:mod:`p2t_torch.gram_path` chooses; ``path`` forces one):

    - ``"int8"``: with ``S = Q - 128`` (int8: the same bytes with the top bit flipped),
      ``Q^T Q = S^T S + 128 (s 1^T + 1 s^T) + 128^2 N`` where ``s`` holds the column sums of ``S``;
      ``S^T S`` is one int8 product with int32 accumulation, exact while a block has at most
      ``2^31 / 128^2`` rows (``rows_per_block``); blocks are summed in float64.
    - ``"float32"``: the codes centred on integer column offsets, float32 products of row blocks whose
      every partial sum is an integer of magnitude at most ``2^24`` (:func:`_integer_gram_float32`):
      exact whatever the BLAS kernel's order, at float32's speed (twice float64's per SIMD lane).
    - ``"float64"``: the codes as float64 through :func:`gram`, a bounded block of rows at a time: every
      product and partial sum is an integer below ``2^53``, so it is exact whatever the BLAS kernel.

    Args:
        codes: shape ``(N, q)``, ``uint8``.
        rows_per_block: rows per int8 product, ``1 .. 131071``.
        path: ``"auto"`` (``P2T_INTEGER_GRAM``, else calibrated once per process), ``"int8"``, ``"float32"``,
            ``"float64"``.
    """
    if codes.dtype != torch.uint8 or codes.ndim != 2:
        raise DtypeError(f"codes: expected a uint8 matrix, found {codes.dtype} of shape {tuple(codes.shape)}")
    if not 0 < rows_per_block <= (1 << 31) // (128 * 128) - 1:
        raise OptionError(f"rows_per_block: expected 1..{(1 << 31) // (128 * 128) - 1}, found {rows_per_block}")
    chosen = resolve_gram_path(path, codes.device)
    if chosen.name == "int8" and codes.numel() > 0:
        try:
            return _integer_gram_int8(codes, rows_per_block)
        except (RuntimeError, NotImplementedError):  # a build without a CPU int8 kernel: the exact float64 route
            pass
    if chosen.name == "float32":
        return _integer_gram_float32(codes)
    return _integer_gram_float64(codes)


def _integer_gram_float64(codes: torch.Tensor, block_bytes: int = 64 << 20) -> torch.Tensor:
    """:func:`integer_gram` by float64 products of row blocks (at most ``block_bytes`` of float64 at a time)."""
    num_rows, size = codes.shape
    rows = max(256, block_bytes // max(8 * size, 1))
    result = None
    for start in range(0, num_rows, rows):
        block = gram(codes[start:start + rows].to(torch.float64))
        result = block if result is None else result.add_(block)
    return result if result is not None else codes.new_zeros(size, size, dtype=torch.float64)


FLOAT32_EXACT = 1 << 24  # every integer of magnitude up to 2^24 is a float32
FLOAT32_WINDOW_ROWS = 1 << 16  # rows whose codes (at most 255 each) sum below 2^24 in any order


def _integer_gram_float32(codes: torch.Tensor, block_bytes: int = 64 << 20, blocks: int = 4) -> torch.Tensor:
    """:func:`integer_gram` by float32 products of centred codes, exact by a bound on every partial sum.

    With integer offsets ``c`` (the rounded column means of the first window of rows), ``S = Q - 1 c^T`` and
    ``σ = S^T 1``, ``Q^T Q = S^T S + σ c^T + c σ^T + N c c^T``. ``S^T S`` is summed in float64 over row blocks
    (:func:`_bounded_row_blocks`) whose every float32 product and partial sum is an exact integer; as in
    :func:`gram`, only the upper ``blocks`` block rows are multiplied, and mirrored once at the end (exact
    integers: the result is symmetric whatever the kernel). Windows of at most ``block_bytes`` of float32
    rows bound the memory.
    """
    num_rows, size = codes.shape
    if num_rows == 0:
        return codes.new_zeros(size, size, dtype=torch.float64)
    window = min(FLOAT32_WINDOW_ROWS, max(256, block_bytes // max(4 * size, 1)))
    parts = blocks if size >= 512 and blocks >= 2 else 1
    edges = [round(i * size / parts) for i in range(parts + 1)]
    upper = codes.new_zeros(size, size, dtype=torch.float64)
    offsets, shifted_sums = None, None
    for start in range(0, num_rows, window):
        values = codes[start:start + window].to(torch.float32)
        if offsets is None:  # sums of at most 2^16 codes: exact in float32
            offsets = values.sum(dim=0).div_(values.shape[0]).round_()
        shifted = values.sub_(offsets)  # integers in -255..255
        sums = shifted.sum(dim=0).to(torch.float64)  # every partial sum within 255 * 2^16 < 2^24: exact
        shifted_sums = sums if shifted_sums is None else shifted_sums.add_(sums)
        for block in _bounded_row_blocks(shifted):
            for low, high in zip(edges[:-1], edges[1:], strict=True):
                upper[low:high, low:].add_(block[:, low:high].mT @ block[:, low:])
    result = torch.triu(upper).add_(torch.triu(upper, diagonal=1).mT)
    c = offsets.to(torch.float64)
    return result.addr_(shifted_sums, c).addr_(c, shifted_sums).addr_(c, c, alpha=float(num_rows))


def _bounded_row_blocks(shifted: torch.Tensor) -> list[torch.Tensor]:
    """Row blocks of float32 integers ``shifted = S (k, q)`` whose column sums of squares ``n_j`` stay below
    :data:`FLOAT32_EXACT` (split evenly, then again where a part still reaches it).

    In such a block any partial sum a BLAS kernel forms for an entry of ``S_b^T S_b`` is a sum over some of its
    rows, bounded by Cauchy-Schwarz: ``|Σ_{k∈T} s_ki s_kj| <= sqrt(n_i n_j) < 2^24``, so every product and
    partial sum is an integer float32 holds exactly, in any order, with or without fused multiply-adds. The
    ``n_j`` are themselves float32 sums of exact squares: whatever the order, a float32 sum of non-negative
    integers is below ``2^24`` only when the exact sum is (rounding never takes a partial sum from at or above
    ``2^24`` to below it), so the test is exact."""
    done, pending = [], [shifted]
    while pending:
        block = pending.pop()
        largest = float(block.square().sum(dim=0).max())
        if largest < FLOAT32_EXACT or block.shape[0] == 1:  # one row: at most 255^2, always exact
            done.append(block)
            continue
        parts = min(block.shape[0], max(2, math.ceil(1.1 * largest / FLOAT32_EXACT)))
        pending.extend(reversed(torch.tensor_split(block, parts, dim=0)))
    return done


def _integer_gram_int8(codes: torch.Tensor, rows_per_block: int) -> torch.Tensor:
    """:func:`integer_gram` through int8 products, ``rows_per_block`` rows at a time."""
    num_rows = codes.shape[0]
    result, sums = None, None
    for start in range(0, num_rows, rows_per_block):
        signed = (codes[start:start + rows_per_block] ^ 128).view(torch.int8)  # Q - 128
        block = torch._int_mm(signed.mT, signed).to(torch.float64)
        ones = signed.new_ones(1, signed.shape[0])  # column sums as a product: 15x faster than sum(dim=0)
        block_sums = torch._int_mm(ones, signed).to(torch.float64)
        result = block if result is None else result.add_(block)
        sums = block_sums if sums is None else sums.add_(block_sums)
    result.add_(sums, alpha=128.0).add_(sums.mT, alpha=128.0)
    return result.add_(128.0 * 128.0 * num_rows)


def spd_power(matrix: torch.Tensor, power: float, name: str = "weight") -> torch.Tensor:
    """``P^power`` of a symmetric positive-definite ``P``, shape ``(n, n)``, by its eigendecomposition.

    Raises:
        OptionError: naming ``name``, when ``P`` is not positive definite.
    """
    eigenvalues, vectors = torch.linalg.eigh(matrix)
    if bool((eigenvalues <= 0).any()):
        raise OptionError(f"{name}: expected a positive-definite matrix, smallest eigenvalue "
                          f"{float(eigenvalues.min()):.3g}")
    return (vectors * eigenvalues.pow(power)) @ vectors.mT


def project_weighted_ball(matrix: torch.Tensor, radius: float, weight: torch.Tensor | None = None,
                          offset: torch.Tensor | None = None) -> torch.Tensor:
    """``offset + P^{-1/2} clip(P^{1/2} (matrix - offset) P^{-1/2}) P^{1/2}``: the nearest point (in the
    weighted metric) with ``||P^{1/2} (X - offset) P^{-1/2}||_2 <= radius``; ``P = weight`` (default ``I``),
    ``offset`` default 0 (the linear observer's ``B K``: it constrains ``A - B K``)."""
    shifted = matrix if offset is None else matrix - offset
    if weight is None:
        projected = project_spectral_ball(shifted, radius)
    else:
        sqrt_w, inv_sqrt_w = spd_power(weight, 0.5), spd_power(weight, -0.5)
        projected = inv_sqrt_w @ project_spectral_ball(sqrt_w @ shifted @ inv_sqrt_w, radius) @ sqrt_w
    return projected if offset is None else projected + offset


def weighted_spectral_norm(matrix: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``||P^{1/2} M P^{-1/2}||_2`` for ``M (n, n)`` and positive-definite ``P (n, n)``."""
    return spectral_norm(spd_power(weight, 0.5) @ matrix @ spd_power(weight, -0.5))


def solve_discrete_lyapunov(matrix: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve ``M^T P M - P + Q = 0`` for ``P`` (so ``P`` certifies ``x -> M x`` when ``Q > 0``).

    Solved exactly by vectorisation, ``(I - M^T (x) M^T) vec(P) = vec(Q)``: meant for small ``n``.

    Args:
        matrix: ``M``, shape ``(n, n)``.
        rhs: ``Q``, symmetric, shape ``(n, n)``.
    """
    n = matrix.shape[-1]
    eye = torch.eye(n * n, dtype=matrix.dtype, device=matrix.device)
    # Row-major vec: vec(M^T P M) = (M^T (x) M^T) vec(P).
    system = eye - torch.kron(matrix.mT, matrix.mT)
    solution = torch.linalg.solve(system, rhs.reshape(n * n)).reshape(n, n)
    return 0.5 * (solution + solution.mT)


def psd_solve(gram: torch.Tensor, rhs: torch.Tensor, ridge: float | torch.Tensor = 0.0) -> torch.Tensor:
    """Minimum-norm solution of ``(G + ridge I) X = R`` for symmetric PSD ``G (k, k)``, ``R (k, c)``.

    ``ridge`` may be one weight per row ``(k,)`` (``G + diag(ridge)``). Cholesky when the ridge makes
    the system definite; otherwise an eigendecomposition whose eigenvalues below ``k * eps * max eig``
    are treated as zero (the pseudo-inverse).
    """
    k = gram.shape[-1]
    if k == 0:
        return rhs.clone()
    if isinstance(ridge, torch.Tensor):
        system = gram + torch.diag(ridge.to(gram))
        definite = bool((ridge > 0).all())
    else:
        system = gram.clone()
        system.diagonal().add_(ridge)
        definite = ridge > 0
    if definite:
        factor, info = torch.linalg.cholesky_ex(system)
        if int(info) == 0:
            return torch.cholesky_solve(rhs, factor)
    eigenvalues, vectors = torch.linalg.eigh(system)
    cutoff = max(float(eigenvalues.abs().max()), 1e-300) * k * torch.finfo(gram.dtype).eps
    inverse = torch.where(eigenvalues > cutoff, 1.0 / eigenvalues, torch.zeros_like(eigenvalues))
    return vectors @ (inverse.unsqueeze(-1) * (vectors.mT @ rhs))


def orthonormal_range(matrix: torch.Tensor) -> torch.Tensor:
    """Orthonormal basis ``U (N, r)`` of the column space of ``matrix (N, f)``, rank-revealing by SVD."""
    if matrix.shape[-1] == 0:
        return matrix
    u, s, _ = torch.linalg.svd(matrix, full_matrices=False)
    cutoff = float(s.max()) * max(matrix.shape) * torch.finfo(matrix.dtype).eps
    return u[:, s > cutoff]
