"""Which path forms the exact Gram of ``uint8`` codes on this CPU: int8, float32 or float64 products.

Every path gives the *same, exact* integer Gram (so a fit's result never depends on which ran); they
differ only in speed, and that depends on the CPU: with int8 matrix units (AVX-512 VNNI, AMX) one
int8 product was ~5x faster than the float64 one (3,000 x 2,000 codes: 23 vs 119 ms), while on an
AVX2-only AMD EPYC ``torch._int_mm`` fell back to a kernel ~50x *slower* (10.6 vs 0.21 s). Float32
products of centred codes in row blocks whose partial sums stay below ``2^24`` are exact too
(:func:`~p2t_torch.linalg.integer_gram`) and run at twice float64's SIMD width on any CPU. No CPU flag
that torch exposes says which kernel will be fastest, so the choice is measured: the first use checks
that int8 and float32 products are exact here (:func:`int8_fault`: some int8 kernels saturate;
:func:`float32_fault`: a float32 matmul set to bf16 or tf32 precision rounds) and times the products on a
``1024 x 384`` block of codes, once per process, and picks the fastest exact one when it is clearly faster
than float64 (int8 under 0.8x its time; float32, whose path costs up to 1.6x its bare product, under 0.55x).

Forcing a path: ``P2T_INTEGER_GRAM=int8|float32|float64|auto`` in the environment, or ``path=`` of
:func:`~p2t_torch.linalg.integer_gram`. A fit's :class:`~p2t_torch.observers.fit_report.FitReport` names the
path that ran and why (``gram_path``, ``gram_path_reason``).
"""

from __future__ import annotations

import functools
import math
import os
import time
from dataclasses import dataclass
from typing import Literal

import torch

from p2t_torch.errors import OptionError

ENV_VAR = "P2T_INTEGER_GRAM"
PATHS = ("auto", "int8", "float32", "float64")
GramPathName = Literal["auto", "int8", "float32", "float64"]
CALIBRATION_SHAPE = (1024, 384)  # rows x columns of the timed block of codes
# A candidate is chosen when its timed product is below this fraction of float64's. The float32 path's centring,
# bounded row blocks and float64 sums cost 1.3-1.6x its bare product (BENCHMARKS, "Exact Gram paths side by
# side"), so its margin leaves room for that: never slower than the float64 path.
FAST_MARGIN = {"int8": 0.8, "float32": 0.55}


