"""Gradient training in Lightning: the closed form's objective reached, the proximal L1 and projection
invariants at every step, the data split by trajectory and windows that never cross trajectories."""

import warnings

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from p2t.envs.demonstrations import Demonstrations
from p2t.train.datamodule import DemonstrationsDataModule, EpochBatches, TrajectoryWindows, split_trajectories
from p2t.train.training import ObserverTraining, full_objective
from torch.utils.data import DataLoader

from p2t_torch import LinearObserver
from p2t_torch.errors import DatasetError, OptionError
from p2t_torch.linalg import spectral_norm

B, T, N_STATE, PIXELS = 6, 25, 4, 30


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lightning's hints about workers, loggers and tips
        yield


def _problem(seed=0):
    """Well-excited pixels: a sigmoid of a random map of the states, plus noise."""
    generator = torch.Generator().manual_seed(seed)
    states = torch.randn(B, T, N_STATE, generator=generator, dtype=torch.float64)
    inputs = torch.randn(B, T - 1, 1, generator=generator, dtype=torch.float64)
    mix = torch.randn(N_STATE, PIXELS, generator=generator, dtype=torch.float64)
    images = torch.sigmoid(states @ mix + torch.randn(B, T, PIXELS, generator=generator, dtype=torch.float64))
    return states, inputs, images


def _trainer(epochs, callbacks=()):
    return pl.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                      enable_model_summary=False, callbacks=list(callbacks))


def _full_batch(states, inputs, images):
    return DataLoader(TrajectoryWindows(states, inputs, images), batch_size=B * (T - 1))


def test_gradient_descent_reaches_the_ridge_closed_form():
    states, inputs, images = _problem()
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), ridge=0.1,
                              optimizer="sgd", lr=0.1, momentum=0.9, num_samples=B * (T - 1))
    _trainer(600).fit(module, _full_batch(states, inputs, images))
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-3 * closed.fit_report.objective


def test_lbfgs_reaches_the_ridge_closed_form_and_refuses_l1():
    states, inputs, images = _problem()
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), ridge=0.1,
                              optimizer="lbfgs", lr=1.0, num_samples=B * (T - 1))
    _trainer(10).fit(module, _full_batch(states, inputs, images))
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-6 * closed.fit_report.objective
    with pytest.raises(OptionError, match="optimizer: 'lbfgs' is for smooth objectives"):
        ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS), l1=0.1, optimizer="lbfgs")


class _Invariants(pl.Callback):
    def __init__(self):
        self.norms, self.zeros = [], []

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_index):
        observer = module.observer
        self.norms.append(float(spectral_norm(observer.internal_dynamics(module.constraint[0]))))
        self.zeros.append(int((observer.L == 0).sum()))


def test_proximal_l1_and_projection_hold_every_step_and_reach_admm():
    states, inputs, images = _problem()
    gain = torch.tensor([[0.3, -0.5, 0.2, 0.1]], dtype=torch.float64)
    options = dict(l1=2.0, ridge=0.1, max_norm=0.05, gain=gain)  # the ball is active: 0.077 unconstrained
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    closed.fit(states, inputs, images, **options, solver="admm", tol=1e-8, max_iter=50000)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), **options,
                              optimizer="adam", lr=0.05, lr_decay=0.995, num_samples=B * (T - 1))
    invariants = _Invariants()
    _trainer(800, [invariants]).fit(module, _full_batch(states, inputs, images))
    assert max(invariants.norms) <= 0.05 + 1e-12  # every checkpoint satisfies the constraint
    assert invariants.zeros[-1] >= 30  # exact zeros: the proximal step, not a small gradient
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-2 * closed.fit_report.objective
    support = closed.L != 0
    assert (module.observer.L != 0).eq(support).float().mean() > 0.9


