"""Deep baselines: shapes, losses that decrease, the latent LQR against python-control, stability by construction."""

import warnings

import control
import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from p2t.models import FlattenEncoder, SmallCNN
from p2t.models.baselines import (
    ClonedPolicy,
    DeepKoopman,
    DeepKoopmanObserver,
    LatentFilterPolicy,
    LatentLQRPolicy,
    VirtualSensor,
    cloning_pairs,
    latent_filter_gain,
)
from p2t.train.baselines import CloningTraining, DeepKoopmanTraining
from p2t.train.datamodule import TrajectoryWindows

from p2t_torch import OutputFeedbackPolicy
from p2t_torch.errors import OptionError
from p2t_torch.observers import Observer


def _windows(batch=6, horizon=9, height=8, width=10, frames=2, seed=0):
    generator = torch.Generator().manual_seed(seed)
    states = torch.randn(batch, horizon, 4, generator=generator)
    inputs = torch.randn(batch, horizon - 1, 1, generator=generator)
    images = torch.randint(0, 256, (batch, horizon, height * width), generator=generator, dtype=torch.uint8)
    return states, inputs, images, TrajectoryWindows(states, inputs, images, window=4, frames=frames)


def test_forward_shapes_of_every_baseline():
    encoder = SmallCNN(height=8, width=10, frames=2, features=6)
    states, inputs, images, windows = _windows()
    batch = windows[list(range(5))]
    model = DeepKoopman(encoder, bilinear=True)
    losses = model.losses(batch["images"].float() / 255, batch["inputs"], batch["states"])
    assert set(losses) == {"reconstruction", "prediction", "linearity"} and all(v.ndim == 0 for v in losses.values())
    sensor = VirtualSensor(SmallCNN(height=8, width=10, frames=2, features=6))
    assert sensor(states[:, 0], inputs[:, 0], windows[list(range(6))]["images"][:, 1]).shape == (6, 4)
    cloned = ClonedPolicy(SmallCNN(height=8, width=10, frames=2, features=6), limit=10.0)
    cloned.reset(states[:, 0])
    assert cloned.step(images[:, 1]).shape == (6, 1)
    stacks, commands = cloning_pairs(images, inputs, 2)
    assert stacks.shape == (6 * 8, 160) and commands.shape == (6 * 8, 1)


def _decreases(module, batch, steps=40):
    optimiser = module.configure_optimizers()
    first = None
    for _ in range(steps):
        optimiser.zero_grad()
        loss = module.total(batch)[0] if hasattr(module, "total") else module.loss(batch)
        first = float(loss) if first is None else first
        loss.backward()
        optimiser.step()
    last = module.total(batch)[0] if hasattr(module, "total") else module.loss(batch)
    return first, float(last)


def test_the_losses_decrease_on_a_tiny_batch():
    torch.manual_seed(0)
    _, _, _, windows = _windows()
    batch = windows[list(range(12))]
    first, last = _decreases(DeepKoopmanTraining(DeepKoopman(SmallCNN(height=8, width=10, frames=2, features=6)),
                                                 lr=3e-3), batch)
    assert last < 0.7 * first
    first, last = _decreases(CloningTraining(ClonedPolicy(SmallCNN(height=8, width=10, frames=2, features=6)),
                                             lr=3e-3), batch)
    assert last < 0.7 * first


@pytest.mark.parametrize("bilinear", [False, True], ids=["linear", "bilinear"])
def test_the_latent_lqr_of_a_known_linear_latent_model_is_dlqr(bilinear):
    # A bilinear model's LQR is that of its linearisation at z = 0, u = 0: (A, B), whatever C is.
    model = DeepKoopman(FlattenEncoder(height=1, width=3), state_dim=2, input_dim=1, bilinear=bilinear).double()
    if bilinear:
        with torch.no_grad():
            model.C.copy_(torch.full((1, 3, 3), 0.3, dtype=torch.float64))
    a = torch.tensor([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.1, 0.0, 0.7]], dtype=torch.float64)
    b = torch.tensor([[0.0], [0.5], [1.0]], dtype=torch.float64)
    d = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -0.3]], dtype=torch.float64)
    with torch.no_grad():
        model.raw_dynamics.copy_(a)  # ||a||_2 < 0.999: A = W exactly
        model.B.copy_(b)
        model.decoder.weight.copy_(d)
    torch.testing.assert_close(model.A, a)
    q, r = torch.diag(torch.tensor([10.0, 1.0], dtype=torch.float64)), torch.eye(1, dtype=torch.float64)
    ours = model.latent_lqr_gain(q, r, regularisation=1e-6)
    theirs, _, _ = control.dlqr(a.numpy(), b.numpy(), (d.T @ q @ d).numpy() + 1e-6 * np.eye(3), r.numpy())
    np.testing.assert_allclose(ours.numpy(), theirs, rtol=1e-8, atol=1e-10)
    policy = LatentLQRPolicy(model, ours, limit=5.0)
    policy.reset(torch.zeros(2, 2, dtype=torch.float64))
    image = torch.tensor([[0.2, -0.1, 0.4], [0.0, 0.3, 0.1]], dtype=torch.float64)
    torch.testing.assert_close(policy.step(image), (-image @ ours.T).clamp(-5, 5))


