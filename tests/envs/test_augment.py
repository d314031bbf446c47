"""Sampled augmentation: deterministic for a seed, the demonstrations untouched, and its fit converging to
the marginalised (closed-form) fit as the copies grow."""

import numpy as np
import pytest
import torch
from p2t.envs.augment import Augmentation
from p2t.envs.image_ops import Occlusion, PixelNoise

from p2t_torch import LinearObserver
from p2t_torch.errors import OptionError
from p2t_torch.robust import OcclusionModel

HEIGHT, WIDTH = 6, 8


def _data(seed=0):
    rng = np.random.default_rng(seed)
    states = rng.standard_normal((4, 12, 2))
    inputs = rng.standard_normal((4, 11, 1))
    frames = rng.integers(30, 226, (4, 12, HEIGHT, WIDTH), dtype=np.uint8)
    return states, inputs, frames


def test_copies_are_deterministic_and_leave_the_demonstrations_alone():
    _, _, frames = _data()
    before = frames.copy()
    augmentation = Augmentation((Occlusion(0.2), PixelNoise(5.0)), copies=3, seed=7)
    first, again = augmentation.images(frames), augmentation.images(frames)
    assert first.shape == (12, 12, HEIGHT, WIDTH) and np.array_equal(first, again)
    assert np.array_equal(frames, before)
    assert not np.array_equal(first, Augmentation((Occlusion(0.2), PixelNoise(5.0)), copies=3, seed=8).images(frames))
    assert augmentation.spec()["copies"] == 3 and augmentation.spec()["seed"] == 7
    assert augmentation.repeat(np.arange(4)).tolist() == [0, 1, 2, 3] * 3


def test_the_sampled_fit_converges_to_the_marginalised_fit():
    states, inputs, frames = _data()
    flat = lambda images: torch.from_numpy(images.reshape(*images.shape[:2], -1))  # noqa: E731
    marginal = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(
        states, inputs, flat(frames), ridge=0.1, disturbances=[OcclusionModel(0.2, HEIGHT, WIDTH)])
    gaps = []
    for copies in (10, 300):
        augmentation = Augmentation((Occlusion(0.2),), copies=copies, seed=1)
        sampled = LinearObserver(state_dim=2, obs_dim=HEIGHT * WIDTH, input_dim=1).double().fit(
            augmentation.repeat(states), augmentation.repeat(inputs), flat(augmentation.images(frames)),
            ridge=0.1 * copies)  # the sum over copies weighs the data ``copies`` times
        gaps.append(float((sampled.L - marginal.L).norm() / marginal.L.norm()))
    assert gaps[1] < 0.1 and gaps[1] < gaps[0] / 2  # Monte Carlo error shrinking like 1/sqrt(copies)


def test_bad_augmentations_are_named():
    with pytest.raises(OptionError, match="ops: an augmentation needs at least one image operation"):
        Augmentation((), copies=2)
    with pytest.raises(OptionError, match="copies: expected an int >= 1"):
        Augmentation((Occlusion(0.1),), copies=0)
    with pytest.raises(OptionError, match="ops: expected image operations from envs.image_ops"):
        Augmentation(("occlusion",), copies=1)
    with pytest.raises(OptionError, match="frames: expected uint8"):
        Augmentation((Occlusion(0.1),), copies=1).images(np.zeros((2, 3, 4, 5)))