@dataclass(frozen=True)
class GramPath:
    """The path that forms integer Grams, and why.

    Attributes:
        name: ``"int8"`` (``torch._int_mm`` with int32 accumulation), ``"float32"`` (BLAS on centred codes
            as float32, in row blocks whose sums stay below ``2^24``) or ``"float64"`` (BLAS on the codes
            as float64, exact while every sum stays below ``2^53``); ``"none"`` in a fit report whose
            solver formed no Gram.
        reason: how it was chosen: forced, calibrated (with both times), or unavailable.
    """

    name: Literal["int8", "float32", "float64", "none"]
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
        path: ``"auto"`` (the environment's choice, else the calibration), ``"int8"``, ``"float32"`` or
            ``"float64"``. A forced path whose products are not exact here is refused (float64, and why).
        device: where the codes live; int8 and float32 products are used on the CPU only.
    """
    chosen = requested_path(path)
    source = ("path='{0}'" if path != "auto" else f"{ENV_VAR}={{0}}").format(chosen)
    if chosen == "float64":
        return GramPath("float64", "forced by " + source)
    device = torch.device(device)
    if device.type != "cpu":
        return GramPath("float64", f"codes on {device.type}: int8 and float32 products are used on the CPU only")
    if chosen == "auto":
        return calibrated_path(torch.get_num_threads())
    fault = int8_fault() if chosen == "int8" else float32_fault()
    if fault is not None:
        return GramPath("float64", f"{fault} (so {source} is refused)")
    return GramPath(chosen, "forced by " + source)


@functools.cache
def int8_fault() -> str | None:
    """Why int8 products cannot give exact Grams here (``torch._int_mm`` fails or is wrong), else ``None``.

    Checked once per process on codes that span the whole range (extremes included): some int8 kernels
    without VNNI sum pairs of ``u8 x s8`` products in saturating int16 (seen with oneDNN capped to AVX2:
    wrong Grams), so a fast kernel is not enough, it must be exact.
    """
    if getattr(torch, "_int_mm", None) is None:
        return "this torch build has no torch._int_mm"
    signed = (_extreme_codes() ^ 128).view(torch.int8)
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
def float32_fault(precision: str | None = None) -> str | None:
    """Why float32 products cannot give exact Grams here, else ``None``; checked once per matmul precision.

    Integer float32 products are exact when every partial sum stays within ``2^24`` (the centred codes
    ``Q - 128`` of a ``1024``-row block: ``1024 * 128^2 = 2^24``) and the kernel accumulates in float32.
    Kernels that round their inputs to bf16 or tf32 (``torch.set_float32_matmul_precision("medium")``) keep
    these integers (``|s| <= 256``) exact; one that accumulates or writes in a narrower type does not.
    """
    if precision is None:
        return float32_fault(torch.get_float32_matmul_precision())
    centred = _extreme_codes().to(torch.float32).sub_(128.0)
    product = _float32_product(centred.mT, centred).to(torch.float64)
    expected = centred.to(torch.float64).mT @ centred.to(torch.float64)
    if not torch.equal(product, expected):
        wrong = int((product != expected).sum())
        return (f"float32 products are inexact here (matmul precision {precision!r}: {wrong} wrong entries of a "
                f"{CALIBRATION_SHAPE[1]}^2 check)")
    return None


def calibrated_path(threads: int) -> GramPath:
    """Time the float64 product and each exact candidate (:func:`int8_fault`, :func:`float32_fault`) on the
    same codes (best of 5 each, in turns) and keep the fastest (:func:`choose_path`).

    Cached per process, thread count and the candidates' faults (a candidate with a fault is not timed).
    Costs ~20 ms where int8 is fast and ~250 ms where it is slow (its timing stops once it is 4x behind).
    """
    return _calibrated(threads, int8_fault(), float32_fault())


@functools.cache
def _calibrated(threads: int, int8_problem: str | None, float32_problem: str | None) -> GramPath:
    """:func:`calibrated_path` for given faults (``None``: that candidate is exact here and is timed)."""
    rows, columns = CALIBRATION_SHAPE
    codes = torch.randint(0, 256, (rows, columns), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    signed = (codes ^ 128).view(torch.int8)
    floats, singles = codes.to(torch.float64), codes.to(torch.float32).sub_(128.0)
    runs = {"float64": lambda: floats.mT @ floats}
    if int8_problem is None:
        runs["int8"] = lambda: torch._int_mm(signed.mT, signed)
    if float32_problem is None:
        runs["float32"] = lambda: singles.mT @ singles
    seconds = _interleaved_best_times(runs)
    context = (f"calibrated at {rows}x{columns} codes, {threads} threads, CPU capability "
               f"{torch.backends.cpu.get_cpu_capability()}")
    unused = "; ".join(problem for problem in (int8_problem, float32_problem) if problem is not None)
    return choose_path(seconds.get("int8", math.inf), seconds["float64"], context + (f" ({unused})" if unused else ""),
                       float32_seconds=seconds.get("float32", math.inf))


def choose_path(int8_seconds: float, float64_seconds: float, context: str,
                float32_seconds: float = math.inf) -> GramPath:
    """The fastest of int8 and float32 that took under its :data:`FAST_MARGIN` of float64's time, else float64;
    the reason gives every time measured (an untimed candidate's is ``inf``)."""
    times = {"int8": int8_seconds, "float32": float32_seconds, "float64": float64_seconds}
    facts = ", ".join(f"{name} {seconds * 1e3:.2f} ms" for name, seconds in times.items() if math.isfinite(seconds))
    clear = [name for name in ("int8", "float32") if times[name] < FAST_MARGIN[name] * float64_seconds]
    name = min(clear, key=times.__getitem__) if clear else "float64"
    return GramPath(name, f"{context}: {facts}")


def _float32_product(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """The float32 product :func:`float32_fault` checks (a seam: tests stand in a rounding kernel)."""
    return left @ right


def _extreme_codes() -> torch.Tensor:
    """The ``1024 x 384`` check block: random codes with blocks of 255 and of 0 (both extremes of the range)."""
    codes = torch.randint(0, 256, CALIBRATION_SHAPE, dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    codes[: CALIBRATION_SHAPE[0] // 2, : CALIBRATION_SHAPE[1] // 2] = 255
    codes[CALIBRATION_SHAPE[0] // 2:, CALIBRATION_SHAPE[1] // 2:] = 0
    return codes


def _interleaved_best_times(runs: dict, repeats: int = 5) -> dict[str, float]:
    """Best of ``repeats`` timings of each of ``runs`` (name: callable), taken in turns (so a busy spell of the
    host hits all alike); a run that is 4x behind the first stops being timed (a slow int8 kernel costs ~20 ms a
    call)."""
    best = dict.fromkeys(runs, math.inf)
    active = list(runs)
    for _ in range(repeats):
        for name in active:
            started = time.perf_counter()
            runs[name]()
            best[name] = min(best[name], time.perf_counter() - started)
        first = next(iter(runs))
        active = [name for name in active if name == first or best[name] <= 4.0 * best[first]]
    return best
