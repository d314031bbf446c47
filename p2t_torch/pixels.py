"""8-bit pixels: ``uint8`` observations are the intensities ``code / 255``, as torchvision reads them.

Cameras and renderers deliver ``uint8`` frames; passing them as they are costs a quarter of the memory
of float32 and lets the fit form the pixel Gram exactly in integer arithmetic (:func:`pixel_gram`), by
int8 or exact float32 products where this CPU runs them faster than float64 (:mod:`p2t_torch.gram_path`).
Every entry point that takes images (``fit``, ``forward``, ``rollout``, the policy's ``step``) reads a
``uint8`` tensor as ``code / 255`` and any floating tensor as the intensities themselves.
"""

from __future__ import annotations

import math

import torch

from p2t_torch.errors import DtypeError, OptionError, ShapeError
from p2t_torch.gram_path import GramPath, resolve_gram_path
from p2t_torch.linalg import gram, integer_gram
from p2t_torch.validation import check_finite

LEVELS = 255  # a uint8 code c is the intensity c / LEVELS
CODES_AS_FLOATS_ABOVE = 15.0  # integer-valued floats whose maximum passes 4 bits read as 8-bit frames
EXACT_ROUNDING_SIZE = 100_000  # K^2 u 255^2 < 0.1 below this: the rounded float64 Gram is exact


