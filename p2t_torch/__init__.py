"""p2t_torch: learnable state observers that turn camera pixels into torques with linear feedback.

Core library: observers, solvers and control theory on torch, numpy, scipy and cvxpy only.
"""

from p2t_torch.certify import Certificate, certify, certify_dynamics
from p2t_torch.errors import (
    DatasetError,
    DtypeError,
    NonFiniteError,
    NotFittedError,
    OptionError,
    P2TError,
    ShapeError,
    SolverError,
    UnstableError,
)
from p2t_torch.observers import FitReport, KoopmanObserver, LinearObserver, Observer, SensorFilterObserver
from p2t_torch.policy import OutputFeedbackPolicy, Policy, TrackingPolicy
from p2t_torch.saving import SavedObserver

__all__ = [
    "Certificate",
    "DatasetError",
    "DtypeError",
    "FitReport",
    "KoopmanObserver",
    "LinearObserver",
    "NonFiniteError",
    "NotFittedError",
    "Observer",
    "OptionError",
    "OutputFeedbackPolicy",
    "Policy",
    "P2TError",
    "SavedObserver",
    "SensorFilterObserver",
    "ShapeError",
    "SolverError",
    "TrackingPolicy",
    "UnstableError",
    "certify",
    "certify_dynamics",
]

__version__ = "0.1.0"
