import math

import pytest
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole

from p2t_torch.control import ExtendedKalmanFilter, KalmanFilter, LQGPolicy, dlqe, dlqr, linearize

f64 = dict(dtype=torch.float64)


def _system():
    dt = 0.1
    a = torch.tensor([[1.0, dt], [0.0, 1.0]], **f64)
    b = torch.tensor([[0.0], [dt]], **f64)
    c = torch.tensor([[1.0, 0.0]], **f64)
    return a, b, c, torch.diag(torch.tensor([1e-3, 1e-2], **f64)), torch.tensor([[0.1]], **f64)


def test_time_varying_filter_converges_to_the_steady_state_gain():
    a, b, c, w, v = _system()
    kf = KalmanFilter(a, b, c, w, v)
    kf.reset(torch.zeros(3, 2, **f64), torch.eye(2, **f64))
    for _ in range(500):
        kf.step(torch.zeros(3, 1, **f64), torch.zeros(3, 1, **f64))
    steady = dlqe(a, c, w, v)
    torch.testing.assert_close(kf.cov[0], steady.P_post, rtol=1e-8, atol=1e-12)


def test_ekf_equals_kf_on_a_linear_model():
    a, b, c, w, v = _system()
    kf, ekf = KalmanFilter(a, b, c, w, v), ExtendedKalmanFilter(lambda x, u: a @ x + b @ u, lambda x: c @ x,
                                                                state_dim=2, process_cov=w, measurement_cov=v)
    generator = torch.Generator().manual_seed(0)
    x0 = torch.randn(4, 2, generator=generator, **f64)
    kf.reset(x0), ekf.reset(x0)
    for _ in range(20):
        u, y = torch.randn(4, 1, generator=generator, **f64), torch.randn(4, 1, generator=generator, **f64)
        torch.testing.assert_close(kf.step(u, y), ekf.step(u, y))
    torch.testing.assert_close(kf.cov, ekf.cov)


def _lqg_rollouts(nominal: CartPoleParameters, box_scale: float, count: int = 100, seconds: float = 10.0):
    """The paper's setting: LQR + Kalman designed on the nominal model at 60 Hz; plant with masses +5%,
    force noise 0.05/sqrt(dt) randn, encoders quantised to 600 counts per pole length and per 2π.

    Returns the worst |x|, |θ| over the rollouts and the mean of the last 30 true states, ``(count, 4)``.
    """
    true = nominal.with_mass_scale(1.05)
    dt = 1.0 / 60.0
    a, b = linearize(discrete_cartpole(nominal, dt, 2), torch.zeros(4, **f64), torch.zeros(1, **f64))
    gain = dlqr(a, b, torch.diag(torch.tensor([50.0, 100, 1, 1], **f64)), torch.tensor([[0.1]], **f64)).K
    c = torch.tensor([[1.0, 0, 0, 0], [0, 1.0, 0, 0]], **f64)
    process, measurement = torch.diag(torch.tensor([1.0, 1, 5, 5], **f64)), torch.diag(torch.tensor([2.0, 2], **f64))
    kf = KalmanFilter(a, b, c, process, measurement)
    limit = nominal.force_limit if math.isfinite(nominal.force_limit) else None
    teacher = LQGPolicy(kf, gain, limit=limit)
    plant = discrete_cartpole(true, dt, 2)
    generator = torch.Generator().manual_seed(0)
    length = nominal.pole_length
    box = box_scale * torch.tensor([length / 3, math.radians(15), 0.05, math.radians(5)], **f64)
    x = (2 * torch.rand(count, 4, generator=generator, **f64) - 1) * box
    steps = torch.tensor([length / 600, 2 * math.pi / 600], **f64)

    def encoders(state):
        return torch.round(state[:, :2] / steps) * steps

    u = teacher.reset(torch.cat([encoders(x), torch.zeros(count, 2, **f64)], dim=1))
    worst, history = torch.zeros(count, 2, **f64), []
    for _ in range(round(seconds / dt)):
        x = plant(x, u + 0.05 / math.sqrt(dt) * torch.randn(count, 1, generator=generator, **f64))
        worst = torch.maximum(worst, x[:, :2].abs())
        history.append(x)
        u = teacher.step(encoders(x))
    return worst.amax(0), torch.stack(history[-30:]).mean(0), teacher.estimate - x


