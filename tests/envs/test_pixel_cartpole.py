"""The pixel cart-pole: mass scaling, rates, noise, saturation, encoders, and agreement with the model."""

import math

import numpy as np
import pytest
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig

from p2t_torch.errors import OptionError


def test_mass_scaling_and_rate():
    env = PixelCartPole(PixelCartPoleConfig(height=20, width=24))
    assert env.substeps == 2
    assert env.physics.model.body_mass[1:].tolist() == pytest.approx([1.05, 0.105])
    assert env.physics.model.opt.timestep == pytest.approx(1 / 120)
    assert PixelCartPole(PixelCartPoleConfig(control_rate=30.0, height=20, width=24)).substeps == 4


def test_noiseless_steps_match_the_analytic_true_model():
    env = PixelCartPole(PixelCartPoleConfig(force_noise=0.0, height=20, width=24))
    model = discrete_cartpole(CartPoleParameters.dm_control().with_mass_scale(1.05), 1 / 60, 2)
    x = np.array([0.1, 0.2, -0.1, 0.3])
    env.reset(x)
    predicted = torch.tensor(x)
    for force in (3.0, -2.0, 15.0, 0.0):
        env.step(force)
        predicted = model(predicted, torch.tensor([force]))
    np.testing.assert_allclose(env.state, predicted.numpy(), atol=1e-9)


def test_saturation_noise_and_encoders():
    env = PixelCartPole(PixelCartPoleConfig(height=20, width=24), seed=3)
    env.reset(np.zeros(4))
    env.step(25.0)
    assert env.saturated
    assert env.applied_force != pytest.approx(10.0)  # noise on top of the saturated motor
    env.step(2.0)
    assert not env.saturated
    env.reset(np.array([0.1234, 0.0567, 0.0, 0.0]))
    step_x, step_theta = 1.0 / 600, 2 * math.pi / 600
    x_read, theta_read = env.encoders()
    assert abs(x_read - 0.1234) <= step_x / 2 and abs(theta_read - 0.0567) <= step_theta / 2
    assert x_read / step_x == pytest.approx(round(x_read / step_x))


def test_frames_and_state_wrap():
    env = PixelCartPole(PixelCartPoleConfig(height=20, width=24, task="swingup"))
    frame = env.reset(np.array([0.0, 3 * math.pi / 2, 0.0, 0.0]))
    assert frame.shape == (20, 24) and frame.dtype == np.uint8
    assert env.state[1] == pytest.approx(-math.pi / 2)


def test_bad_input():
    with pytest.raises(OptionError, match="whole number of physics steps"):
        PixelCartPole(PixelCartPoleConfig(control_rate=50.0, physics_step=1 / 120))
    with pytest.raises(OptionError, match="task: unknown option 'walk'"):
        PixelCartPole(PixelCartPoleConfig(task="walk"))
    env = PixelCartPole(PixelCartPoleConfig(height=20, width=24))
    with pytest.raises(OptionError, match="expected 4 finite numbers"):
        env.reset(np.array([0.0, math.nan, 0.0, 0.0]))
    with pytest.raises(OptionError, match="call reset"):
        env.step(0.0)  # before any start: the model's default state is not one of ours
    env.reset(np.zeros(4))
    with pytest.raises(OptionError, match="force: expected a finite number"):
        env.step(math.inf)


def test_image_ops_apply_to_every_frame_and_replay_per_episode():
    from p2t.envs.image_ops import Crop, GaussianBlur, Occlusion, OtsuThreshold

    ops = (GaussianBlur(3), OtsuThreshold(), Occlusion(0.1), Crop(0, 0, 16, 20))
    config = PixelCartPoleConfig(height=20, width=24, image_ops=ops, image_seed=4)
    assert config.observation_shape == (16, 20)
    env = PixelCartPole(config, seed=1)
    frame = env.reset(np.zeros(4))
    assert frame.shape == (16, 20) and set(np.unique(frame)) <= {0, 255}
    again = PixelCartPole(config, seed=1).reset(np.zeros(4))
    np.testing.assert_array_equal(frame, again)  # same env seed and episode: same occluder


def test_config_round_trips_through_plain_data():
    import json

    from p2t.envs.image_ops import CameraShift, PixelNoise

    config = PixelCartPoleConfig(height=20, width=24, camera="close", image_ops=(PixelNoise(2.0), CameraShift(1, 2)))
    data = json.loads(json.dumps(config.to_dict()))
    assert PixelCartPoleConfig.from_dict(data) == config
    with pytest.raises(OptionError, match=r"unknown field\(s\) \['colour'\]"):
        PixelCartPoleConfig.from_dict({**data, "colour": 1})


def test_close_frees_the_renderer_it_made_and_is_safe_twice():
    from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig

    config = PixelCartPoleConfig(height=12, width=16)
    with PixelCartPole(config, seed=0) as env:
        env.reset(np.zeros(4))
        sharing = PixelCartPole(config, seed=1, renderer=env.renderer)
        sharing.close()  # does not own the renderer: leaves it working
        assert env.reset(np.zeros(4)).shape == (12, 16)
    assert env.renderer.renderer._mjr_context is None  # freed on leaving the block, not by a finaliser
    env.close()
