"""Control toolkit: Riccati/LQR/Kalman, discretisation and linearisation by autograd."""

from p2t_torch.control.dynamics import linearize, rk4
from p2t_torch.control.riccati import KalmanGains, LQRSolution, dare_residual, dlqe, dlqr, solve_dare

__all__ = ["KalmanGains", "LQRSolution", "dare_residual", "dlqe", "dlqr", "linearize", "rk4", "solve_dare"]
