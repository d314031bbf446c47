"""The paper's score on hand-made trajectories; seeded initial boxes."""

import math

import numpy as np
import pytest
from p2t.envs.initial_states import PAPER_BOX, balance_box, box_corners, draw_initial_states
from p2t.envs.scoring import outside_limits, score

from p2t_torch.errors import OptionError, ShapeError


def constant(state, horizon=100):
    return np.tile(np.asarray(state, dtype=float), (horizon, 1))


def test_score_by_hand():
    upright = constant([0.1, math.radians(1.0), 0.0, 0.0])
    tilted = constant([0.1, math.radians(3.0), 0.0, 0.0])
    far = constant([0.6, 0.0, 0.0, 0.0])  # beyond l/2 = 0.5
    states = np.stack([upright, tilted, far])
    result = score(states, np.array([100, 100, 100]), horizon=100)
    assert result.success.tolist() == [True, False, False]
    np.testing.assert_allclose(result.error, [math.hypot(0.1, math.radians(1.0)), math.hypot(0.1, math.radians(3.0)),
                                              0.6])
    assert result.summary()["successes"] == 1 and result.summary()["success_rate"] == pytest.approx(1 / 3)


def test_only_the_last_30_states_count_and_a_stopped_rollout_fails():
    states = constant([0.4, 0.0, 0.0, 0.0])
    states[-30:, 0] = 0.0  # wandered, then settled: judged on the last 30
    stopped = constant([0.0, 0.0, 0.0, 0.0])
    result = score(np.stack([states, stopped]), np.array([100, 60]), horizon=100)
    assert result.success.tolist() == [True, False]
    assert result.final_mean[0, 0] == 0.0


def test_limits():
    assert outside_limits(np.array([[0.51, 0, 0, 0], [0, math.radians(31), 0, 0], [0.49, 0.5, 9, 9]])).tolist() == [
        True, True, False]


def test_score_bad_shapes():
    with pytest.raises(ShapeError, match=r"states: expected shape \(B, T, 4\)"):
        score(np.zeros((3, 100)), np.array([100, 100, 100]), horizon=100)
    with pytest.raises(ShapeError, match=r"steps: expected shape \(2,\)"):
        score(np.zeros((2, 100, 4)), np.array([100]), horizon=100)


def test_initial_states_are_seeded_and_inside_their_box():
    a, b = draw_initial_states(50, seed=3), draw_initial_states(50, seed=3)
    np.testing.assert_array_equal(a, b)
    assert (np.abs(a) <= balance_box()).all() and not np.array_equal(a, draw_initial_states(50, seed=4))
    np.testing.assert_allclose(PAPER_BOX, [1 / 3, math.radians(15), 0.05, math.radians(5)])
    hanging = draw_initial_states(20, seed=0, task="swingup")
    assert (np.abs(hanging[:, 1] - math.pi) <= math.radians(5)).all()
    corners = box_corners(balance_box(1.0))
    assert corners.shape == (16, 4) and len({tuple(c) for c in corners}) == 16
    with pytest.raises(OptionError, match=r"scale: expected a number in \(0, 10\]"):
        balance_box(-1.0)
    with pytest.raises(OptionError, match="task: unknown option 'spin'"):
        draw_initial_states(3, 0, task="spin")
