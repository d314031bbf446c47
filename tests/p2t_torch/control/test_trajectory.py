import math

import pytest
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole

from p2t_torch.control import ExtendedKalmanFilter, TrajectoryTracker, dlqr, ilqr, linearize, tvlqr
from p2t_torch.errors import OptionError

f64 = dict(dtype=torch.float64)


def test_tvlqr_on_a_constant_system_tends_to_the_infinite_horizon_gain():
    a = torch.tensor([[1.0, 0.1], [0.0, 1.0]], **f64)
    b = torch.tensor([[0.0], [0.1]], **f64)
    q, r = torch.eye(2, **f64), torch.eye(1, **f64)
    solution = tvlqr(a.expand(300, 2, 2), b.expand(300, 2, 1), q, r, q)
    infinite = dlqr(a, b, q, r)
    torch.testing.assert_close(solution.K[0], infinite.K, rtol=1e-8, atol=1e-10)
    torch.testing.assert_close(solution.S[0], infinite.S, rtol=1e-8, atol=1e-10)


@pytest.fixture(scope="module")
def paper_swing_up():
    """The paper's swing-up: its robot, 30 Hz, 2.5 s, Q = diag(100, 10, 1, 1), R = 1, Qf = 1000 Q."""
    params = CartPoleParameters.paper_robot()
    dt, horizon = 1.0 / 30.0, 75
    dynamics = discrete_cartpole(params, dt, 4)
    q = torch.diag(torch.tensor([100.0, 10, 1, 1], **f64))
    result = ilqr(dynamics, torch.tensor([0.0, math.pi, 0, 0], **f64), 0.1 * torch.ones(horizon, 1, **f64),
                  q * dt, torch.eye(1, **f64) * dt, 1000 * q, torch.zeros(4, **f64), tol=1e-6)
    return params, dt, dynamics, q, result


def test_ilqr_swings_the_paper_robot_up_in_2_5_s(paper_swing_up):
    _, _, dynamics, _, result = paper_swing_up
    final = result.states[-1]
    assert float(final[:2].abs().max()) < 1e-2  # cart within 1 cm, pole within 0.6° of upright
    assert float(final[2:].abs().max()) < 5e-2
    # The returned states are the rollout of the returned controls.
    x = result.states[0]
    for u in result.controls:
        x = dynamics(x, u)
    torch.testing.assert_close(x, final)


def test_ilqr_respects_a_control_limit():
    params = CartPoleParameters.paper_robot()
    dynamics = discrete_cartpole(params, 1.0 / 30.0, 2)
    q = torch.diag(torch.tensor([100.0, 10, 1, 1], **f64))
    result = ilqr(dynamics, torch.tensor([0.0, 0.3, 0, 0], **f64), torch.zeros(30, 1, **f64), q / 30,
                  torch.eye(1, **f64) / 30, 1000 * q, torch.zeros(4, **f64), control_limit=2.0, max_iter=30)
    assert float(result.controls.abs().max()) <= 2.0
    with pytest.raises(OptionError, match="control_limit"):
        ilqr(dynamics, torch.zeros(4, **f64), torch.zeros(3, 1, **f64), q, torch.eye(1, **f64), q,
             torch.zeros(4, **f64), control_limit=-1.0)


def test_tvlqr_tracking_with_an_ekf_keeps_the_error_bounded_under_noise(paper_swing_up):
    params, dt, dynamics, q, result = paper_swing_up
    true_dynamics = discrete_cartpole(params.with_mass_scale(1.05), dt, 4)
    a, b = linearize(dynamics, result.states[:-1], result.controls)
    gains = tvlqr(a, b, q, torch.eye(1, **f64), 1000 * q).K
    ekf = ExtendedKalmanFilter(dynamics, lambda x: x[:2], state_dim=4,
                               process_cov=torch.diag(torch.tensor([1e-6, 1e-6, 1e-3, 1e-3], **f64)),
                               measurement_cov=torch.diag(torch.tensor([1e-5, 1e-5], **f64)))
    tracker = TrajectoryTracker(ekf, result.states, result.controls, gains)
    generator = torch.Generator().manual_seed(0)
    batch = 8
    x = result.states[0].expand(batch, 4).clone()
    u = tracker.reset(x.clone(), 1e-6 * torch.eye(4, **f64))
    errors = []
    for k in range(75):
        force = u + 0.05 / math.sqrt(dt) * torch.randn(batch, 1, generator=generator, **f64)
        x = torch.stack([true_dynamics(x[i], force[i]) for i in range(batch)])
        errors.append((x - result.states[k + 1]).abs().amax(0))
        u = tracker.step(x[:, :2])
    worst = torch.stack(errors).amax(0)
    # Measured: at most 0.11 m and 0.09 rad off the reference over the swing-up, 0.02 rad at the end.
    assert float(worst[0]) < 0.2 and float(worst[1]) < 0.2  # metres, radians: bounded throughout
    assert float((x[:, 1]).abs().max()) < 0.1  # and upright at the end


def test_ilqr_state_penalty_shapes_the_trajectory():
    # A double integrator driven to x = 1 overshoots (to 1.037) without a penalty; a soft wall at 1.005 stops that.
    dt = 0.1

    def dynamics(x, u):
        return torch.stack([x[..., 0] + dt * x[..., 1], x[..., 1] + dt * u[..., 0]], dim=-1)

    q, r, qf = torch.diag(torch.tensor([10.0, 0.0], **f64)), 1e-3 * torch.eye(1, **f64), 1e3 * torch.eye(2, **f64)
    goal = torch.tensor([1.0, 0.0], **f64)
    plain = ilqr(dynamics, torch.zeros(2, **f64), torch.zeros(30, 1, **f64), q, r, qf, goal)
    walled = ilqr(dynamics, torch.zeros(2, **f64), torch.zeros(30, 1, **f64), q, r, qf, goal,
                  state_penalty=lambda x: 1e5 * torch.relu(x[0] - 1.005) ** 2)
    assert float(plain.states[:, 0].max()) > 1.03
    assert float(walled.states[:, 0].max()) < 1.015
    assert float((walled.states[-1] - goal).abs().max()) < 1e-2
