"""Learnable state observers."""

from p2t_torch.observers.linear import LinearObserver
from p2t_torch.observers.report import FitReport

__all__ = ["FitReport", "LinearObserver"]