def test_rollout_loss_is_the_observer_run_on_its_own_estimates():
    states, inputs, images = _problem()
    observer = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    module = ObserverTraining(observer, rollout=True, num_samples=1)
    windows = TrajectoryWindows(states, inputs, images, window=5)
    batch = next(iter(DataLoader(windows, batch_size=7)))
    total, count = module.squared_errors(batch)
    expected = sum(float((observer.rollout(batch["states"][i:i + 1, 0], batch["inputs"][i:i + 1],
                                           batch["images"][i:i + 1])[0, 1:] - batch["states"][i, 1:]).square().sum())
                   for i in range(7))
    assert count == 35 and float(total) == pytest.approx(expected, rel=1e-12)


def _demonstrations(count=10, horizon=9):
    rng = np.random.default_rng(0)
    estimates = rng.standard_normal((count, horizon, 4))
    estimates[:, :, 0] = np.arange(count)[:, None]  # the trajectory's index, to trace windows
    estimates[:, :, 1] = np.arange(horizon)[None, :]  # the step
    return Demonstrations(estimates=estimates, true_states=estimates.copy(),
                          commanded=rng.standard_normal((count, horizon - 1, 1)),
                          applied=rng.standard_normal((count, horizon - 1, 1)),
                          saturated=np.zeros((count, horizon - 1), dtype=bool),
                          images=rng.integers(0, 256, (count, horizon, 3, 4), dtype=np.uint8),
                          seeds=np.arange(count))


def test_the_split_is_by_trajectory_and_windows_never_cross_them(tmp_path):
    path = _demonstrations().save(tmp_path / "demos.npz")
    data = DemonstrationsDataModule(str(path), validation=0.3, window=3, batch_size=4, seed=5)
    data.setup()
    assert set(data.train_indices).isdisjoint(data.val_indices) and len(data.val_indices) == 3
    assert sorted(data.train_indices + data.val_indices) == list(range(10))
    assert data.num_train_samples == 7 * 8
    for loader in (data.train_dataloader(), data.val_dataloader()):
        for batch in loader:
            assert batch["images"].dtype == torch.uint8 and batch["images"].shape[1:] == (4, 12)
            trajectory, step = batch["states"][:, :, 0], batch["states"][:, :, 1]
            assert (trajectory == trajectory[:, :1]).all()  # one trajectory per window
            assert (step[:, 1:] - step[:, :-1] == 1).all()  # consecutive steps
            assert set(trajectory[:, 0].long().tolist()) <= set(range(10))
    again = DemonstrationsDataModule(str(path), validation=0.3, window=3, batch_size=4, seed=5)
    assert [b["states"].tolist() for b in again.train_dataloader()] == [b["states"].tolist()
                                                                        for b in data.train_dataloader()]


def test_strided_windows_start_every_stride_steps():
    from p2t.train.datamodule import TrajectoryWindows

    demos = _demonstrations()
    states, images = torch.from_numpy(demos.estimates), torch.from_numpy(demos.observation_codes())
    inputs = torch.from_numpy(demos.commanded)
    strided = TrajectoryWindows(states, inputs, images, window=3, stride=3)  # 9 samples: windows at 0 and 3
    assert len(strided) == 10 * 2 and strided.locate(3) == (1, 3)
    batch = strided[list(range(len(strided)))]
    assert batch["states"][:, 0, 1].tolist() == [0.0, 3.0] * 10  # first steps
    for index in (0, 5, 19):
        one = strided[index]
        for key in ("states", "images", "inputs"):
            assert torch.equal(one[key], batch[key][index])
    assert len(TrajectoryWindows(states, inputs, images, window=3)) == 10 * 6  # stride 1: every window
    assert len(TrajectoryWindows(states, inputs, images, window=2, stride=4)) == 10 * 2  # starts 0 and 4
    with pytest.raises(OptionError, match="stride"):
        TrajectoryWindows(states, inputs, images, window=3, stride=0)