def _known_latent_model():
    """A latent of 3 read straight from the image (the identity encoder), the state its first 2."""
    model = DeepKoopman(FlattenEncoder(height=1, width=3), state_dim=2, input_dim=1).double()
    a = torch.tensor([[1.02, 0.1, 0.0], [0.0, 0.95, 0.2], [0.1, 0.0, 0.7]], dtype=torch.float64)  # unstable
    with torch.no_grad():
        model.raw_dynamics.copy_(a)
        model.B.copy_(torch.tensor([[0.0], [0.5], [1.0]], dtype=torch.float64))
    return model, a


def test_the_latent_dynamics_are_free_by_default_and_the_state_is_the_latents_head():
    model, a = _known_latent_model()
    torch.testing.assert_close(model.A, a)  # an unstable latent mode is representable
    assert torch.equal(model.decoder.weight, torch.eye(2, 3, dtype=torch.float64))
    assert not model.decoder.weight.requires_grad


def test_a_state_scale_measures_the_losses_in_its_units_and_scales_the_latents_state_part():
    scale = torch.tensor([0.1, 2.0], dtype=torch.float64)
    model = DeepKoopman(FlattenEncoder(height=1, width=3), state_dim=2, input_dim=1, state_scale=scale).double()
    torch.testing.assert_close(model.decoder.weight, torch.tensor([[0.1, 0, 0], [0, 2.0, 0]], dtype=torch.float64))
    stacks = torch.tensor([[[0.5, -1.0, 0.2], [0.3, 0.4, 0.1]]], dtype=torch.float64)  # the latents themselves
    states = torch.tensor([[[0.06, -1.5], [0.0, 1.0]]], dtype=torch.float64)
    losses = model.losses(stacks, torch.zeros(1, 1, 1, dtype=torch.float64), states)
    by_hand = (((0.05 - 0.06) / 0.1) ** 2 + ((-2.0 + 1.5) / 2.0) ** 2 + ((0.03 - 0.0) / 0.1) ** 2
               + ((0.8 - 1.0) / 2.0) ** 2) / 2
    assert float(losses["reconstruction"]) == pytest.approx(by_hand)
    with pytest.raises(OptionError, match="state_scale: expected 2 positive numbers"):
        DeepKoopman(FlattenEncoder(height=1, width=3), state_dim=2, state_scale=torch.tensor([1.0, 0.0]))


def test_the_latent_filter_gain_is_python_controls_dlqe_on_the_residuals():
    model, a = _known_latent_model()
    generator = torch.Generator().manual_seed(0)
    latents = torch.randn(4, 10, 3, generator=generator, dtype=torch.float64)
    inputs = torch.randn(4, 9, 1, generator=generator, dtype=torch.float64)
    gain = latent_filter_gain(model, latents, inputs, trust=2.0)
    residual = (latents[:, 1:] - latents[:, :-1] @ a.T - inputs @ model.B.detach().T).reshape(-1, 3).numpy()
    w = residual.T @ residual / len(residual) + 1e-9 * np.eye(3)
    predictor, _, _ = control.dlqe(a.numpy(), np.eye(3), np.eye(3), w, 2.0 * w)
    np.testing.assert_allclose((a @ gain).numpy(), predictor, rtol=1e-7, atol=1e-10)


def test_the_latent_filter_policy_runs_the_filter_equations_and_exports(tmp_path):
    model, a = _known_latent_model()
    b = model.B.detach()
    k = torch.tensor([[1.0, 2.0, 0.5]], dtype=torch.float64)
    m = 0.5 * torch.eye(3, dtype=torch.float64)
    policy = LatentFilterPolicy(model, k, m, limit=3.0)
    x0 = torch.tensor([[0.1, -0.2], [0.0, 0.3]], dtype=torch.float64)
    u0 = policy.reset(x0)
    torch.testing.assert_close(u0, (-x0 @ k[:, :2].T).clamp(-3, 3))
    first = torch.tensor([[0.2, -0.1, 0.4], [0.0, 0.3, 0.1]], dtype=torch.float64)
    u1 = policy.step(first)  # the first frame: the latent is its encoding
    torch.testing.assert_close(u1, (-first @ k.T).clamp(-3, 3))
    second = torch.tensor([[0.3, 0.0, 0.2], [0.1, 0.1, 0.1]], dtype=torch.float64)
    predicted = first @ a.T + u1 @ b.T
    expected = predicted + (second - predicted) @ m.T
    torch.testing.assert_close(policy.step(second), (-expected @ k.T).clamp(-3, 3))
    scripted = torch.jit.script(policy)
    scripted.reset(x0)
    scripted.step(first)
    torch.testing.assert_close(scripted.step(second), (-expected @ k.T).clamp(-3, 3))
    with pytest.raises(OptionError, match=r"filter_gain: expected shape \(3, 3\)"):
        LatentFilterPolicy(model, k, torch.eye(2))


