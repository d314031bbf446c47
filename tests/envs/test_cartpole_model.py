"""The analytic cart-pole against dm-control's MuJoCo model, and the nominal/true mismatch."""

import math

import mujoco
import numpy as np
import pytest
import torch
from dm_control import suite
from p2t.envs.cartpole_model import CartPoleParameters, cartpole_dynamics, discrete_cartpole, wrap_angle

from p2t_torch.control import linearize


@pytest.fixture(scope="module")
def physics():
    return suite.load("cartpole", "balance").physics


def _mujoco_step(physics, x, ctrl):
    model, data = physics.model.ptr, physics.data.ptr
    data.qpos[:], data.qvel[:], data.ctrl[:], data.time = x[:2], x[2:], ctrl, 0.0
    mujoco.mj_step(model, data)
    return np.concatenate([data.qpos, data.qvel])


def test_parameters_match_the_mujoco_model(physics):
    params = CartPoleParameters.dm_control()
    assert physics.model.body_mass[1:].tolist() == pytest.approx([params.cart_mass, params.pole_mass])
    assert physics.model.body_inertia[2][0] == pytest.approx(params.pole_inertia, rel=1e-9)
    assert physics.model.body_ipos[2][2] == pytest.approx(params.com_distance)
    assert physics.model.opt.timestep == pytest.approx(0.01)


def test_linearisation_at_upright_matches_mujoco_finite_differences(physics):
    # mjd_transitionFD refuses the RK4 integrator, so: central differences of mj_step (dt 0.01, RK4).
    eps, x0, u0 = 1e-6, np.zeros(4), np.zeros(1)
    a_fd = np.stack([(_mujoco_step(physics, x0 + eps * e, u0) - _mujoco_step(physics, x0 - eps * e, u0)) / (2 * eps)
                     for e in np.eye(4)], axis=1)
    b_fd = (_mujoco_step(physics, x0, u0 + eps) - _mujoco_step(physics, x0, u0 - eps))[:, None] / (2 * eps)
    a, b = linearize(discrete_cartpole(CartPoleParameters.dm_control(), 0.01),
                     torch.zeros(4, dtype=torch.float64), torch.zeros(1, dtype=torch.float64))
    np.testing.assert_allclose(a.numpy(), a_fd, atol=1e-8)  # measured: 4e-14
    np.testing.assert_allclose(10.0 * b.numpy(), b_fd, atol=1e-8)  # ctrl -> force: gear 10


def test_nonlinear_step_matches_mujoco(physics):
    step = discrete_cartpole(CartPoleParameters.dm_control(), 0.01)
    x, ctrl = np.array([0.1, 0.3, -0.2, 0.5]), np.array([0.4])
    expected = _mujoco_step(physics, x, ctrl)
    np.testing.assert_allclose(step(torch.tensor(x), torch.tensor(10 * ctrl)).numpy(), expected, atol=1e-9)


def test_upright_is_unstable_and_sign_conventions():
    f = cartpole_dynamics(CartPoleParameters.paper_robot())
    tilted = f(torch.tensor([0.0, 0.1, 0.0, 0.0]), torch.zeros(1))
    assert float(tilted[3]) > 0  # falls further the way it leans
    pushed = f(torch.zeros(4), torch.ones(1))
    assert float(pushed[2]) > 0 and float(pushed[3]) < 0  # pushing the cart right tips the pole left


def test_mass_scaling_and_force_limit():
    nominal = CartPoleParameters.dm_control()
    true = nominal.with_mass_scale(1.05)
    assert true.cart_mass == pytest.approx(1.05) and true.pole_mass == pytest.approx(0.105)
    assert true.pole_inertia == pytest.approx(1.05 * nominal.pole_inertia)
    f = cartpole_dynamics(nominal)
    assert torch.equal(f(torch.zeros(4), torch.tensor([50.0])), f(torch.zeros(4), torch.tensor([10.0])))
    assert float(wrap_angle(torch.tensor(3 * math.pi / 2))) == pytest.approx(-math.pi / 2)


def test_dm_control_swing_up_within_the_force_limit_in_3_s():
    # The shortest horizon at which this planner reached upright (on a 0.1 s grid): 3.0 s = 90 steps at
    # 30 Hz. From 2.5 to 2.9 s it stalled short of upright: an upper bound on what ±10 N allows.
    from p2t.envs.swing_up import plan_swing_up

    params = CartPoleParameters.dm_control()
    plan = plan_swing_up(params, seconds=3.0)
    final = plan.states[-1]
    assert float(final[:2].abs().max()) < 1e-2 and float(final[2:].abs().max()) < 5e-2
    assert float(plan.controls.abs().max()) <= params.force_limit
    assert float(plan.states[:, 0].abs().max()) < 1.8  # the rail