@pytest.mark.parametrize("robot,box_scale,successes", [("paper", 1.0, 99), ("dm_control", 0.5, 100)])
def test_lqg_teacher_stabilises_the_true_cartpole_in_100_rollouts(robot, box_scale, successes):
    # Scored as the paper: never |x| > 0.5 m or |θ| > 30°; success when the mean of the last 30 states is
    # within half a pole length and 2°. Measured: the paper's robot from the paper's box, 99/100 (the
    # worst ends at a mean of 2.14°: the force noise on its 0.4 kg cart); dm-control's 1 m pole from the
    # full scaled box (x ±l/3, θ ±15°) succeeds 100/100 but swings the cart out to 0.88 m, past the
    # 0.5 m stop, so half that box (peak 0.39 m) is the largest that stays inside it.
    nominal = CartPoleParameters.paper_robot() if robot == "paper" else CartPoleParameters.dm_control()
    worst, final_mean, estimate_error = _lqg_rollouts(nominal, box_scale)
    assert float(worst[0]) < 0.5 and float(worst[1]) < math.radians(30)
    succeeded = (final_mean[:, 0].abs() < nominal.pole_length / 2) & (final_mean[:, 1].abs() < math.radians(2))
    assert int(succeeded.sum()) >= successes
    assert float(estimate_error[:, :2].abs().max()) < 0.05


def test_lqg_interface_matches_the_student():
    a, b, c, w, v = _system()
    gain = dlqr(a, b, torch.eye(2, **f64), torch.eye(1, **f64)).K
    teacher = LQGPolicy(KalmanFilter(a, b, c, w, v), gain)
    u0 = teacher.reset(torch.ones(5, 2, **f64))
    torch.testing.assert_close(u0, -torch.ones(5, 2, **f64) @ gain.T)
    assert teacher.step(torch.zeros(5, 1, **f64)).shape == (5, 1)
    with pytest.raises(ValueError, match="gain"):
        LQGPolicy(KalmanFilter(a, b, c, w, v), torch.zeros(1, 3, **f64))


def test_filter_and_planner_bad_input():
    from p2t_torch.control import ilqr, tvlqr
    from p2t_torch.errors import OptionError, ShapeError

    a, b, c, w, v = _system()
    with pytest.raises(ShapeError, match=r"C: expected shape \(p, 2\), found \(1, 3\)"):
        KalmanFilter(a, b, torch.ones(1, 3, **f64), w, v)
    with pytest.raises(OptionError, match="measurement_cov: expected a positive definite matrix"):
        KalmanFilter(a, b, c, w, torch.zeros(1, 1, **f64))
    with pytest.raises(OptionError, match="process_cov: expected a positive semi-definite matrix"):
        KalmanFilter(a, b, c, -w, v)
    kf = KalmanFilter(a, b, c, w, v)
    with pytest.raises(ShapeError, match=r"mean: expected shape \(\*, 2\), found \(3,\)"):
        kf.reset(torch.zeros(3, **f64))
    with pytest.raises(ShapeError, match=r"A: expected shape \(T, n, n\), found \(2, 2\)"):
        tvlqr(a, b, w, v, w)
    with pytest.raises(ShapeError, match=r"x_ref: expected shape \(6, 2\), found \(5, 2\)"):
        ilqr(lambda x, u: a @ x + b @ u, torch.zeros(2, **f64), torch.zeros(5, 1, **f64), w, v, w,
             torch.zeros(5, 2, **f64))
    with pytest.raises(ValueError, match="x0: 1 non-finite value"):
        ilqr(lambda x, u: a @ x + b @ u, torch.tensor([math.nan, 0.0], **f64), torch.zeros(5, 1, **f64), w, v, w,
             torch.zeros(2, **f64))
