"""The virtual sensor + steady-state Kalman filter observer against pencil and paper, python-control and the
library's own time-varying Kalman filter."""

import control
import numpy as np
import pytest
import torch

from p2t_torch import OutputFeedbackPolicy, SensorFilterObserver, certify
from p2t_torch.control import KalmanFilter
from p2t_torch.errors import OptionError, ShapeError

f64 = dict(dtype=torch.float64)
A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], **f64)  # a double integrator at 10 Hz
B = torch.tensor([[0.005], [0.1]], **f64)
C = torch.tensor([[1.0, 0.0]], **f64)  # the position is measured
W = 0.01 * torch.eye(2, **f64)


def pixel_data(noise=0.0, batch=12, horizon=30, seed=0):
    """Images that hold the position linearly, ``y = p x_0 + o (+ noise)``, 6 pixels."""
    generator = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, horizon, 2, generator=generator, **f64)
    inputs = torch.randn(batch, horizon - 1, 1, generator=generator, **f64)
    pattern = torch.tensor([0.5, -0.2, 0.1, 0.3, 0.0, 0.25], **f64)
    images = 0.4 + states[..., :1] * pattern + noise * torch.randn(batch, horizon, 6, generator=generator, **f64)
    return states, inputs, images, pattern


def test_a_noise_free_sensor_reads_the_position_exactly_and_the_gain_is_python_controls():
    states, inputs, images, _ = pixel_data()
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double()
    observer.fit(states, inputs, images)
    torch.testing.assert_close(observer.measure(images.reshape(-1, 6)), states[..., :1].reshape(-1, 1),
                               atol=1e-9, rtol=0)
    v = observer.measurement_cov.numpy()
    assert v[0, 0] < 1e-12  # exact readings: the residuals vanish (floored to stay definite)
    observer.set_measurement_cov(torch.tensor([[0.04]], **f64))
    predictor, _, _ = control.dlqe(A.numpy(), np.eye(2), C.numpy(), W.numpy(), np.array([[0.04]]))
    np.testing.assert_allclose((observer.A @ observer.filter_gain).numpy(), predictor, rtol=1e-9)


def test_advance_is_the_filter_equation_by_hand():
    states, inputs, images, _ = pixel_data(noise=0.01)
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double().fit(states, inputs, images)
    x, u, y = states[:, 0], inputs[:, 0], images[:, 1]
    predicted = x @ A.mT + u @ B.mT
    reading = y @ observer.W.detach().mT + observer.c.detach()
    expected = predicted + (reading - predicted @ C.mT) @ observer.filter_gain.mT
    torch.testing.assert_close(observer(x, u, y), expected)


def test_with_an_exact_sensor_it_is_the_converged_time_varying_kalman_filter():
    states, inputs, images, _ = pixel_data()
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double().fit(states, inputs, images)
    observer.set_measurement_cov(torch.tensor([[0.04]], **f64))
    kalman = KalmanFilter(A, B, C, W, torch.tensor([[0.04]], **f64))
    kalman.reset(torch.zeros(3, 2, **f64))
    x = torch.zeros(3, 2, **f64)
    generator = torch.Generator().manual_seed(1)
    for _ in range(300):  # long enough for the covariance to converge
        u = torch.randn(3, 1, generator=generator, **f64)
        position = torch.randn(3, 1, generator=generator, **f64)
        image = 0.4 + position * torch.tensor([0.5, -0.2, 0.1, 0.3, 0.0, 0.25], **f64)
        kalman.step(u, position)
        x = observer(x, u, image)
    torch.testing.assert_close(x, kalman.mean, atol=1e-8, rtol=0)


def test_the_measurement_covariance_is_the_held_out_residuals_second_moment():
    states, inputs, images, _ = pixel_data(noise=0.05, batch=10)
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double()
    observer.fit(states, inputs, images, ridge=1e-3, held_out=0.2)
    # independently: centred ridge on the first 8 trajectories' frames 2..T, residuals on the last 2
    y = images[:8, 1:].reshape(-1, 6).numpy()
    s = states[:8, 1:, 0].reshape(-1).numpy()
    centred = y - y.mean(0)
    weights = np.linalg.solve(centred.T @ centred + 1e-3 * np.eye(6), centred.T @ (s - s.mean()))
    offset = s.mean() - y.mean(0) @ weights
    residual = images[8:, 1:].reshape(-1, 6).numpy() @ weights + offset - states[8:, 1:, 0].reshape(-1).numpy()
    np.testing.assert_allclose(observer.measurement_cov.numpy()[0, 0], np.mean(residual ** 2), rtol=1e-6)


def test_internal_dynamics_and_certificate_are_the_filters_closed_loop():
    states, inputs, images, _ = pixel_data(noise=0.01)
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double().fit(states, inputs, images)
    gain = torch.tensor([[3.0, 2.5]], **f64)
    expected = (torch.eye(2, **f64) - observer.filter_gain @ C) @ (A - B @ gain)
    torch.testing.assert_close(observer.internal_dynamics(gain), expected)
    certificate = certify(observer, gain)
    assert certificate.spectral_radius == pytest.approx(float(torch.linalg.eigvals(expected).abs().max()))
    assert OutputFeedbackPolicy(observer, gain).reset(torch.zeros(2, 2, **f64)).shape == (2, 1)


def test_given_measurements_replace_c_times_the_estimates():
    states, inputs, images, _ = pixel_data()
    readings = states[..., :1] + 0.5  # a sensor with an offset of its own
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double()
    observer.fit(states, inputs, images, measurements=readings)
    torch.testing.assert_close(observer.measure(images[:, 3]), readings[:, 3], atol=1e-9, rtol=0)


def test_bad_input_names_the_argument():
    states, inputs, images, _ = pixel_data(batch=3)
    observer = SensorFilterObserver(A=A, B=B, C=C, process_cov=W, obs_dim=6).double()
    with pytest.raises(ShapeError, match="C: expected shape"):
        SensorFilterObserver(A=A, B=B, C=torch.ones(1, 3), process_cov=W, obs_dim=6)
    with pytest.raises(ShapeError, match="measurements"):
        observer.fit(states, inputs, images, measurements=torch.zeros(3, 30, 2, **f64))
    with pytest.raises(OptionError, match="held_out: expected a fraction"):
        observer.fit(states, inputs, images, held_out=1.0)
    with pytest.raises(OptionError, match="held_out: 0.9 of 3 trajectories"):
        observer.fit(states, inputs, images, held_out=0.9)
    with pytest.raises(OptionError, match="measurement_cov"):
        observer.set_measurement_cov(torch.zeros(1, 1))
