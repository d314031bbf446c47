"""DAgger's pieces by hand: windows that keep every transition once, the rows it learns from, its seeds."""

import numpy as np
import pytest
import torch
from p2t.experiments.swingup.dagger import dagger_starts, learnable_lengths, transition_windows
from p2t.experiments.swingup.run import SwingUpConfig, hanging_starts

from p2t_torch import LinearObserver
from p2t_torch.errors import OptionError


def test_windows_keep_every_transition_once():
    rng = np.random.default_rng(0)
    states, inputs = rng.normal(size=(2, 8, 4)), rng.normal(size=(2, 7, 1))
    images = rng.integers(0, 256, size=(2, 8, 6), dtype=np.uint8)
    s, u, y = transition_windows(states, inputs, images, lengths=[7, 4], window=3)
    assert s.shape == (3, 4, 4) and u.shape == (3, 3, 1) and y.shape == (3, 4, 6)
    np.testing.assert_array_equal(s[1], states[0, 3:7])  # the second window starts at the first one's end
    np.testing.assert_array_equal(u[2], inputs[1, 0:3])
    # a fit on the windows equals a fit on the whole trajectory they cover
    whole = LinearObserver(state_dim=4, obs_dim=6, input_dim=1).double()
    whole.fit(torch.from_numpy(states[:1, :7]), torch.from_numpy(inputs[:1, :6]), torch.from_numpy(images[:1, :7]),
              ridge=1e-3)
    windowed = LinearObserver(state_dim=4, obs_dim=6, input_dim=1).double()
    windowed.fit(torch.from_numpy(s[:2]), torch.from_numpy(u[:2]), torch.from_numpy(y[:2]), ridge=1e-3)
    for name in ("A", "B", "L", "d"):
        torch.testing.assert_close(getattr(windowed, name), getattr(whole, name))
    with pytest.raises(OptionError, match="lengths"):
        transition_windows(states, inputs, images, lengths=[3, 3], window=3)


def test_rows_end_where_the_pole_leaves_the_region_after_the_swing():
    states = np.zeros((3, 10, 4))
    states[:, :4, 1] = 3.0  # the swing itself is always learned from
    states[1, 6:, 1] = 0.7  # lost after the reference
    states[2, 8, 1] = -0.9
    lengths = learnable_lengths(states, steps=np.array([10, 10, 5]), reference_steps=3, region=0.6)
    np.testing.assert_array_equal(lengths, [10, 6, 5])  # the last one stopped (off the rail) at 5


def test_rounds_draw_their_own_starts_and_seeds():
    config = SwingUpConfig(dagger_rollouts=5, start_noise=1.0)
    first, seeds = dagger_starts(config, 0)
    again, same = dagger_starts(config, 0)
    second, other = dagger_starts(config, 1)
    np.testing.assert_array_equal(first, again)
    assert seeds == same and not set(seeds) & set(other) and not np.array_equal(first, second)
    used = {s for purpose in ("train", "design", "test") for s in hanging_starts(config, purpose, 100)[1]}
    assert not used & (set(seeds) | set(other))
    exact, _ = dagger_starts(SwingUpConfig(dagger_rollouts=2), 3)
    np.testing.assert_array_equal(exact, np.tile([0.0, np.pi, 0.0, 0.0], (2, 1)))


@pytest.mark.parametrize(("changes", "match"), [
    ({"dagger_rounds": -1}, "dagger_rounds"), ({"dagger_rollouts": 0}, "dagger_rollouts"),
    ({"dagger_rollouts": 1001}, "dagger_rollouts"), ({"dagger_region": 0.0}, "dagger_region"),
])
def test_bad_dagger_settings_name_the_field(changes, match):
    with pytest.raises(OptionError, match=match):
        SwingUpConfig(**changes)