def check_pixels(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """Accept floating-point intensities or ``uint8`` codes; refuse other integer and boolean dtypes."""
    if not (tensor.is_floating_point() or tensor.dtype == torch.uint8):
        raise DtypeError(f"{name}: expected floating-point intensities or uint8 codes (read as code / 255), "
                         f"found dtype {tensor.dtype}")
    return tensor


def check_intensities(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """Refuse NaN/Inf, and 8-bit codes passed as floats (every value an integer in ``0..255``, the
    largest above :data:`CODES_AS_FLOATS_ABOVE`).

    Floating inputs are intensities or any real-valued features (a linear camera, an encoder's output),
    so values outside ``[0, 1]`` are allowed; what is refused is the one common mistake that would
    give a fit an ``L`` scaled by 1/255 and saturate a policy's torques: a camera's 0..255 frames cast to
    float. ``fit``, ``rollout``, ``forward`` and the policy's ``step`` all refuse it, so a fit and its
    policy never read the same frames differently. Small integer features (counts, levels up to 15)
    stay legitimate regressors.

    Raises:
        NonFiniteError: NaN or Inf anywhere.
        OptionError: 8-bit codes as floats.
    """
    low, high = (float(v) for v in torch.aminmax(tensor.detach()))
    if not (math.isfinite(low) and math.isfinite(high)):
        check_finite(tensor, name)  # raises, naming the first bad index
    if CODES_AS_FLOATS_ABOVE < high <= LEVELS and low >= 0.0 and bool((tensor == tensor.round()).all()):
        raise OptionError(f"{name}: looks like 8-bit frames (integers 0..{high:.0f}) passed as floats; pass them "
                          f"as uint8 (read as code / 255), or divide them by 255")
    return tensor


def check_pixel_values(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """:func:`check_pixels` (the dtype), then :func:`check_intensities` on floating tensors."""
    check_pixels(tensor, name)
    return check_intensities(tensor, name) if tensor.is_floating_point() else tensor


def as_intensities(pixels: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``pixels`` as intensities of ``dtype``: ``code / 255`` for ``uint8``, a plain cast otherwise."""
    if pixels.dtype == torch.uint8:
        return pixels.to(dtype).div_(LEVELS)
    return pixels.to(dtype)


def pixel_gram(pixels: torch.Tensor, codes: torch.Tensor | None = None, *, outer: bool = False) -> torch.Tensor:
    """``Y^T Y (q, q)``, or ``Y Y^T (N, N)`` with ``outer``, of ``pixels = Y (N, q)``.

    When ``codes (N, q)`` uint8 are given (with ``Y = codes / 255``) the product is the exact integer
    ``Q^T Q`` divided by ``255^2`` once, on the path this CPU runs faster (:mod:`p2t_torch.gram_path`):
    int8 or float32 products (:func:`~p2t_torch.linalg.integer_gram`), or the float64 Gram of ``Y`` itself, scaled
    by ``255^2`` and rounded to the integers it approximates. The rounding is exact while the inner
    dimension ``K`` (``N``, or ``q`` with ``outer``) is at most :data:`EXACT_ROUNDING_SIZE`: the float64
    error is below ``K^2 u`` in intensity units (``u = 2^-53``), under ``0.1 / 255^2``; beyond it the
    integer products run on float64 codes in row blocks. Either way a uint8 fit costs what the float32
    fit of the same frames costs, or less.
    """
    if codes is None:
        return gram(pixels.mT if outer else pixels)
    if codes.shape != pixels.shape:
        raise ShapeError(f"codes: expected the pixels' shape {tuple(pixels.shape)}, found {tuple(codes.shape)}")
    path = resolve_gram_path("auto", codes.device)
    inner = codes.shape[1] if outer else codes.shape[0]
    if path.name == "float64" and inner <= EXACT_ROUNDING_SIZE and pixels.dtype == torch.float64:
        return gram(pixels.mT if outer else pixels).mul_(LEVELS * LEVELS).round_().div_(LEVELS * LEVELS)
    return integer_gram(codes.mT if outer else codes, path=path.name).to(pixels.dtype).div_(LEVELS * LEVELS)


def code_column_sums(codes: torch.Tensor, rows_per_block: int = 256) -> torch.Tensor:
    """``Q^T 1 (q,)`` int64 of ``uint8 codes Q (N, q)``, exactly: int32 sums over blocks of 256 rows (torch's
    reduction over the rows of a tall matrix ran 30x slower: 270 against 9 ms at 22,400 x 2,286 on 2 cores)."""
    total = torch.zeros(codes.shape[-1], dtype=torch.int64, device=codes.device)
    for start in range(0, codes.shape[0], rows_per_block):
        total += codes[start:start + rows_per_block].sum(0, dtype=torch.int32)
    return total


def code_gram(codes: torch.Tensor, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """:func:`pixel_gram` of ``uint8 codes (N, q)`` read as ``code / 255``, forming those intensities only on the
    float64 path (the integer paths read the codes alone)."""
    path = resolve_gram_path("auto", codes.device)
    if path.name == "float64":
        return pixel_gram(as_intensities(codes, dtype), codes)
    return integer_gram(codes, path=path.name).to(dtype).div_(LEVELS * LEVELS)


def centred_gram(gram: torch.Tensor, sums: torch.Tensor, num_samples: int, *, exact: bool) -> torch.Tensor:
    """``Y^T Y - s s^T / N (q, q)``, the Gram of the pixels centred on their means, from ``gram = Y^T Y (q, q)``
    and ``sums = s = Y^T 1 (q,)`` over ``N = num_samples`` frames.

    ``exact``: the frames are ``uint8`` codes (``Y = Q / 255``), so ``Q^T Q = 255² Y^T Y`` and ``Q^T 1 = 255 s``
    are integers (read back by rounding) and ``N Q^T Q - (Q^T 1)(Q^T 1)^T`` is formed exactly in int64: one
    rounding in all. Centring by subtraction in floating point would lose the digits the frames share (a pixel lit
    in most frames), which a ridge solve then amplifies. Falls back to float64 where the integers would overflow.
    """
    if exact:
        codes_gram = gram.mul(LEVELS * LEVELS).round_()
        codes_sums = (sums * LEVELS).round()
        largest = lambda tensor: float(tensor.abs().amax()) if tensor.numel() else 0.0  # noqa: E731
        # a Gram's largest entry sits on its diagonal
        bound = max(largest(codes_gram.diagonal()) * num_samples, largest(codes_sums) ** 2)
        if bound < 2.0**53 and gram.dtype == torch.float64:  # integers below 2^53: exact in float64 too
            return torch.addr(codes_gram, codes_sums, codes_sums, beta=num_samples, alpha=-1).div_(
                num_samples * LEVELS * LEVELS)
        if bound < 2.0**62:
            codes_sums = codes_sums.to(torch.int64)
            scaled = codes_gram.to(torch.int64) * num_samples - torch.outer(codes_sums, codes_sums)
            return scaled.to(gram.dtype).div_(num_samples * LEVELS * LEVELS)
    return gram - torch.outer(sums, sums / num_samples)


def gram_path_of(codes: torch.Tensor | None) -> GramPath:
    """The path :func:`pixel_gram` takes: from ``codes`` on this CPU, or float64 for floating frames."""
    if codes is None:
        return GramPath("float64", "floating-point frames: float64 product of the intensities")
    return resolve_gram_path("auto", codes.device)


def varying_pixels(images: torch.Tensor, chunk_bytes: int = 1 << 20) -> torch.Tensor | None:
    """Mask ``(p,)`` of the pixels of ``images (B, T, p)`` that change anywhere; ``None`` if any is NaN/Inf.

    One pass over the data: per pixel, ``spread = max |y - y_ref|`` against the first frame, in blocks
    of about ``chunk_bytes`` (whole trajectories when they are small, else runs of frames) so that the
    difference stays in cache: about 1.5x faster than a max pass and a min pass. ``x - y = 0`` exactly
    iff ``x = y`` in IEEE arithmetic, and NaN/Inf carry into ``spread``, so finiteness costs nothing.
    Only when ``spread`` is not finite (a NaN/Inf, or a difference that overflows) are the exact max
    and min taken. On ``uint8`` codes the difference wraps modulo 256, which is still 0 iff ``x = y``.
    """
    batch, horizon, width = images.shape
    reference = images[0, 0]
    frame_bytes = max(width * images.element_size(), 1)
    group = max(1, chunk_bytes // (horizon * frame_bytes))
    frames = horizon if group > 1 else max(1, chunk_bytes // frame_bytes)
    spread = images.new_zeros(width)
    for start in range(0, batch, group):
        for first in range(0, horizon, frames):
            block = images[start:start + group, first:first + frames]
            spread = torch.maximum(spread, (block - reference).abs_().flatten(0, 1).amax(dim=0))
    if bool(torch.isfinite(spread).all()):
        return spread > 0
    highest = images.amax(dim=1).amax(dim=0)
    lowest = images.amin(dim=1).amin(dim=0)
    if not (bool(torch.isfinite(highest).all()) and bool(torch.isfinite(lowest).all())):
        return None
    return highest != lowest


def stack_frames(observations: torch.Tensor, frames: int) -> torch.Tensor:
    """The last ``frames`` images at every step: ``(B, T, p) -> (B, T, frames * p)``, the oldest first.

    Step ``k`` holds ``[y_{k-C+1}, ..., y_k]``; before ``C`` images exist the first is repeated, as the policy
    does when it starts (:class:`~p2t_torch.OutputFeedbackPolicy` of an observer with ``frames > 1``).
    """
    if not isinstance(frames, int) or isinstance(frames, bool) or frames < 1:
        raise OptionError(f"frames: expected an int >= 1, found {frames!r}")
    if observations.ndim != 3:
        raise ShapeError(f"observations: expected shape (B, T, p), found {tuple(observations.shape)}")
    if frames == 1:
        return observations
    horizon = observations.shape[1]
    steps = (torch.arange(horizon).unsqueeze(1) + torch.arange(frames) - (frames - 1)).clamp(min=0)  # (T, C)
    return observations[:, steps.to(observations.device)].flatten(2)
