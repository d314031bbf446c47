"""Marginalised disturbances: the expected Gram against Monte Carlo (the occlusion drawn by envs.image_ops,
an independent implementation), zero strength equal to the clean fit, the robust fit against a direct
solve of its normal equations, and bad input named."""

import numpy as np
import pytest
import torch
from p2t.envs.image_ops import Occlusion

from p2t_torch import LinearObserver
from p2t_torch.errors import OptionError
from p2t_torch.robust import (
    DropoutModel,
    NoiseModel,
    OcclusionModel,
    check_disturbances,
    expected_moments,
    pixel_positions,
)

HEIGHT, WIDTH, FRAMES = 6, 8, 5


def _frames(seed=0):
    return np.random.default_rng(seed).integers(30, 226, (FRAMES, HEIGHT, WIDTH), dtype=np.uint8)


def _positions():
    return pixel_positions(torch.arange(HEIGHT * WIDTH), WIDTH)


def _sampled_moments(draw, frames, copies=6000):
    """Mean of ``ỹ`` and of ``Ỹᵀ Ỹ`` over ``copies`` draws, and the standard error of the Gram's entries."""
    grams, means = [], []
    for copy in range(copies):
        disturbed = draw(copy).reshape(FRAMES, -1)
        grams.append(disturbed.T @ disturbed)
        means.append(disturbed)
    grams, means = np.stack(grams), np.stack(means)
    return means.mean(0), grams.mean(0), grams.std(0) / np.sqrt(copies)


def _expected_gram(model, frames):
    values = torch.from_numpy(frames.reshape(FRAMES, -1)).double() / 255
    mean, penalty = expected_moments(values, _positions(), [model])
    return mean.numpy(), (mean.mT @ mean + penalty).numpy()


def test_the_occlusion_gram_is_the_mean_of_envs_image_ops_draws():
    frames = _frames()
    model = OcclusionModel(area=0.2, height=HEIGHT, width=WIDTH, value=10)
    operation = Occlusion(area=0.2, value=10)
    rng = np.random.default_rng(1)

    def draw(copy):  # one placement per frame, as the model's expectation per sample
        return np.stack([operation.apply(frame, operation.reset(rng, frame.shape), rng) for frame in frames]) / 255

    sampled_mean, sampled_gram, error = _sampled_moments(draw, frames)
    mean, gram = _expected_gram(model, frames)
    assert model.patch == (3, 4)  # round(sqrt(0.2) * 6), round(sqrt(0.2) * 8), as envs.image_ops draws it
    assert np.abs(sampled_mean - mean).max() < 0.02
    assert (np.abs(sampled_gram - gram) <= 5 * error + 1e-12).all()


@pytest.mark.parametrize("model", [NoiseModel(std=20.0), DropoutModel(rate=0.3, value=200),
                                   DropoutModel(rate=0.3, value=200, probability=0.4),
                                   OcclusionModel(area=0.2, height=HEIGHT, width=WIDTH, value=90, probability=0.3)])
def test_noise_dropout_and_partial_occlusion_grams_are_the_mean_of_sampled_grams(model):
    frames = _frames()
    values = torch.from_numpy(frames.reshape(FRAMES, -1)).double() / 255
    generator = torch.Generator().manual_seed(2)
    sampled_mean, sampled_gram, error = _sampled_moments(
        lambda copy: model.sample(values, _positions(), generator).numpy(), frames)
    mean, gram = _expected_gram(model, frames)
    assert np.abs(sampled_mean - mean).max() < 0.02
    assert (np.abs(sampled_gram - gram) <= 5 * error + 1e-12).all()


def _fit_data(seed=0):
    generator = torch.Generator().manual_seed(seed)
    states = torch.randn(4, 12, 2, generator=generator, dtype=torch.float64)
    inputs = torch.randn(4, 11, 1, generator=generator, dtype=torch.float64)
    images = torch.randint(0, 256, (4, 12, HEIGHT * WIDTH), generator=generator, dtype=torch.uint8)
    return states, inputs, images


