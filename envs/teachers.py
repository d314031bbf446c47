"""Teachers for the pixel cart-pole, designed on the nominal model (the plant differs: see PixelCartPole)."""

from __future__ import annotations

import torch

from envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t_torch.control import KalmanFilter, LQGPolicy, dlqr, linearize

f64 = dict(dtype=torch.float64)


def lqg_teacher(nominal: CartPoleParameters | None = None, *, dt: float = 1.0 / 60.0, substeps: int = 2,
                state_weights=(50.0, 100.0, 1.0, 1.0), control_weight: float = 0.1,
                process_cov=(1.0, 1.0, 5.0, 5.0), measurement_cov=(2.0, 2.0)) -> LQGPolicy:
    """The paper's LQG teacher: LQR ``Q = diag(50, 100, 1, 1)``, ``R = 0.1`` on the nominal model linearised
    at upright, and a Kalman filter on the two encoders with the authors' covariances; ``|u| <= 10 N``."""
    nominal = nominal or CartPoleParameters.dm_control()
    a, b = linearize(discrete_cartpole(nominal, dt, substeps), torch.zeros(4, **f64), torch.zeros(1, **f64))
    gain = dlqr(a, b, torch.diag(torch.tensor(state_weights, **f64)), torch.tensor([[control_weight]], **f64)).K
    c = torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]], **f64)
    kalman = KalmanFilter(a, b, c, torch.diag(torch.tensor(process_cov, **f64)),
                          torch.diag(torch.tensor(measurement_cov, **f64)))
    return LQGPolicy(kalman, gain, limit=nominal.force_limit)
