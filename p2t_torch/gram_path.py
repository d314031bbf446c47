"""Which path forms the exact Gram of ``uint8`` codes on this CPU: int8 products or float64.

Both paths give the *same, exact* integer Gram (so a fit's result never depends on which ran); they
differ only in speed, and that depends on the CPU: with int8 matrix units (AVX-512 VNNI, AMX) one
int8 product was ~5x faster than the float64 one (3,000 x 2,000 codes: 23 vs 119 ms), while on an
AVX2-only AMD EPYC ``torch._int_mm`` fell back to a kernel ~50x *slower* (10.6 vs 0.21 s). No CPU flag
that torch exposes says which kernel ``torch._int_mm`` will get, so the choice is measured: the first
use checks that int8 products are exact here (:func:`int8_fault`: some kernels saturate) and times
both products on a ``1024 x 384`` block of codes, once per process, and picks int8 only when it is
exact and clearly faster (under 0.8x the float64 time).

Forcing a path: ``P2T_INTEGER_GRAM=int8|float64|auto`` in the environment, or ``path=`` of
:func:`~p2t_torch.linalg.integer_gram`. A fit's :class:`~p2t_torch.observers.fit_report.FitReport` names the
path that ran and why (``gram_path``, ``gram_path_reason``).
"""

from __future__ import annotations

import functools
import os
import time
from dataclasses import dataclass
from typing import Literal

import torch

from p2t_torch.errors import OptionError

ENV_VAR = "P2T_INTEGER_GRAM"
PATHS = ("auto", "int8", "float64")
GramPathName = Literal["auto", "int8", "float64"]
CALIBRATION_SHAPE = (1024, 384)  # rows x columns of the timed block of codes
INT8_MARGIN = 0.8  # int8 is chosen when its time is below this fraction of float64's


@dataclass(frozen=True)
class GramPath:
    """The path that forms integer Grams, and why.

    Attributes:
        name: ``"int8"`` (``torch._int_mm`` with int32 accumulation) or ``"float64"`` (BLAS on the codes
            as float64, exact while every sum stays below ``2^53``); ``"none"`` in a fit report whose
            solver formed no Gram.
        reason: how it was chosen: forced, calibrated (with both times), or unavailable.
    """

    name: Literal["int8", "float64", "none"]
    reason: str


def requested_path(path: str = "auto") -> str:
    """``path``, or with ``"auto"`` the environment's ``P2T_INTEGER_GRAM`` (default ``"auto"``)."""
    if path not in PATHS:
        raise OptionError(f"path: expected one of {list(PATHS)}, found {path!r}")
    if path != "auto":
        return path
    value = os.environ.get(ENV_VAR, "auto").strip().lower() or "auto"
    if value not in PATHS:
        raise OptionError(f"{ENV_VAR}: expected one of {list(PATHS)}, found {value!r}")
    return value


def resolve_gram_path(path: str = "auto", device: torch.device | str = "cpu") -> GramPath:
    """The path :func:`~p2t_torch.linalg.integer_gram` takes for codes on ``device``.

    Args:
        path: ``"auto"`` (the environment's choice, else the calibration), ``"int8"`` or ``"float64"``.
        device: where the codes live; int8 products are used on the CPU only.
    """
    chosen = requested_path(path)
    source = "path='{0}'" if path != "auto" else f"{ENV_VAR}={{0}}"
    if chosen == "float64":
        return GramPath("float64", "forced by " + source.format(chosen))
    device = torch.device(device)
    if device.type != "cpu":
        return GramPath("float64", f"codes on {device.type}: int8 products are used on the CPU only")
    if getattr(torch, "_int_mm", None) is None:
        return GramPath("float64", "this torch build has no torch._int_mm")
    inexact = int8_fault()
    if inexact is not None:
        return GramPath("float64", inexact + ("" if chosen == "auto" else f" (so {source.format(chosen)} is refused)"))
    if chosen == "int8":
        return GramPath("int8", "forced by " + source.format(chosen))
    return calibrated_path(torch.get_num_threads())


@functools.cache
def int8_fault() -> str | None:
    """Why int8 products cannot give exact Grams here (``torch._int_mm`` fails or is wrong), else ``None``.

    Checked once per process on codes that span the whole range (extremes included): some int8 kernels
    without VNNI sum pairs of ``u8 x s8`` products in saturating int16 (seen with oneDNN capped to AVX2:
    wrong Grams), so a fast kernel is not enough, it must be exact.
    """
    codes = torch.randint(0, 256, CALIBRATION_SHAPE, dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    codes[: CALIBRATION_SHAPE[0] // 2, : CALIBRATION_SHAPE[1] // 2] = 255
    codes[CALIBRATION_SHAPE[0] // 2:, CALIBRATION_SHAPE[1] // 2:] = 0
    signed = (codes ^ 128).view(torch.int8)
    try:
        product = torch._int_mm(signed.mT, signed)
    except (RuntimeError, NotImplementedError) as error:
        return f"torch._int_mm failed on this CPU: {str(error).splitlines()[0][:80]}"
    expected = signed.to(torch.float64).mT @ signed.to(torch.float64)  # exact: integers below 2^53
    if not torch.equal(product.to(torch.float64), expected):
        wrong = int((product.to(torch.float64) != expected).sum())
        return f"torch._int_mm is inexact on this CPU ({wrong} wrong entries of a {CALIBRATION_SHAPE[1]}^2 check)"
    return None


@functools.cache
def calibrated_path(threads: int) -> GramPath:
    """Time one int8 and one float64 Gram of the same codes (best of 5 each, in turns) and keep the faster.

    Cached per process and thread count; costs ~10 ms where int8 is fast and ~50 ms where it is slow
    (the timing stops early once int8 is 4x behind).
    """
    rows, columns = CALIBRATION_SHAPE
    codes = torch.randint(0, 256, (rows, columns), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    signed = (codes ^ 128).view(torch.int8)
    floats = codes.to(torch.float64)
    float_time, int8_time = _interleaved_best_times(lambda: floats.mT @ floats,
                                                    lambda: torch._int_mm(signed.mT, signed))
    return choose_path(int8_time, float_time, f"calibrated at {rows}x{columns} codes, {threads} threads, CPU "
                                              f"capability {torch.backends.cpu.get_cpu_capability()}")


def choose_path(int8_seconds: float, float64_seconds: float, context: str) -> GramPath:
    """int8 when it took under :data:`INT8_MARGIN` of float64's time, else float64; the reason gives both."""
    facts = f"{context}: int8 {int8_seconds * 1e3:.2f} ms, float64 {float64_seconds * 1e3:.2f} ms"
    return GramPath("int8" if int8_seconds < INT8_MARGIN * float64_seconds else "float64", facts)


def _interleaved_best_times(first, second, repeats: int = 5) -> tuple[float, float]:
    """Best of ``repeats`` timings of each, taken in turns (so a busy spell of the host hits both alike);
    stops early once ``second`` is 4x behind ``first`` (a slow int8 kernel costs ~20 ms a call)."""
    best = [float("inf"), float("inf")]
    for _ in range(repeats):
        for index, run in enumerate((first, second)):
            started = time.perf_counter()
            run()
            best[index] = min(best[index], time.perf_counter() - started)
        if best[1] > 4.0 * best[0]:
            break
    return best[0], best[1]