def test_the_stability_parametrisation_keeps_the_spectral_radius_below_one():
    model = DeepKoopman(SmallCNN(height=8, width=8, features=5), radius=0.95)
    for scale in (0.1, 3.0, 100.0):
        with torch.no_grad():
            model.raw_dynamics.copy_(scale * torch.randn(5, 5, generator=torch.Generator().manual_seed(1)))
        assert float(torch.linalg.matrix_norm(model.A, ord=2)) <= 0.95 + 1e-6
        assert float(torch.linalg.eigvals(model.A).abs().max()) < 1.0


def test_the_virtual_sensor_recovers_a_linear_read_out_and_exports(tmp_path):
    generator = torch.Generator().manual_seed(0)
    images = torch.rand(5, 12, 6, generator=generator, dtype=torch.float64)
    weight = torch.randn(4, 6, generator=generator, dtype=torch.float64)
    states = images @ weight.T + 0.5
    sensor = VirtualSensor(FlattenEncoder(height=2, width=3)).double().fit(states, torch.zeros(5, 11, 1,
                                                                                                dtype=torch.float64),
                                                                             images)
    torch.testing.assert_close(sensor.readout.weight, weight, rtol=1e-8, atol=1e-8)
    assert torch.equal(sensor.internal_dynamics(), torch.zeros(4, 4, dtype=torch.float64))
    rebuilt = Observer.from_spec(sensor.spec())
    assert isinstance(rebuilt, VirtualSensor)
    policy = OutputFeedbackPolicy(sensor, torch.ones(1, 4, dtype=torch.float64), limit=10.0)
    loaded = torch.jit.load(str(policy.export(tmp_path / "sensor.pt")))
    loaded.reset(states[:, 0])
    policy.reset(states[:, 0])
    torch.testing.assert_close(loaded.step(images[:, 1]), policy.step(images[:, 1]))


def test_a_deep_koopman_model_trains_in_lightning_and_reads_as_an_observer():
    _, _, _, windows = _windows()
    model = DeepKoopman(SmallCNN(height=8, width=10, frames=2, features=6))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pl.Trainer(max_epochs=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                   enable_model_summary=False).fit(DeepKoopmanTraining(model),
                                                   torch.utils.data.DataLoader(windows, batch_size=8))
    observer = DeepKoopmanObserver(model)
    assert observer.frames == 2 and observer.obs_dim == 160
    assert Observer.from_spec(observer.spec()).spec() == observer.spec()


def test_bad_baseline_settings_are_named():
    encoder = SmallCNN(height=8, width=8, features=5)
    with pytest.raises(OptionError, match="radius: expected a finite number > 0"):
        DeepKoopman(encoder, radius=0.0)
    with pytest.raises(OptionError, match=r"state_in_latent: the latent \(3\) must hold the 4 states"):
        DeepKoopman(SmallCNN(height=8, width=8, features=3))
    with pytest.raises(OptionError, match="encoder: expected an ImageEncoder"):
        VirtualSensor(torch.nn.Identity())
    with pytest.raises(OptionError, match=r"gain: expected K_z of shape \(1, 5\)"):
        LatentLQRPolicy(DeepKoopman(encoder), torch.zeros(1, 4))
    with pytest.raises(OptionError, match="model: expected a DeepKoopman"):
        DeepKoopmanTraining(encoder)
    with pytest.raises(OptionError, match="fit: a deep Koopman model has no closed form"):
        DeepKoopmanObserver(DeepKoopman(encoder)).fit(None, None, None)
    with pytest.raises(OptionError, match="inputs: cloning needs the teacher's commands"):
        CloningTraining(ClonedPolicy(encoder)).loss({"images": torch.zeros(2, 3, 64), "states": torch.zeros(2, 3, 4)})


def test_the_pixel_policies_script_and_close_the_loop_in_the_harness():
    from p2t.envs.closed_loop import run_closed_loop
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig

    cloned = ClonedPolicy(SmallCNN(height=12, width=16, frames=2, features=4), limit=10.0).double()
    model = DeepKoopman(SmallCNN(height=12, width=16, frames=2, features=4), radius=0.999).double()  # B = 0: stable A
    latent = LatentLQRPolicy(model, model.latent_lqr_gain(torch.eye(4), torch.eye(1)), limit=10.0)
    images = torch.randint(0, 256, (3, 4, 192), dtype=torch.uint8)
    for policy in (cloned, latent):
        scripted = torch.jit.script(policy)
        outputs = [(p.reset(torch.zeros(3, 4, dtype=torch.float64)), [p.step(images[:, k]) for k in range(4)])
                   for p in (policy, scripted)]
        torch.testing.assert_close(torch.stack(outputs[0][1]), torch.stack(outputs[1][1]))
        loops = run_closed_loop(policy, np.zeros((2, 4)), [0, 1], config=PixelCartPoleConfig(height=12, width=16),
                                horizon=31, stop_outside=False)
        assert loops.states.shape == (2, 31, 4)
