"""Choosing the sparsest observer within a margin, and where gains sit (pole, cart, static), by hand."""

import numpy as np
import pytest

from p2t_torch.errors import OptionError
from train.config import ExperimentConfig
from train.gain_reading import gain_shares, pixel_roles
from train.sweep import pick_candidate


def candidate(rate, error, nonzeros):
    return {"success_rate": rate, "error_median": error, "nonzeros": nonzeros}


def test_best_and_sparsest_within_the_margin():
    candidates = [candidate(1.0, 0.05, 20000), candidate(0.95, 0.04, 3000), candidate(0.95, 0.03, 1500),
                  candidate(0.80, 0.02, 100)]
    assert pick_candidate(candidates, "best") == 0
    assert pick_candidate(candidates, "sparsest", 0.05) == 2  # 100 gains are 20 points below the best
    assert pick_candidate(candidates, "sparsest", 0.0) == 0
    assert pick_candidate(candidates, "sparsest", 0.2) == 3
    tied = [candidate(0.9, 0.05, 50), candidate(0.9, 0.03, 50)]
    assert pick_candidate(tied, "sparsest", 0.0) == 1  # equal sparsity: the lower median error
    assert pick_candidate([candidate(0.9, 0.05, 10), candidate(0.9, 0.05, 10)], "best") == 0  # full tie: first


def test_pixel_roles_and_gain_shares_by_hand():
    rng = np.random.default_rng(0)
    states = np.zeros((200, 4))
    states[:, 0], states[:, 1] = rng.normal(size=200), rng.normal(size=200)
    images = np.full((200, 2, 2), 100.0)
    images[:, 0, 0] += 30 * states[:, 0]  # a cart pixel
    images[:, 0, 1] += 30 * states[:, 1] + 5 * states[:, 0]  # a pole pixel (θ explains more)
    images[:, 1, 0] += 0.1 * states[:, 1]  # too little variation: static
    roles = pixel_roles(images, states)
    np.testing.assert_array_equal(roles, [1, 2, 0, 0])
    shares = gain_shares(np.array([[1.0, -3.0, 0.0, 4.0], [0.0, 0.0, 0.0, 0.0]]), roles)
    assert shares["x"] == pytest.approx({"static": 0.5, "cart": 0.125, "pole": 0.375})
    assert shares["θ"] == {"static": 0.0, "cart": 0.0, "pole": 0.0}  # no gains at all
    with pytest.raises(OptionError, match="states"):
        pixel_roles(images, states[:10])
    with pytest.raises(OptionError, match="gain_l"):
        gain_shares(np.ones((4, 3)), roles)


@pytest.mark.parametrize(("changes", "match"), [({"selection": "densest"}, "selection"),
                                                ({"sparsity_margin": -0.1}, "sparsity_margin"),
                                                ({"sparsity_margin": 2.0}, "sparsity_margin")])
def test_bad_selection_settings_name_the_field(changes, match):
    with pytest.raises(OptionError, match=match):
        ExperimentConfig(**changes)


def test_full_box_preset_and_demonstrations_within_the_limits():
    from tests.train.test_pipeline import fake_demos
    from train.sweep import demos_within_limits

    full = ExperimentConfig.preset("full-box")
    assert full.box_scale == 1.0 and ExperimentConfig.preset("paper").box_scale == 0.6 and not full.robustness
    demos = fake_demos(batch=3, horizon=4)
    demos.true_states[:] = 0.0
    demos.true_states[1, 2, 0] = 0.6  # the cart beyond 0.5 m
    demos.true_states[2, 3, 1] = -0.6  # the pole beyond 30°
    np.testing.assert_array_equal(demos_within_limits(demos), [True, False, False])
