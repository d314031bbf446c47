import math

import numpy as np
import pytest
import torch

from p2t_torch import LinearObserver
from p2t_torch.pixels import varying_pixels
from p2t_torch.synthetic import simulate_known_observer


def _relative(estimate, truth):
    return float((estimate.detach() - truth).norm() / truth.norm())


def test_closed_form_recovers_known_observer(known_system, known_data):
    states, inputs, images, _ = known_data
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(states, inputs, images)
    for name in "ABLd":
        assert _relative(getattr(observer, name), getattr(known_system, name)) < 1e-6, name
    assert observer.fit_report.solver == "lstsq"
    assert observer.fit_report.objective < 1e-18


def test_folded_form_recovers_a_minus_bk(known_system):
    states, _, images, _ = simulate_known_observer(known_system, num_trajectories=6, horizon=40, folded=True)
    observer = LinearObserver(state_dim=4, obs_dim=40).double().fit(states, None, images)
    assert _relative(observer.A, known_system.folded_A) < 1e-6
    assert _relative(observer.L, known_system.L) < 1e-6
    report = observer.fit_report
    radius = float(torch.linalg.eigvals(known_system.folded_A).abs().max())
    assert report.spectral_radius == pytest.approx(radius, rel=1e-6)


def test_closed_form_agrees_with_numpy_lstsq_on_the_stacked_regression(noisy_small_problem):
    _, states, inputs, images = noisy_small_problem
    observer = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double().fit(states, inputs, images)
    # Independent: build W = [x_k, u_k, y_{k+1}, 1] and solve with numpy.
    x = states[:, :-1].reshape(-1, 3).numpy()
    u = inputs.reshape(-1, 1).numpy()
    y = images[:, 1:].reshape(-1, 20).numpy()
    design = np.hstack([x, u, y, np.ones((len(x), 1))])
    theta = np.linalg.lstsq(design, states[:, 1:].reshape(-1, 3).numpy(), rcond=None)[0].T
    fitted = torch.cat([observer.A, observer.B, observer.L, observer.d[:, None]], dim=1).detach().numpy()
    np.testing.assert_allclose(fitted, theta, rtol=1e-7, atol=1e-9)


def test_constant_pixels_are_dropped_without_changing_the_answer(noisy_small_problem):
    _, states, inputs, images = noisy_small_problem
    padded = torch.cat([images, torch.zeros_like(images[..., :5]), torch.full_like(images[..., :3], 0.7)], dim=-1)
    base = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double()
    wide = LinearObserver(state_dim=3, obs_dim=28, input_dim=1).double()
    for options in (dict(ridge=0.1), dict(l1=0.05, solver="admm", tol=1e-9)):
        base.fit(states, inputs, images, **options)
        wide.fit(states, inputs, padded, **options)
        assert wide.fit_report.kept_pixels == 20
        torch.testing.assert_close(wide.L[:, :20], base.L, rtol=1e-6, atol=1e-8)
        assert float(wide.L.detach()[:, 20:].abs().max()) == 0.0
        # The constant 0.7 pixels live in d: predictions agree on the padded images.
        torch.testing.assert_close(wide.rollout(states[:, 0], inputs, padded),
                                   base.rollout(states[:, 0], inputs, images), rtol=1e-6, atol=1e-8)


def test_rollout_follows_the_teacher_exactly(known_system, known_data):
    states, inputs, images, _ = known_data
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(states, inputs, images)
    torch.testing.assert_close(observer.rollout(states[:, 0], inputs, images), states, rtol=1e-7, atol=1e-8)


def test_wide_problem_interpolates(known_system):
    states, inputs, images, _ = simulate_known_observer(known_system, num_trajectories=1, horizon=12)
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(states, inputs, images)
    assert observer.fit_report.num_samples == 11 < 40
    assert observer.fit_report.objective < 1e-18


