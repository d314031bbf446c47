"""Batched closed loops: the teacher holds the pole from encoders; early stops; recorded frames."""

import math

import numpy as np
import pytest
import torch
from p2t.envs.closed_loop import run_closed_loop
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.envs.teachers import lqg_teacher

from p2t_torch.errors import OptionError

CONFIG = PixelCartPoleConfig(height=12, width=16)


def test_teacher_holds_and_a_start_outside_the_limits_stops_at_once():
    starts = np.array([[0.1, 0.05, 0.0, 0.0], [-0.1, -0.05, 0.02, 0.0], [0.0, math.radians(40), 0.0, 0.0]])
    result = run_closed_loop(lqg_teacher(), starts, [0, 1, 2], config=CONFIG, horizon=181, observe="encoders",
                             record_images=True)
    assert result.steps.tolist() == [181, 181, 1]
    assert result.score.success.tolist() == [True, True, False]
    assert result.images.shape == (3, 181, 12, 16)
    assert (result.states[2] == result.states[2, 0]).all()  # frozen after the stop
    again = run_closed_loop(lqg_teacher(), starts[:2], [0, 1], config=CONFIG, horizon=181, observe="encoders")
    # Seeded and batch-independent. Not to the last bit: a batch of 2 and one of 3 may take different BLAS
    # kernels (seen with MKL capped to AVX2: 1e-15 a step, grown to 1e-11 over 181 closed-loop steps).
    np.testing.assert_allclose(again.states, result.states[:2], rtol=0, atol=1e-8)


def test_bad_arguments():
    with pytest.raises(OptionError, match=r"initial_states: expected shape \(B, 4\) with one seed each"):
        run_closed_loop(lqg_teacher(), np.zeros((2, 4)), [0], config=CONFIG, horizon=40)
    with pytest.raises(OptionError, match="observe: unknown option 'lidar'"):
        run_closed_loop(lqg_teacher(), np.zeros((1, 4)), [0], config=CONFIG, horizon=40, observe="lidar")


def test_two_workers_give_the_same_rollouts():
    from p2t.envs.closed_loop import run_closed_loops

    starts = np.array([[0.1, 0.05, 0.0, 0.0], [-0.1, -0.05, 0.02, 0.0], [0.05, 0.02, 0.0, 0.01]])
    one = run_closed_loops(lqg_teacher(), starts, [4, 5, 6], config=CONFIG, horizon=61, observe="encoders")
    two = run_closed_loops(lqg_teacher(), starts, [4, 5, 6], config=CONFIG, horizon=61, observe="encoders", workers=2)
    # equal up to rounding: the batched filter's matrix products round differently for other batch sizes
    np.testing.assert_allclose(one.states, two.states, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(one.score.success, two.score.success)


class GradientProbe(torch.nn.Module):
    """A policy with a trainable weight that pushes 1 N while autograd is recording, and 0 N otherwise."""

    def __init__(self):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))

    def reset(self, initial_estimate):
        return self.step(initial_estimate)

    def step(self, observation):
        push = 1.0 if torch.is_grad_enabled() else 0.0
        return (push + 0.0 * self.weight).expand(observation.shape[0], 1)


def test_worker_processes_run_the_policy_without_autograd():
    from p2t.envs.closed_loop import run_closed_loops

    starts = np.array([[0.1, 0.05, 0.0, 0.0], [-0.1, -0.05, 0.02, 0.0]])
    loops = run_closed_loops(GradientProbe(), starts, [1, 2], config=CONFIG, horizon=31, observe="encoders",
                             workers=2)
    assert loops.forces.shape == (2, 30) and not loops.forces.any()  # a recorded graph would grow every step
