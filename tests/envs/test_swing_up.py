"""Swing-up pieces by hand: the score, the teacher's angle unwrapping, the reference file, closed-loop options."""

import functools
import math

import numpy as np
import pytest
import torch
from p2t.envs.closed_loop import run_closed_loop
from p2t.envs.scoring import RAIL_LIMIT, off_rail, score_swing_up, wrapped
from p2t.envs.swing_up import SwingUpReference
from p2t.envs.teachers import SwingUpRecipe, _unwrap, swing_up_teacher

from p2t_torch.errors import DatasetError, OptionError, ShapeError

f64 = dict(dtype=torch.float64)


def constant(state, horizon=60):
    return np.tile(np.asarray(state, dtype=float), (horizon, 1))


def small_reference(steps=4):
    """A made-up reference from hanging to upright (shapes and arithmetic only, not a plan)."""
    states = torch.zeros(steps + 1, 4, **f64)
    states[:, 1] = torch.linspace(math.pi, 0.0, steps + 1, **f64)
    return SwingUpReference(states=states, controls=torch.ones(steps, 1, **f64), gains=torch.zeros(steps, 1, 4, **f64),
                            final_gain=torch.tensor([[1.0, 2.0, 3.0, 4.0]], **f64), rate=30.0, planning_limit=8.0,
                            converged=True)


def test_swing_up_score_by_hand():
    reference = np.zeros((10, 4))
    upright = constant([0.1, math.radians(1.0), 0.0, 0.0])
    wrapped_near_pi = constant([0.0, math.pi - 1e-3, 0.0, 0.0])  # hanging: fails
    spinning = constant([0.0, 0.0, 0.0, 0.0])
    spinning[-30:, 1] = wrapped(np.linspace(0, 4 * math.pi, 30))  # mean near 0, but it spins: fails
    crossing = constant([0.0, 0.0, 0.0, 0.0])
    crossing[-30:, 1] = np.where(np.arange(30) % 2 == 0, math.radians(1.0), -math.radians(1.0))
    states = np.stack([upright, wrapped_near_pi, spinning, crossing])
    result = score_swing_up(states, np.full(4, 60), horizon=60, reference=reference, dt=0.1)
    assert result.success.tolist() == [True, False, False, True]
    assert result.time_to_upright[0] == 0.0 and math.isnan(result.time_to_upright[1])
    assert result.reached_upright.tolist() == [True, False, True, True]
    np.testing.assert_allclose(result.tracking_error[0], math.hypot(0.1, math.radians(1.0)))
    summary = result.summary()
    assert summary["successes"] == 2 and "tracking_error_median" in summary


def test_time_to_upright_counts_from_the_last_fall():
    states = constant([0.0, math.radians(5.0), 0.0, 0.0], horizon=60)
    states[:20, 1] = math.pi  # hanging for 2 s, then upright
    states[25, 1] = math.radians(40.0)  # one excursion beyond 30°: counted from after it
    result = score_swing_up(states[None], np.array([60]), horizon=60, reference=np.zeros((5, 4)), dt=0.1)
    assert result.time_to_upright[0] == pytest.approx(2.6)


def test_swing_up_score_refuses_a_bad_reference():
    with pytest.raises(ShapeError, match="reference"):
        score_swing_up(np.zeros((1, 40, 4)), np.array([40]), horizon=40, reference=np.zeros((5, 3)), dt=0.1)


def test_off_rail():
    assert off_rail(np.array([[RAIL_LIMIT, 0, 0, 0], [-RAIL_LIMIT, 0, 0, 0], [1.79, 3.0, 0, 0]])).tolist() == [
        True, True, False]


def test_unwrap_brings_an_angle_within_pi():
    angles = torch.tensor([-math.pi + 0.1, 0.2, math.pi - 0.1], **f64)
    near = torch.tensor([math.pi, 2 * math.pi, -math.pi], **f64)
    unwrapped = _unwrap(angles, near)
    assert (unwrapped - near).abs().max() <= math.pi
    torch.testing.assert_close(torch.remainder(unwrapped - angles, 2 * math.pi), torch.zeros(3, **f64), atol=1e-12,
                               rtol=0)