def test_project_enforces_the_norm_ball(noisy_small_problem):
    system, states, inputs, images = noisy_small_problem
    observer = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double().fit(states, inputs, images)
    gain = system.K
    observer.project_(0.4, gain=gain)
    assert float(torch.linalg.matrix_norm(observer.internal_dynamics(gain), ord=2)) <= 0.4 + 1e-12
    weight = torch.diag(torch.tensor([1.0, 4.0, 9.0], dtype=torch.float64))
    observer.project_(0.3, gain=gain, weight=weight)
    scaled = torch.diag(weight.diag().sqrt()) @ observer.internal_dynamics(gain) @ torch.diag(weight.diag().rsqrt())
    assert float(torch.linalg.matrix_norm(scaled, ord=2)) <= 0.3 + 1e-12


def test_gradient_training_runs_from_construction(sketch_data):
    estimates, images = sketch_data
    observer = LinearObserver(state_dim=4, obs_dim=images.shape[-1])
    optimiser = torch.optim.Adam(observer.parameters(), lr=1e-2)
    x, y, target = estimates[:, :-1].float(), images[:, 1:].float(), estimates[:, 1:].float()
    losses = []
    for _ in range(30):
        optimiser.zero_grad()
        loss = (observer(x.reshape(-1, 4), None, y.reshape(-1, y.shape[-1])) - target.reshape(-1, 4)).square().sum()
        loss.backward()
        optimiser.step()
        observer.project_(1.0)
        losses.append(float(loss))
    assert losses[-1] < 0.5 * losses[0]
    assert float(torch.linalg.matrix_norm(observer.A.detach(), ord=2)) <= 1.0 + 1e-6


@pytest.mark.parametrize("chunk_bytes", [1, 2 << 20])  # one trajectory per chunk, and all at once
def test_varying_pixels_matches_numpy_max_and_min(chunk_bytes):
    generator = torch.Generator().manual_seed(3)
    images = torch.zeros(4, 6, 9)
    images[..., 1] = torch.rand(4, 6, generator=generator)  # varies everywhere
    images[..., 2] = torch.arange(4.0)[:, None]  # constant in each trajectory, not across them
    images[2, 3, 3] = 1e-40  # a subnormal step from 0 is still a change
    images[..., 4] = 0.7  # constant and nonzero
    images[..., 5] = 3e38  # a difference that overflows float32 ...
    images[1, 2, 5] = -3e38  # ... falls back to the exact max and min
    images[..., 6] = -2.5
    images[3, 5, 6] = -2.5000002  # the last frame of the last trajectory
    frames = images.numpy().reshape(-1, 9)
    expected = frames.max(axis=0) != frames.min(axis=0)
    np.testing.assert_array_equal(varying_pixels(images, chunk_bytes=chunk_bytes).numpy(), expected)
    assert expected.tolist() == [False, True, True, True, False, True, True, False, False]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_varying_pixels_sees_non_finite_values(value):
    images = torch.zeros(3, 4, 5)
    images[2, 1, 4] = value
    assert varying_pixels(images, chunk_bytes=1) is None


def test_varying_pixels_of_uint8_codes_matches_numpy():
    generator = torch.Generator().manual_seed(5)
    codes = torch.randint(0, 256, (3, 5, 8), generator=generator, dtype=torch.uint8)
    codes[..., 2] = 200  # constant
    codes[..., 3] = 0
    codes[2, 4, 3] = 255  # 255 - 0 wraps nowhere near 0 ...
    codes[..., 4] = 1
    codes[0, 0, 4] = 0  # ... and neither does 1 - 0 against the reference frame
    frames = codes.numpy().reshape(-1, 8)
    expected = frames.max(axis=0) != frames.min(axis=0)
    for chunk_bytes in (1, 1 << 20):
        np.testing.assert_array_equal(varying_pixels(codes, chunk_bytes=chunk_bytes).numpy(), expected)
    assert not expected[2] and expected[3] and expected[4]


