"""Checks of public inputs: they raise errors from :mod:`p2t_torch.errors`, never ``assert``."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from p2t_torch.errors import NonFiniteError, OptionError, ShapeError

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
        if bool(bad.any()):
            first = tuple(int(i) for i in torch.nonzero(bad)[0])
            count = int(bad.sum())
            raise NonFiniteError(f"{name}: {count} non-finite value(s) (NaN or Inf), first at index {first}")
    return tensor


def check_floating(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """Refuse integer or boolean tensors, so that pixel scaling is never guessed."""
    if not tensor.is_floating_point():
        raise ShapeError(f"{name}: expected a floating-point tensor, found dtype {tensor.dtype}")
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
