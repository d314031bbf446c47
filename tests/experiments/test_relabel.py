"""Relabelled transitions: the originals as recorded, exact copies without noise, the filter's pull with it."""

import math

import numpy as np
import pytest
import torch
from p2t.experiments.swingup.relabel import relabelled_transitions
from p2t.experiments.swingup.run import SwingUpConfig, collect_demonstrations, load_or_plan_reference

from p2t_torch.errors import OptionError


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    config = SwingUpConfig.preset("tiny")
    out = tmp_path_factory.mktemp("relabel")
    reference = load_or_plan_reference(config, out)
    return config, reference, collect_demonstrations(config, reference, out, progress=False)


def transitions(tiny, draws, noise, seed=0):
    config, reference, demos = tiny
    return relabelled_transitions(demos, reference, draws=draws, noise=noise, seed=seed,
                                  substeps=config.env_config().substeps)


def test_the_originals_come_first_and_noiseless_copies_equal_them(tiny):
    _, _, demos = tiny
    states, inputs, images = transitions(tiny, draws=2, noise=[0.0] * 4)
    batch, horizon, n = demos.estimates.shape
    count = batch * (horizon - 1)
    assert states.shape == (3 * count, 2, n) and inputs.shape == (3 * count, 1, 1)
    assert images.shape == (3 * count, 2, demos.images.shape[2] * demos.images.shape[3])
    assert images.dtype == torch.uint8
    np.testing.assert_array_equal(states[:count, 0].numpy(), demos.estimates[:, :-1].reshape(-1, n))
    np.testing.assert_array_equal(states[:count, 1].numpy(), demos.estimates[:, 1:].reshape(-1, n))
    np.testing.assert_array_equal(images[:count, 1].numpy(), demos.observation_codes()[:, 1:].reshape(count, -1))
    for copy in (1, 2):  # the filter from the recorded prior and covariance gives the recorded next estimate
        rows = slice(copy * count, (copy + 1) * count)
        torch.testing.assert_close(states[rows], states[:count], rtol=0, atol=1e-9)
        assert torch.equal(images[rows], images[:count]) and torch.equal(inputs[rows], inputs[:count])


def test_the_teachers_filter_pulls_a_perturbed_position_back(tiny):
    _, _, demos = tiny
    states, _, _ = transitions(tiny, draws=1, noise=[0.05, 0.05, 0.0, 0.0], seed=3)
    count = states.shape[0] // 2
    prior_error = states[count:, 0, :2] - states[:count, 0, :2]
    after = states[count:, 1, :2] - states[:count, 1, :2]
    assert float(prior_error.abs().mean()) > 0.03
    # encoders read x and θ to a fraction of a degree: one update removes most of a 5 cm / 3° error
    assert float(after.abs().mean()) < 0.3 * float(prior_error.abs().mean())
    again, _, _ = transitions(tiny, draws=1, noise=[0.05, 0.05, 0.0, 0.0], seed=3)
    assert torch.equal(again, states)


def test_bad_draws_noise_and_foreign_demonstrations_are_refused(tiny):
    config, reference, demos = tiny
    with pytest.raises(OptionError, match="draws: expected a whole number >= 0"):
        transitions(tiny, draws=-1, noise=[0.0] * 4)
    with pytest.raises(OptionError, match="noise: expected 4 finite standard deviations"):
        transitions(tiny, draws=1, noise=[0.0, math.nan, 0.0, 0.0])
    with pytest.raises(OptionError, match="noise: expected 4"):
        transitions(tiny, draws=1, noise=[0.1])
    foreign = demos.select(range(len(demos)))
    foreign.estimates[:, 3:] += 0.01
    with pytest.raises(OptionError, match="demos: the teacher's filter does not reproduce"):
        relabelled_transitions(foreign, reference, draws=1, noise=[0.0] * 4, seed=0,
                               substeps=config.env_config().substeps)