@pytest.mark.parametrize("disturbances", [[NoiseModel(0.0)], [DropoutModel(0.0)],
                                          [OcclusionModel(0.0, HEIGHT, WIDTH)], []])
def test_zero_strength_is_the_clean_fit_exactly(disturbances):
    data = _fit_data()
    clean = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(*data, ridge=0.1)
    robust = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(
        *data, ridge=0.1, disturbances=disturbances)
    for name in ("A", "B", "L", "d"):
        assert torch.equal(getattr(clean, name), getattr(robust, name)), name


def test_noise_is_a_ridge_and_occlusion_solves_its_expected_normal_equations():
    states, inputs, images = _fit_data()
    samples = 4 * 11
    noisy = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(
        states, inputs, images, ridge=0.1, disturbances=[NoiseModel(std=12.0)])
    ridged = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(
        states, inputs, images, ridge=0.1 + samples * (12.0 / 255) ** 2)
    torch.testing.assert_close(noisy.L, ridged.L, rtol=1e-10, atol=1e-12)

    model = OcclusionModel(area=0.15, height=HEIGHT, width=WIDTH, value=0)
    robust = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(
        states, inputs, images, ridge=0.1, disturbances=[model, NoiseModel(std=5.0)])
    # the direct solve, in numpy: [x, u, ȳ, 1] θᵀ ≈ x_next with tr(L (R + (ridge + N σ²) I) Lᵀ)
    values = images[:, 1:].reshape(samples, -1).double() / 255
    mean, penalty = expected_moments(values, _positions(), [model, NoiseModel(std=5.0)])
    design = np.hstack([states[:, :-1].reshape(samples, 2).numpy(), inputs.reshape(samples, 1).numpy(),
                        mean.numpy(), np.ones((samples, 1))])
    regulariser = np.zeros((design.shape[1],) * 2)
    regulariser[3:-1, 3:-1] = penalty.numpy() + 0.1 * np.eye(HEIGHT * WIDTH)
    theta = np.linalg.solve(design.T @ design + regulariser, design.T @ states[:, 1:].reshape(samples, 2).numpy()).T
    np.testing.assert_allclose(robust.L.detach().numpy(), theta[:, 3:-1], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(robust.A.detach().numpy(), theta[:, :2], rtol=1e-7, atol=1e-9)


def test_bad_disturbances_are_named():
    with pytest.raises(OptionError, match="std: expected a noise level >= 0"):
        NoiseModel(std=-1.0)
    with pytest.raises(OptionError, match=r"area: expected an occluded fraction in \[0, 1\)"):
        OcclusionModel(area=1.0, height=HEIGHT, width=WIDTH)
    with pytest.raises(OptionError, match=r"rate: expected a dropout probability in \[0, 1\)"):
        DropoutModel(rate=1.0)
    with pytest.raises(OptionError, match="size: a 7x2 patch does not fit the 6x8 frame"):
        OcclusionModel(area=0.1, height=HEIGHT, width=WIDTH, size=(7, 2))
    with pytest.raises(OptionError, match="disturbances: unknown disturbance 'blur'"):
        check_disturbances(["blur"])
    with pytest.raises(OptionError, match="disturbances: at most one mask model"):
        check_disturbances([DropoutModel(0.1), OcclusionModel(0.1, HEIGHT, WIDTH)])
    states, inputs, images = _fit_data()
    observer = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1)
    with pytest.raises(OptionError, match="disturbances: the occlusion's 5x8 frame has 40 pixels"):
        observer.fit(states, inputs, images, disturbances=[OcclusionModel(0.1, 5, 8)])
    with pytest.raises(OptionError, match="disturbances: the marginalised .* closed form only"):
        observer.fit(states, inputs, images, l1=0.1, disturbances=[DropoutModel(0.1)])
