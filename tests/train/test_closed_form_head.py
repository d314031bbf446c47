"""An encoder trained through its head's closed-form solve learns to read a known state from images, and the
soft-argmax keypoints are where the bright pixels are (pencil and paper)."""

import pickle
import warnings

import pytest
import pytorch_lightning as pl
import torch
from p2t.models import EncodedObserver, KeypointCNN, PreprocessEncoder
from p2t.train.callbacks import BestStepOnHeldOut
from p2t.train.closed_form_head import ClosedFormHeadTraining
from p2t.train.datamodule import TrajectoryWindows
from torch.utils.data import DataLoader

from p2t_torch import SensorFilterObserver
from p2t_torch.diagnostics import one_step_errors
from p2t_torch.errors import OptionError

H, W = 12, 16


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def cart_images(positions: torch.Tensor) -> torch.Tensor:
    """A bright 3x2 block whose left edge sits at ``positions`` (columns, fractional: the edge column is lit in
    proportion), on black; ``(..., H W)`` intensities."""
    columns = torch.arange(W, dtype=torch.float64)
    coverage = ((positions.unsqueeze(-1) + 2 - columns).clamp(0, 1) - (positions.unsqueeze(-1) - columns).clamp(0, 1))
    rows = torch.zeros(H, dtype=torch.float64)
    rows[5:8] = 1.0
    return (rows[:, None] * coverage.unsqueeze(-2)).flatten(-2)


def test_soft_argmax_of_a_single_bright_pixel_is_its_position():
    encoder = KeypointCNN(height=H, width=W, keypoints=1, channels=1).double()
    with torch.no_grad():  # heat map = the image itself (a 5x5 stride-2 conv that picks its centre), sharp
        for layer in encoder.body:
            if isinstance(layer, torch.nn.Conv2d):
                layer.weight.zero_()
                layer.bias.zero_()
                centre = layer.weight.shape[-1] // 2
                layer.weight[:, :, centre, centre] = 1.0
        encoder.log_temperature.fill_(-8.0)
    image = torch.zeros(1, 1, H, W, dtype=torch.float64)
    image[0, 0, 6, 10] = 1.0  # the stride-2 map's cell (3, 5) of 6 x 8
    u, v = encoder.encode(image)[0].tolist()
    assert u == pytest.approx(-1 + 2 * 5 / 7) and v == pytest.approx(-1 + 2 * 3 / 5)
    assert encoder.output_dim == 2


def _cart_data(batch=8, horizon=40, seed=0):
    generator = torch.Generator().manual_seed(seed)
    positions = 3 + 9 * torch.rand(batch, horizon, generator=generator, dtype=torch.float64)
    states = torch.stack([positions, torch.zeros_like(positions)], dim=-1)  # (position, rate 0)
    return states, cart_images(positions).float()


def _sensor(encoder):
    a = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=torch.float64)
    return EncodedObserver(encoder, SensorFilterObserver(A=a, B=torch.zeros(2, 1), C=torch.eye(1, 2),
                                                         process_cov=torch.eye(2), obs_dim=encoder.output_dim))


def test_training_through_the_closed_form_read_out_regresses_the_position():
    torch.manual_seed(0)
    states, images = _cart_data()
    observer = _sensor(KeypointCNN(height=H, width=W, keypoints=4, channels=8))
    measurements = states[..., :1]
    loader = DataLoader(TrajectoryWindows(states, torch.zeros(8, 39, 1), images, window=1,
                                          measurements=measurements), batch_size=64, shuffle=True)
    held_states, held_images = _cart_data(batch=3, seed=1)

    def error(model):
        return {"error": float((model.observer.measure(model.encoder(held_images.reshape(-1, H * W)))
                                - held_states[..., :1].reshape(-1, 1)).square().mean().sqrt())}

    module = ClosedFormHeadTraining(observer, ridge=1e-6, lr=1e-2, max_steps=150)
    before = refit_and_error(observer, states, measurements, images, error)["error"]
    check = BestStepOnHeldOut(observer, lambda model: refit_and_error(model, states, measurements, images, error), 50)
    pl.Trainer(max_steps=150, logger=False, enable_checkpointing=False, enable_progress_bar=False,
               enable_model_summary=False, callbacks=[check]).fit(module, loader)
    best = check.best_model()
    after = refit_and_error(best, states, measurements, images, error)["error"]
    assert after < 0.15 < before, (before, after)  # columns: a random encoder reads the cart to > 0.15 px only
    assert [step for step, _ in check.history] == [50, 100, 150]
    outcome = pickle.loads(pickle.dumps(check.outcome()))  # plain data, for a worker process to hand back
    assert (outcome.step, outcome.error) == check.best_step() and outcome.details == dict(check.history)[outcome.step]
    torch.testing.assert_close(outcome.model.state_dict(), best.state_dict())


def refit_and_error(model, states, measurements, images, error):
    model.observer.fit(states.double(), torch.zeros(states.shape[0], states.shape[1] - 1, 1, dtype=torch.float64),
                       model.features(images).double(), measurements=measurements, held_out=0.0)
    return error(model)


def test_one_step_errors_are_the_teacher_forced_rms_by_hand():
    states, images = _cart_data()
    inputs = torch.zeros(8, 39, 1, dtype=torch.float64)
    observer = _sensor(PreprocessEncoder(height=H, width=W)).double()
    observer.fit(states, inputs, images.double(), held_out=0.0)
    errors = one_step_errors(observer, states, inputs, images, batch_size=7)
    squared = torch.zeros(2, dtype=torch.float64)
    for b in range(8):
        for k in range(39):
            step = observer(states[b, k][None], inputs[b, k][None], images[b, k + 1][None].double())[0]
            squared += (step - states[b, k + 1]).square()
    torch.testing.assert_close(errors, (squared / (8 * 39)).sqrt())


def test_a_batch_smaller_than_the_features_is_refused():
    states, images = _cart_data(batch=2, horizon=3)
    observer = _sensor(KeypointCNN(height=H, width=W, keypoints=8, channels=2))
    module = ClosedFormHeadTraining(observer, max_steps=1)
    batch = {"states": states[:, :2], "images": images[:, :2], "inputs": torch.zeros(2, 1, 1),
             "measurements": states[:, :2, :1]}
    with pytest.raises(OptionError, match="batch_size: 2 samples per batch for 16 features"):
        module.head_residuals(batch)


def test_adamw_cosine_follows_the_schedule_by_hand():
    from p2t.train.optimisation import adamw_cosine

    weight = torch.nn.Parameter(torch.ones(2))
    configured = adamw_cosine([weight], lr=0.1, weight_decay=0.01, max_steps=10, warmup=2)
    optimizer, schedule = configured["optimizer"], configured["lr_scheduler"]["scheduler"]
    rates = []
    for _ in range(11):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        schedule.step()
    assert rates[0] == pytest.approx(0.05)  # warm-up: half the rate at the first of 2 steps
    assert rates[5] == pytest.approx(0.1 * 0.5 * (1 + torch.cos(torch.tensor(torch.pi / 2)).item()))
    assert rates[10] == pytest.approx(0.0, abs=1e-12) and optimizer.param_groups[0]["weight_decay"] == 0.01
    with pytest.raises(OptionError, match="max_steps"):
        adamw_cosine([weight], lr=0.1, weight_decay=0.0, max_steps=0)
