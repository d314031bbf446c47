"""Learnable state observers: the :class:`Observer` contract and its implementations."""

from p2t_torch.observers.base import Observer, Regression, register_observer, registered_observers
from p2t_torch.observers.fit_report import FitReport
from p2t_torch.observers.koopman import KoopmanObserver
from p2t_torch.observers.linear import LinearObserver
from p2t_torch.observers.sensor_filter import SensorFilterObserver

__all__ = ["FitReport", "KoopmanObserver", "LinearObserver", "Observer", "Regression", "register_observer",
           "SensorFilterObserver", "registered_observers"]
