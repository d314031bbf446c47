"""EncodedObserver: the closed form on frozen features, and its errors."""

import pytest
import torch
from p2t.models import EncodedObserver, FlattenEncoder, PreprocessEncoder, SmallCNN

from p2t_torch import KoopmanObserver, LinearObserver, OutputFeedbackPolicy
from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.lifting import ChebyshevLifting, StateLifting


def _data(batch=4, horizon=12, pixels=48, seed=0):
    generator = torch.Generator().manual_seed(seed)
    states = torch.rand(batch, horizon, 4, generator=generator, dtype=torch.float64)
    inputs = torch.rand(batch, horizon - 1, 1, generator=generator, dtype=torch.float64)
    images = torch.randint(0, 256, (batch, horizon, pixels), generator=generator, dtype=torch.uint8)
    return states, inputs, images


def test_a_flattening_encoder_gives_the_raw_pixel_fit_exactly():
    states, inputs, images = _data()
    raw = LinearObserver(state_dim=4, obs_dim=48, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    encoded = EncodedObserver(FlattenEncoder(height=6, width=8), LinearObserver(state_dim=4, obs_dim=48, input_dim=1))
    encoded.double().fit(states, inputs, images, ridge=0.1)
    for name in ("A", "B", "L", "d"):
        assert torch.equal(getattr(encoded.observer, name), getattr(raw, name)), name
    assert encoded.fit_report.gram_path == raw.fit_report.gram_path  # uint8 reached the inner fit as codes


def test_the_frozen_fit_is_the_inner_fit_on_the_features_and_steps_through_them():
    states, inputs, images = _data()
    encoder = PreprocessEncoder(height=6, width=8, blur_kernel=3, downsample=2).double()
    encoded = EncodedObserver(encoder, LinearObserver(state_dim=4, obs_dim=12, input_dim=1)).double()
    encoded.fit(states, inputs, images, ridge=0.1)
    features = encoder(images.reshape(-1, 48)).reshape(4, 12, 12)
    inner = LinearObserver(state_dim=4, obs_dim=12, input_dim=1).double().fit(states, inputs, features, ridge=0.1)
    torch.testing.assert_close(encoded.observer.L, inner.L, rtol=1e-12, atol=1e-12)
    step = encoded(states[:, 0], inputs[:, 0], images[:, 1])
    torch.testing.assert_close(step, inner(states[:, 0], inputs[:, 0], features[:, 1]), rtol=1e-12, atol=1e-12)


def test_a_koopman_observer_reads_cnn_features_and_its_policy_exports(tmp_path):
    encoder = SmallCNN(height=16, width=16, features=6).double()
    lifting = StateLifting(4) + ChebyshevLifting(orders=[2], ranges=[(-1.0, 1.0)], components=[1])
    encoded = EncodedObserver(encoder, KoopmanObserver(lifting=lifting, obs_dim=6, input_dim=1)).double()
    states, inputs, images = _data(pixels=256)
    encoded.fit(states, inputs, images, ridge=1e-3)
    policy = OutputFeedbackPolicy(encoded, torch.ones(1, 4, dtype=torch.float64))
    first = policy.reset(states[:, 0])
    loaded = torch.jit.load(str(policy.export(tmp_path / "policy.pt")))
    torch.testing.assert_close(loaded.reset(states[:, 0]), first)
    torch.testing.assert_close(loaded.step(images[:, 1]), policy.step(images[:, 1]))


def test_gradients_reach_the_encoder():
    encoded = EncodedObserver(SmallCNN(height=16, width=16, features=6),
                              LinearObserver(state_dim=4, obs_dim=6, input_dim=1))
    with torch.no_grad():
        encoded.observer.L.fill_(0.1)
    states, inputs, images = _data(pixels=256)
    encoded(states[:, 0].float(), inputs[:, 0].float(), images[:, 1]).square().sum().backward()
    assert encoded.encoder.body[0].weight.grad.abs().sum() > 0


def test_bad_compositions_are_named():
    with pytest.raises(OptionError, match=r"observer: its obs_dim=30 must equal the encoder's output_dim=12"):
        EncodedObserver(PreprocessEncoder(height=6, width=8, downsample=2), LinearObserver(state_dim=4, obs_dim=30))
    with pytest.raises(OptionError, match="encoder: expected an ImageEncoder"):
        EncodedObserver(torch.nn.Identity(), LinearObserver(state_dim=4, obs_dim=30))
    encoded = EncodedObserver(FlattenEncoder(height=6, width=8), LinearObserver(state_dim=4, obs_dim=48, input_dim=1))
    states, inputs, images = _data(pixels=40)
    with pytest.raises(ShapeError, match="observations"):
        encoded.fit(states, inputs, images)


def test_a_frame_stack_observer_runs_in_the_policy_as_a_hand_loop_and_exports(tmp_path):
    from p2t_torch.pixels import stack_frames

    encoder = SmallCNN(height=8, width=6, frames=3, features=5).double()
    encoded = EncodedObserver(encoder, LinearObserver(state_dim=4, obs_dim=5, input_dim=1)).double()
    states, inputs, images = _data()
    stacks = stack_frames(images, 3)
    assert stacks.shape == (4, 12, 3 * 48) and encoded.frames == 3 and encoded.obs_dim == 144
    encoded.fit(states, inputs, stacks, ridge=0.1)
    gain = torch.tensor([[0.2, -0.4, 0.1, 0.3]], dtype=torch.float64)
    policy = OutputFeedbackPolicy(encoded, gain)
    torques = [policy.reset(states[:, 0])] + [policy.step(images[:, k]) for k in range(1, 6)]
    estimate, control, expected = states[:, 0], -states[:, 0] @ gain.T, []
    window = torch.cat([images[:, 1:2]] * 3 + [images[:, 2:6]], dim=1)  # the policy's first stack repeats y_1
    for k in range(1, 6):
        frames = window[:, k - 1:k + 2].flatten(1)
        estimate = encoded(estimate, control, frames)
        control = -estimate @ gain.T
        expected.append(control)
    torch.testing.assert_close(torch.stack(torques[1:]), torch.stack(expected), rtol=1e-12, atol=1e-12)
    loaded = torch.jit.load(str(policy.export(tmp_path / "policy.pt")))
    again = [loaded.reset(states[:, 0])] + [loaded.step(images[:, k]) for k in range(1, 6)]
    torch.testing.assert_close(torch.stack(again), torch.stack(torques), rtol=0, atol=1e-12)
    with pytest.raises(ShapeError, match=r"image: expected shape \(4, 48\)"):
        policy.step(stacks[:, 1])


def test_a_frame_stack_observer_closes_the_loop_in_the_harness():
    import numpy as np
    from p2t.envs.closed_loop import run_closed_loop
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig

    encoded = EncodedObserver(SmallCNN(height=12, width=16, frames=2, features=4),
                              LinearObserver(state_dim=4, obs_dim=4, input_dim=1)).double()
    policy = OutputFeedbackPolicy(encoded, torch.ones(1, 4, dtype=torch.float64), limit=10.0)
    loops = run_closed_loop(policy, np.zeros((2, 4)), [0, 1], config=PixelCartPoleConfig(height=12, width=16),
                            horizon=31, stop_outside=False)
    assert loops.states.shape == (2, 31, 4)