def test_teacher_starts_on_the_references_branch_and_hands_over_to_the_lqr():
    reference = small_reference()
    teacher = swing_up_teacher(reference)
    teacher.reset(torch.tensor([[0.0, -math.pi, 0.0, 0.0]], **f64))  # the encoders' wrapped hanging angle
    assert float(teacher.estimate[0, 1]) == pytest.approx(math.pi)
    for _ in range(reference.horizon):
        u = teacher.step(torch.tensor([[0.0, -math.pi + 0.01]], **f64))  # wrapped readings stay on the branch
    assert float(teacher.estimate[0, 1]) > 3.0
    expected = (-teacher.estimate @ reference.final_gain.mT).clamp(-10.0, 10.0)
    torch.testing.assert_close(u, expected)


def test_reference_file_round_trip_and_corrupt_file(tmp_path):
    reference = small_reference()
    loaded = SwingUpReference.load(reference.save(tmp_path / "ref.npz"))
    assert loaded.fingerprint() == reference.fingerprint() and loaded.converged and loaded.rate == 30.0
    (tmp_path / "bad.npz").write_bytes(b"not a file")
    with pytest.raises(DatasetError, match="reference"):
        SwingUpReference.load(tmp_path / "bad.npz")


def test_recipe_refuses_another_rate():
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig

    with pytest.raises(OptionError, match="control_rate"):
        SwingUpRecipe(small_reference()).build(PixelCartPoleConfig(task="swingup", control_rate=60.0))


def test_closed_loop_with_a_given_estimate_a_stop_rule_and_a_scorer():
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig

    class Push:  # a policy that pushes the cart to the rail's end
        def reset(self, x0):
            self.estimate = x0.clone()
            return torch.full((x0.shape[0], 1), 10.0, **f64)

        def step(self, observation):
            return torch.full((observation.shape[0], 1), 10.0, **f64)

    config = PixelCartPoleConfig(task="swingup", control_rate=30.0, physics_step=1 / 90, height=12, width=16)
    scorer = functools.partial(score_swing_up, reference=np.zeros((3, 4)), dt=1 / 30)
    given = np.array([0.0, math.pi, 0.0, 0.0])
    loop = run_closed_loop(Push(), np.array([[0.0, math.pi, 0.0, 0.0]]), [0], config=config, horizon=90,
                           observe="encoders", initial_estimate=given, outside=off_rail, scorer=scorer)
    np.testing.assert_allclose(loop.estimates[0, 0], given)
    assert loop.steps[0] < 90 and abs(loop.states[0, int(loop.steps[0]) - 1, 0]) >= RAIL_LIMIT - 1e-9
    assert not loop.score.success[0] and hasattr(loop.score, "tracking_error")
    with pytest.raises(OptionError, match="initial_estimate"):
        run_closed_loop(Push(), np.array([[0.0, math.pi, 0.0, 0.0]]), [0], config=config, horizon=5,
                        observe="encoders", initial_estimate=np.zeros(3))


def test_a_diverged_policy_ends_its_rollout_as_a_failure():
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig

    class Diverging:  # finite for one rollout, NaN for the other after two steps
        def reset(self, x0):
            self.count, self.estimate = 0, x0.clone()
            return torch.zeros(x0.shape[0], 1, **f64)

        def step(self, observation):
            self.count += 1
            u = torch.zeros(observation.shape[0], 1, **f64)
            if self.count >= 2:
                u[1] = math.nan
            return u

    config = PixelCartPoleConfig(height=12, width=16)
    loop = run_closed_loop(Diverging(), np.zeros((2, 4)), [0, 1], config=config, horizon=40, observe="encoders")
    assert loop.steps.tolist() == [40, 3] and loop.score.success.tolist() == [True, False]
    assert np.isfinite(loop.forces).all()


