"""The error hierarchy of p2t_torch: every failure the library raises on purpose is one of these."""

from __future__ import annotations


class P2TError(Exception):
    """Base class of every error raised on purpose by p2t_torch."""


class ShapeError(P2TError, ValueError):
    """A tensor argument has the wrong shape; the message names the argument, expected and found."""


class DtypeError(ShapeError):
    """A tensor argument has the wrong dtype (a :class:`ShapeError`, for code that caught those before)."""


class NonFiniteError(P2TError, ValueError):
    """A tensor argument holds NaN or Inf; the message names the argument and where."""


class OptionError(P2TError, ValueError):
    """An unknown option, or a combination of options that does not make sense."""


class NotFittedError(P2TError, RuntimeError):
    """A result that only a fit produces was read before any fit."""


class UnstableError(P2TError, ValueError):
    """Dynamics with ``rho >= 1`` where only stable ones have the result asked for (a Lyapunov weight)."""


class SolverError(P2TError, RuntimeError):
    """A solve failed or was infeasible; the message says which solver and why."""


class DatasetError(P2TError, OSError):
    """A dataset file is missing, truncated, corrupt or not one of ours."""


class BlindFitWarning(UserWarning):
    """A fit whose images carry nothing to read: no pixel varies over the frames fitted, so ``L = 0`` and the
    observer predicts from its dynamics alone (an open-loop model, not an observer)."""
