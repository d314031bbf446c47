"""Learnable state observers: the :class:`Observer` contract and its implementations."""

from p2t_torch.observers.base import Observer, register_observer, registered_observers
from p2t_torch.observers.linear import LinearObserver
from p2t_torch.observers.report import FitReport

__all__ = ["FitReport", "LinearObserver", "Observer", "register_observer", "registered_observers"]