def test_bad_training_setups_are_named(tmp_path):
    with pytest.raises(OptionError, match="validation: holding out 4 of 4 trajectories leaves none"):
        split_trajectories(4, 4, 0)
    with pytest.raises(OptionError, match="validation: a fraction must be below 1"):
        split_trajectories(4, 1.0, 0)
    with pytest.raises(DatasetError, match="no such demonstrations file"):
        DemonstrationsDataModule(str(tmp_path / "missing.npz")).setup()
    with pytest.raises(OptionError, match="trajectories: 20 requested, the data hold 10"):
        DemonstrationsDataModule(demonstrations=_demonstrations(), trajectories=20).setup()
    with pytest.raises(OptionError, match="window: 9 steps do not fit trajectories of 9 samples"):
        DemonstrationsDataModule(demonstrations=_demonstrations(), window=9).setup()
    observer = LinearObserver(state_dim=4, obs_dim=12, input_dim=1)
    with pytest.raises(OptionError, match="optimizer: "):
        ObserverTraining(observer, optimizer="lbfgs2")
    with pytest.raises(OptionError, match="max_norm: expected"):
        ObserverTraining(observer, max_norm=-1.0)
    with pytest.raises(OptionError, match="num_samples: give N"):
        _ = ObserverTraining(observer, ridge=1.0).samples


def _adam_module(seed=0):
    observer = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    return ObserverTraining(observer, l1=0.5, ridge=0.1, optimizer="adam", lr=0.02, lr_decay=0.9,
                            num_samples=B * (T - 1))


def test_resuming_from_a_checkpoint_equals_the_uninterrupted_run(tmp_path):
    from pytorch_lightning.callbacks import ModelCheckpoint

    states, inputs, images = _problem()
    loader = lambda: DataLoader(TrajectoryWindows(states, inputs, images), batch_size=None,  # noqa: E731
                                sampler=EpochBatches(B * (T - 1), 16, seed=3))
    whole = _adam_module()
    _trainer(6).fit(whole, loader())
    keep = ModelCheckpoint(dirpath=tmp_path, every_n_epochs=1, save_top_k=-1, filename="{epoch}")
    interrupted = _adam_module()
    pl.Trainer(max_epochs=3, logger=False, enable_progress_bar=False, enable_model_summary=False,
               callbacks=[keep]).fit(interrupted, loader())
    resumed = _adam_module()
    pl.Trainer(max_epochs=6, logger=False, enable_progress_bar=False, enable_model_summary=False,
               enable_checkpointing=False).fit(resumed, loader(), ckpt_path=str(tmp_path / "epoch=2.ckpt"))
    for key, value in whole.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[key], value, rtol=0, atol=1e-12, msg=key)


def assert_ddp_equals_one_process(build, epochs: int, atol: float = 1e-12):
    """``build()``'s module trained on two gloo CPU processes (half the batch each) equals one process."""
    windows = TrajectoryWindows(*_problem())
    single = build()
    _trainer(epochs).fit(single, DataLoader(windows, batch_size=len(windows)))
    distributed = build()
    pl.Trainer(max_epochs=epochs, accelerator="cpu", devices=2, strategy="ddp_spawn", logger=False,
               enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False
               ).fit(distributed, DataLoader(windows, batch_size=len(windows) // 2))
    for key, value in single.state_dict().items():
        torch.testing.assert_close(distributed.state_dict()[key], value, rtol=1e-9, atol=atol, msg=key)
    return single


def test_ddp_on_two_cpu_processes_equals_one_process():
    single = assert_ddp_equals_one_process(_adam_module, 5)
    assert not torch.equal(single.observer.L, torch.zeros_like(single.observer.L))


def test_frame_stacks_are_gathered_per_batch_as_stack_frames():
    from p2t_torch.pixels import stack_frames

    demos = _demonstrations()
    data = DemonstrationsDataModule(demonstrations=demos, validation=0, window=2, frames=3, batch_size=5, seed=1)
    stacks = stack_frames(torch.from_numpy(demos.observation_codes()), 3)
    for batch in data.train_dataloader():
        trajectory, step = batch["states"][:, :, 0].long(), batch["states"][:, :, 1].long()
        assert batch["images"].dtype == torch.uint8 and batch["images"].shape[1:] == (3, 36)
        assert torch.equal(batch["images"], stacks[trajectory, step])
    single = data.train_set[4]
    assert torch.equal(single["images"], stacks[single["states"][0, 0].long(), single["states"][:, 1].long()])
