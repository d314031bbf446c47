"""Checks of public inputs: they raise errors from :mod:`p2t_torch.errors`, never ``assert``."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from p2t_torch.errors import DtypeError, NonFiniteError, OptionError, ShapeError

# A dimension in an expected shape: an int that must match, or None for any size.
Dim = int | None


def _format_shape(shape: Sequence[Dim]) -> str:
    """``(3, *, 2)``; a single dimension keeps Python's trailing comma, ``(3,)``."""
    parts = ["*" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def as_tensor(value: Any, name: str, *, like: torch.Tensor | None = None) -> torch.Tensor:
    """``value`` as a tensor: tensors as they are, numpy arrays shared without a copy (read-only ones
    copied, since torch tensors are always writable), numpy and Python numbers as 0-d tensors.
    With ``like``, a converted value is put on its device; tensors are returned as they are.

    Raises:
        ShapeError: for anything else (lists, None, strings), naming ``name``.
    """
    if isinstance(value, torch.Tensor):
        return value
    if isinstance(value, np.ndarray | np.generic):
        array = np.asarray(value)
        if array.dtype == object or array.dtype.kind not in "biufc":
            raise ShapeError(f"{name}: expected a tensor or numeric numpy array, found a numpy array of "
                             f"dtype {array.dtype}")
        tensor = torch.from_numpy(array if array.flags.writeable else array.copy())
    elif isinstance(value, int | float) and not isinstance(value, bool):
        tensor = torch.tensor(value, dtype=torch.float64 if isinstance(value, float) else torch.int64)
    else:
        raise ShapeError(f"{name}: expected a torch.Tensor or numpy array, found {type(value).__name__}")
    return tensor if like is None else tensor.to(like.device)


def check_shape(tensor: Any, shape: Sequence[Dim], name: str) -> torch.Tensor:
    """Check that ``tensor`` is a tensor (or numpy array, shared) of ``shape`` and return it as a tensor.

    ``None`` in ``shape`` matches any size.

    Raises:
        ShapeError: naming ``name``, the expected and the found shape.
    """
    if isinstance(tensor, np.ndarray):
        tensor = as_tensor(tensor, name)
    if not isinstance(tensor, torch.Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor of shape {_format_shape(shape)}, "
                         f"found {type(tensor).__name__}")
    found = tuple(tensor.shape)
    if len(found) != len(shape) or any(s is not None and s != f for s, f in zip(shape, found, strict=False)):
        raise ShapeError(f"{name}: expected shape {_format_shape(shape)}, found {_format_shape(found)}")
    return tensor


def check_finite(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """Raise :class:`NonFiniteError` naming ``name`` and the first bad index if ``tensor`` has NaN/Inf."""
    if tensor.is_floating_point() or tensor.is_complex():
        if bool(torch.isfinite(tensor.sum())):  # one cheap pass; a NaN or Inf anywhere makes the sum non-finite
            return tensor
        bad = ~torch.isfinite(tensor)
        if not bool(bad.any()):  # the sum overflowed, the values are fine
            return tensor
        first = tuple(int(i) for i in torch.nonzero(bad)[0])
        raise NonFiniteError(f"{name}: {int(bad.sum())} non-finite value(s) (NaN or Inf), first at index {first}")
    return tensor


def check_floating(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """Refuse integer or boolean tensors, so that pixel scaling is never guessed."""
    if not tensor.is_floating_point():
        raise DtypeError(f"{name}: expected a floating-point tensor, found dtype {tensor.dtype}")
    return tensor


def check_choice(value: Any, choices: Sequence[Any], name: str) -> Any:
    """Refuse an option that is not one of ``choices``."""
    if value not in choices:
        raise OptionError(f"{name}: unknown option {value!r}; expected one of {list(choices)}")
    return value


def check_nonnegative(value: float, name: str) -> float:
    """Refuse a negative or non-finite weight."""
    return check_number(value, name, low=0.0)


def check_number(value: Any, name: str, *, low: float, strict: bool = False) -> float:
    """A finite real number ``> low`` (``strict``) or ``>= low`` (not a bool), as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or \
            (value <= low if strict else value < low):
        raise OptionError(f"{name}: expected a finite number {'>' if strict else '>='} {low:g}, found {value!r}")
    return float(value)


def check_path(value: Any, name: str) -> Path:
    """A file-system path (``str`` or ``os.PathLike``, not empty) as a :class:`~pathlib.Path`."""
    if isinstance(value, str | os.PathLike) and str(value) != "":
        return Path(value)
    raise OptionError(f"{name}: expected a file path (str or os.PathLike), found {value!r}")


def check_int(value: Any, name: str, *, low: int) -> int:
    """A whole number ``>= low`` (an ``int`` or numpy integer, not a bool or a float)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise OptionError(f"{name}: expected an int >= {low}, found {value!r}")
    return int(value)


# -- matrices of the control toolkit (dlqr, dlqe, filters, trajectory optimisation) --------------


def as_matrices(**named) -> list[torch.Tensor]:
    """The named matrices as tensors of one floating dtype on one device, in the order given.

    Tensors keep their device (the first tensor's is used for the others); numpy arrays are shared,
    Python and numpy scalars become ``1 x 1`` matrices; the dtype is the promoted floating dtype
    (float64 when none is floating). A 1-D array is refused: whether it is a row or a column is a guess.

    Raises:
        ShapeError: for a non-numeric value or a 1-D array, naming it.
    """
    tensors = {name: as_tensor(value, name) for name, value in named.items()}
    for name, tensor in tensors.items():
        if tensor.ndim == 1:
            raise ShapeError(f"{name}: expected a matrix, found a 1-D array of shape {tuple(tensor.shape)}; "
                             "reshape it to a row (1, k) or a column (k, 1)")
    device = next((v.device for v in named.values() if isinstance(v, torch.Tensor)), torch.device("cpu"))
    floating = [t.dtype for t in tensors.values() if t.is_floating_point() or t.is_complex()]
    dtype = torch.float64
    if floating:
        dtype = floating[0]
        for other in floating[1:]:
            dtype = torch.promote_types(dtype, other)
    return [(t.reshape(1, 1) if t.ndim == 0 else t).to(device=device, dtype=dtype) for t in tensors.values()]


def check_weight(matrix: torch.Tensor, size: int, name: str, *, definite: bool) -> torch.Tensor:
    """Check a weight or covariance: shape ``(..., size, size)``, finite, symmetric, PSD (PD if ``definite``)."""
    matrix = as_tensor(matrix, name)
    if matrix.ndim < 2 or matrix.shape[-2:] != (size, size):
        found = tuple(matrix.shape)
        raise ShapeError(f"{name}: expected shape (..., {size}, {size}), found {found}")
    check_finite(matrix, name)
    if not torch.allclose(matrix, matrix.mT, rtol=1e-8, atol=1e-10 * float(matrix.abs().max() + 1)):
        raise OptionError(f"{name}: expected a symmetric matrix")
    smallest = float(torch.linalg.eigvalsh(0.5 * (matrix + matrix.mT).double()).min())
    scale = float(matrix.abs().max()) + 1e-300
    if (definite and smallest <= 0) or smallest < -1e-10 * scale:
        kind = "positive definite" if definite else "positive semi-definite"
        raise OptionError(f"{name}: expected a {kind} matrix, smallest eigenvalue {smallest:.3g}")
    return matrix


def check_system(a: torch.Tensor, b: torch.Tensor, a_name: str = "A", b_name: str = "B", *,
                 b_rows: str = "n") -> tuple[int, int]:
    """Check ``A (..., n, n)`` and ``B (..., n, m)`` (rows of ``B`` called ``b_rows``); returns ``(n, m)``."""
    if not isinstance(a, torch.Tensor) or a.ndim < 2 or a.shape[-1] != a.shape[-2]:
        raise ShapeError(f"{a_name}: expected a square matrix (..., n, n), found "
                         f"{tuple(a.shape) if isinstance(a, torch.Tensor) else type(a).__name__}")
    if a.shape[-1] == 0:
        raise ShapeError(f"{a_name}: expected at least one state, found shape {tuple(a.shape)}")
    if not isinstance(b, torch.Tensor) or b.ndim < 2 or b.shape[-2] != a.shape[-1]:
        raise ShapeError(f"{b_name}: expected shape (..., {a.shape[-1]}, m) to match {a_name}, found "
                         f"{tuple(b.shape) if isinstance(b, torch.Tensor) else type(b).__name__}")
    if b.shape[-1] == 0:
        raise ShapeError(f"{b_name}: expected at least one column, found shape {tuple(b.shape)}")
    check_finite(a, a_name)
    check_finite(b, b_name)
    return a.shape[-1], b.shape[-1]