def test_excitation_only_after_the_reference_seeded_and_clipped():
    reference = small_reference()

    def commands(seed, excitation):
        teacher = swing_up_teacher(reference, excitation=excitation, seed=seed)
        out = [teacher.reset(torch.tensor([[0.0, math.pi, 0.0, 0.0]], **f64))]
        for _ in range(reference.horizon + 5):
            out.append(teacher.step(torch.tensor([[0.0, math.pi]], **f64)))
        return torch.cat(out)

    plain, noisy, again, other = commands(0, 0.0), commands(0, 50.0), commands(0, 50.0), commands(1, 50.0)
    steps = reference.horizon
    torch.testing.assert_close(noisy[:steps], plain[:steps])  # the reference part is untouched
    assert not torch.equal(noisy[steps:], plain[steps:]) and torch.equal(noisy, again)
    assert not torch.equal(noisy, other) and noisy.abs().max() <= 10.0
    with pytest.raises(OptionError, match="excitation"):
        swing_up_teacher(reference, excitation=-1.0)


def test_swing_excitation_along_the_reference_alone_and_in_the_recipe_identity():
    reference = small_reference()

    def commands(swing, hold=0.0):
        teacher = swing_up_teacher(reference, excitation=hold, swing_excitation=swing, seed=3)
        out = [teacher.reset(torch.tensor([[0.0, math.pi, 0.0, 0.0]], **f64))]
        for _ in range(reference.horizon + 5):
            out.append(teacher.step(torch.tensor([[0.0, math.pi]], **f64)))
        return torch.cat(out)

    plain, swing = commands(0.0), commands(2.0)
    steps = reference.horizon
    assert not torch.equal(swing[:steps], plain[:steps])
    # the hold takes its own noise on top
    both = commands(2.0, hold=50.0)
    torch.testing.assert_close(both[:steps], swing[:steps])
    assert not torch.equal(both[steps:], swing[steps:])
    assert SwingUpRecipe(reference).identity == SwingUpRecipe(reference, swing_excitation=0.0).identity
    assert "swing_excitation=2" in SwingUpRecipe(reference, swing_excitation=2.0).identity
    with pytest.raises(OptionError, match="swing_excitation"):
        swing_up_teacher(reference, swing_excitation=-1.0)


def test_filter_along_the_teachers_own_rollout_gives_its_demonstration():
    from p2t.envs.collect import rollout
    from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig, encoder_readings
    from p2t.envs.teachers import filter_along

    reference = small_reference(steps=6)
    config = PixelCartPoleConfig(task="swingup", control_rate=30.0, physics_step=1.0 / 90.0, height=12, width=16)
    with PixelCartPole(config, seed=3) as env:
        demo = rollout(env, swing_up_teacher(reference, substeps=config.substeps, excitation=2.0, seed=3),
                       np.array([0.1, 3.0, 0.0, 0.2]), horizon=12)
        assert np.array_equal(encoder_readings(env.state, config.encoder_counts), env.encoders())
    readings = encoder_readings(demo.true_states, config.encoder_counts)
    # the commands it applied (noisy after the reference) stand in for the ones it would choose
    estimates = filter_along(swing_up_teacher(reference, substeps=config.substeps), readings, demo.commanded)
    np.testing.assert_allclose(estimates, demo.estimates, rtol=0, atol=1e-12)
    # other commands give other estimates: the filter is fed what was applied, not what it would apply
    other = filter_along(swing_up_teacher(reference, substeps=config.substeps), readings, demo.commanded + 1.0)
    assert np.abs(other - demo.estimates)[:, 2:].max() > 1e-3
    with pytest.raises(OptionError, match="commands"):
        filter_along(swing_up_teacher(reference), readings, demo.commanded[:, 1:])
    with pytest.raises(OptionError, match="encoders"):
        filter_along(swing_up_teacher(reference), demo.true_states, demo.commanded)
