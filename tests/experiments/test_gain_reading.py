"""Choosing the sparsest observer within a margin, and where gains sit (pole, cart, static), by hand."""

import numpy as np
import pytest
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.gain_reading import gain_shares, pixel_roles
from p2t.experiments.sweep.run import pick_candidate

from p2t_torch.errors import OptionError


def candidate(rate, error, nonzeros, l1=0.0):
    return {"success_rate": rate, "error_median": error, "nonzeros": nonzeros, "l1": l1}


def test_best_and_sparsest_within_the_margin():
    candidates = [candidate(1.0, 0.05, 20000, 0.0), candidate(0.95, 0.04, 3000, 1e-4),
                  candidate(0.95, 0.03, 1500, 1e-3), candidate(0.80, 0.02, 100, 1e-2)]
    assert pick_candidate(candidates, "best") == 0
    assert pick_candidate(candidates, "sparsest", 0.05) == 2  # 100 gains are 20 points below the best
    assert pick_candidate(candidates, "sparsest", 0.0) == 0
    assert pick_candidate(candidates, "sparsest", 0.2) == 3
    tied = [candidate(0.9, 0.03, 50, 1e-3), candidate(0.9, 0.05, 50, 1e-4)]
    assert pick_candidate(tied, "sparsest", 0.0) == 1  # equal sparsity: the smaller l1


def test_best_breaks_ties_on_the_smaller_l1_not_on_the_error_median():
    tied = [candidate(1.0, 0.0697, 956, 1e-3), candidate(1.0, 0.0725, 8544, 0.0), candidate(0.95, 0.01, 7489, 1e-5)]
    assert pick_candidate(tied, "best") == 1  # the 80-demonstration tie that chose 1e-3 on its median
    assert pick_candidate(tied, "sparsest", 0.0) == 0


def fake_render(state):
    """A 1x6 strip: a cart of two pixels at ``x`` (in pixels), a pole pixel beside it that lights when tilted."""
    frame = np.zeros((1, 6))
    left = int(round(state[0]))
    frame[0, left:left + 2] = 200.0
    if abs(state[1]) > 0.05:
        frame[0, 5] = 200.0 if state[1] > 0 else 100.0
    return frame


def test_pixel_roles_and_gain_shares_by_hand():
    states = np.array([[0.0, 0.1, 0, 0], [1.0, -0.2, 0, 0]])
    roles = pixel_roles(fake_render, states, grid=2)
    np.testing.assert_array_equal(roles, [1, 0, 1, 0, 0, 2])  # the cart at 0-1 or 1-2: pixels 0 and 2 change
    shares = gain_shares(np.array([[1.0, -3.0, 0.0, 4.0, 0.0, 2.0], np.zeros(6)]), roles)
    assert shares["x"] == pytest.approx({"static": 0.7, "cart": 0.1, "pole": 0.2})
    assert shares["θ"] == {"static": 0.0, "cart": 0.0, "pole": 0.0}  # no gains at all
    with pytest.raises(OptionError, match="states"):
        pixel_roles(fake_render, np.full((2, 4), np.nan))
    with pytest.raises(OptionError, match="gain_l"):
        gain_shares(np.ones((4, 3)), roles)


@pytest.mark.parametrize(("changes", "match"), [({"selection": "densest"}, "selection"),
                                                ({"sparsity_margin": -0.1}, "sparsity_margin"),
                                                ({"sparsity_margin": 2.0}, "sparsity_margin")])
def test_bad_selection_settings_name_the_field(changes, match):
    with pytest.raises(OptionError, match=match):
        ExperimentConfig(**changes)


def test_full_box_preset_and_demonstrations_within_the_limits():
    from p2t.experiments.sweep.run import demos_within_limits

    from tests.experiments.test_pipeline import fake_demos

    full = ExperimentConfig.preset("full-box")
    assert full.box_scale == 1.0 and ExperimentConfig.preset("paper").box_scale == 0.6 and not full.robustness
    demos = fake_demos(batch=3, horizon=4)
    demos.true_states[:] = 0.0
    demos.true_states[1, 2, 0] = 0.6  # the cart beyond 0.5 m
    demos.true_states[2, 3, 1] = -0.6  # the pole beyond 30°
    np.testing.assert_array_equal(demos_within_limits(demos), [True, False, False])


def test_the_noise_robust_sweep_fit_is_the_ridge_n_sigma_squared():
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig
    from p2t.experiments.balance.pipeline import fit_student, teacher_gain

    from p2t_torch.robust import NoiseModel
    from tests.experiments.test_pipeline import fake_demos

    assert ExperimentConfig().disturbances() is None
    assert ExperimentConfig(noise_std=1.0).disturbances() == [NoiseModel(1.0)]
    with pytest.raises(OptionError, match="noise_std"):
        ExperimentConfig(noise_std=-1.0)
    demos, gain = fake_demos(batch=3, horizon=6), teacher_gain(PixelCartPoleConfig(height=4, width=5))
    samples = 3 * 5
    robust = fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain,
                         disturbances=ExperimentConfig(noise_std=2.0).disturbances())
    ridged = fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2 + samples * (2.0 / 255) ** 2,
                         form="unfolded", gain=gain)
    np.testing.assert_allclose(robust.observer.L.detach().numpy(), ridged.observer.L.detach().numpy(), rtol=1e-9,
                               atol=1e-12)