@pytest.mark.parametrize("options", [dict(solver="lstsq", ridge=1e-3), dict(l1=1e-3, max_norm=1.0)])
def test_uint8_images_fit_as_code_over_255(sketch_data, options):
    estimates, images = sketch_data
    codes = (images * 255).round().to(torch.uint8)
    intensities = codes.double() / 255
    from_codes = LinearObserver(state_dim=4, obs_dim=codes.shape[-1]).double().fit(estimates, None, codes, **options)
    from_floats = LinearObserver(state_dim=4, obs_dim=codes.shape[-1]).double().fit(estimates, None, intensities,
                                                                                    **options)
    report, reference = from_codes.fit_report, from_floats.fit_report
    assert report.kept_pixels == reference.kept_pixels
    assert report.objective == pytest.approx(reference.objective, rel=1e-9)
    for name in ("A", "L", "d"):
        torch.testing.assert_close(getattr(from_codes, name), getattr(from_floats, name), rtol=1e-6, atol=1e-9)
    x0 = estimates[:, 0]
    torch.testing.assert_close(from_codes.rollout(x0, None, codes), from_codes.rollout(x0, None, intensities),
                               rtol=0, atol=0)


def test_numpy_arrays_are_taken_wherever_tensors_are(known_system, known_data):
    import numpy as np

    from p2t_torch import OutputFeedbackPolicy, certify

    states, inputs, images, _ = known_data
    with_tensors = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    with_numpy = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double()
    with_numpy.fit(states.numpy(), inputs.numpy(), images.numpy(), ridge=0.1, max_norm=5.0, gain=known_system.K.numpy())
    reference = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double()
    reference.fit(states, inputs, images, ridge=0.1, max_norm=5.0, gain=known_system.K)
    assert torch.equal(with_numpy.L, reference.L)
    rolled = with_tensors.rollout(states[:, 0].numpy(), inputs.numpy(), images.numpy())
    assert torch.equal(rolled, with_tensors.rollout(states[:, 0], inputs, images))
    radius = certify(with_tensors, known_system.K).spectral_radius
    assert certify(with_tensors, known_system.K.numpy()).spectral_radius == radius
    from_numpy, from_tensors = (OutputFeedbackPolicy(with_tensors, gain) for gain in (known_system.K.numpy(),
                                                                                       known_system.K))
    from_numpy.reset(np.zeros((2, 4)))
    from_tensors.reset(torch.zeros(2, 4, dtype=torch.float64))
    assert torch.equal(from_numpy.step(images[:2, 1].numpy()), from_tensors.step(images[:2, 1]))


def test_a_ball_without_a_weight_is_the_plain_ball(noisy_small_problem):
    """``max_norm`` with ``weight=None`` takes ``P = I`` (the documented default): the fit equals ``weight=I``'s."""
    _, states, inputs, images = noisy_small_problem
    fits = []
    for weight in (None, torch.eye(states.shape[-1], dtype=torch.float64)):
        observer = LinearObserver(state_dim=states.shape[-1], obs_dim=images.shape[-1],
                                  input_dim=inputs.shape[-1]).double()
        observer.fit(states, inputs, images, ridge=0.1, max_norm=0.5, gain=torch.zeros(inputs.shape[-1],
                                                                                       states.shape[-1]),
                     weight=weight)
        fits.append(observer)
    free = LinearObserver(state_dim=states.shape[-1], obs_dim=images.shape[-1], input_dim=inputs.shape[-1]).double()
    free.fit(states, inputs, images, ridge=0.1)
    assert fits[0].fit_report.spectral_norm <= 0.5 + 1e-6 < free.fit_report.spectral_norm  # the ball binds
    for name in "ABLd":
        torch.testing.assert_close(getattr(fits[0], name), getattr(fits[1], name), rtol=1e-9, atol=1e-9, msg=name)
