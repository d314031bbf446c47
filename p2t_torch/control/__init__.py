"""Control toolkit: Riccati/LQR/Kalman, filters, LQG, iLQR, time-varying LQR, discretisation, linearisation."""

from p2t_torch.control.dynamics import linearize, rk4
from p2t_torch.control.kalman import ExtendedKalmanFilter, KalmanFilter
from p2t_torch.control.lqg import LQGPolicy
from p2t_torch.control.riccati import KalmanGains, LQRSolution, dare_residual, dlqe, dlqr, solve_dare
from p2t_torch.control.trajectory import ILQRResult, TrajectoryTracker, TVLQRSolution, ilqr, tvlqr

__all__ = ["ExtendedKalmanFilter", "ILQRResult", "KalmanFilter", "KalmanGains", "LQGPolicy", "LQRSolution",
           "TVLQRSolution", "TrajectoryTracker", "dare_residual", "dlqe", "dlqr", "ilqr", "linearize", "rk4",
           "solve_dare", "tvlqr"]
