"""The sketched Gauss-Newton preconditioner: Ritz values against an explicit eigendecomposition, the tail
estimate against the spectrum it bounds, and training with it reaching the ridge closed form."""

import warnings

import pytest
import pytorch_lightning as pl
import torch
from p2t.models import EncodedObserver, FlattenEncoder, SmallCNN
from p2t.train.datamodule import EpochBatches, TrajectoryWindows
from p2t.train.preconditioning import PreconditionedGradientDescent, SketchedPreconditioner, sketched_preconditioner
from p2t.train.training import ObserverTraining, full_objective
from torch.utils.data import DataLoader

from p2t_torch import KoopmanObserver, LinearObserver
from p2t_torch.errors import OptionError
from p2t_torch.lifting import StateLifting
from p2t_torch.linalg import spectral_norm

from .test_training import PIXELS, B, T, _full_batch, _problem, _trainer, assert_ddp_equals_one_process


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _psd(spectrum, seed=0):
    generator = torch.Generator().manual_seed(seed)
    basis = torch.linalg.qr(torch.randn(len(spectrum), len(spectrum), generator=generator, dtype=torch.float64)).Q
    return basis @ torch.diag(torch.as_tensor(spectrum, dtype=torch.float64)) @ basis.t()


def test_ritz_values_are_the_top_eigenvalues_and_the_tail_is_the_curvature_left_outside():
    spectrum = [10.0 ** -k for k in range(12)] + [0.0] * 8  # fast decay, rank 12 of 20
    matrix = _psd(spectrum)
    calls = []
    multiply = lambda vectors: calls.append(vectors.shape[1]) or matrix @ vectors  # noqa: E731
    preconditioner = sketched_preconditioner(multiply, 20, 5, tail_iterations=6)
    assert len(calls) == 1 + 6  # HΩ, then HQ beside the first tail block, then five tail blocks
    top = torch.tensor(spectrum[:5], dtype=torch.float64)
    ritz = preconditioner.eigenvalues
    torch.testing.assert_close(ritz[:2], top[:2], rtol=1e-6, atol=0)  # the leading ones exactly,
    torch.testing.assert_close(ritz, top, rtol=1e-2, atol=0)  # the last within a sketch's error,
    assert (ritz <= top * (1 + 1e-12)).all()  # never above (Cauchy interlacing)
    # the leading Ritz vectors are eigenvectors: H u = λ u
    leading = preconditioner.basis[:, :2]
    torch.testing.assert_close(matrix @ leading, leading * ritz[:2], rtol=0, atol=1e-4)
    outside = torch.eye(20, dtype=torch.float64) - preconditioner.basis @ preconditioner.basis.t()
    curvature = float(torch.linalg.eigvalsh(outside @ matrix @ outside).max())  # what the tail estimates
    assert spectrum[5] <= curvature and 0.9 * curvature <= preconditioner.tail <= curvature * (1 + 1e-9)
    # a rank at the data's: U Λ Uᵀ is H, the tail is empty, P⁻¹ is H's pseudo-inverse on its range
    full = sketched_preconditioner(lambda vectors: matrix @ vectors, 20, 20)
    torch.testing.assert_close(full.basis @ torch.diag(full.eigenvalues) @ full.basis.t(), matrix, rtol=0, atol=1e-12)
    assert full.tail == 0.0


def test_the_preconditioned_step_floors_every_curvature_at_the_tail():
    basis = torch.eye(4, dtype=torch.float64)[:, :2]
    preconditioner = SketchedPreconditioner(basis, torch.tensor([4.0, 0.01], dtype=torch.float64), tail=0.4)
    gradient = torch.ones(1, 4, dtype=torch.float64)
    # 1/4 on the first direction; 0.01 is floored at 1.25 * 0.4 = 0.5, as is the complement
    torch.testing.assert_close(preconditioner.apply(gradient), torch.tensor([[0.25, 2.0, 2.0, 2.0]],
                                                                            dtype=torch.float64))


def test_gauss_newton_training_reaches_the_ridge_closed_form_in_a_few_epochs():
    states, inputs, images = _problem()
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), ridge=0.1,
                              optimizer="gauss-newton", lr=1.0, num_samples=B * (T - 1))
    _trainer(3).fit(module, _full_batch(states, inputs, images))
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-9 * closed.fit_report.objective
    assert module.sketch_seconds is not None


class _Objectives(pl.Callback):
    def __init__(self, data):
        self.data, self.values = data, []

    def on_train_epoch_end(self, trainer, module):
        self.values.append(full_objective(module, *self.data))


def test_a_sketch_far_below_the_data_rank_still_descends_every_epoch():
    states, inputs, images = _problem()
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), ridge=0.1,
                              optimizer="gauss-newton", rank=6, lr=1.0, num_samples=B * (T - 1))
    objectives = _Objectives((states, inputs, images))
    _trainer(40, [objectives]).fit(module, _full_batch(states, inputs, images))
    assert all(later <= earlier * (1 + 1e-12)
               for earlier, later in zip(objectives.values, objectives.values[1:], strict=False))
    assert objectives.values[-1] <= closed.fit_report.objective * 1.1 < objectives.values[0]


def test_an_encoded_observer_trains_its_inner_head():
    states, inputs, _ = _problem()
    generator = torch.Generator().manual_seed(1)
    images = torch.randint(0, 256, (B, T, 5 * 6), generator=generator, dtype=torch.uint8)
    closed = EncodedObserver(FlattenEncoder(height=5, width=6), LinearObserver(state_dim=4, obs_dim=30, input_dim=1))
    closed.double().fit(states, inputs, images, ridge=0.1)
    module = ObserverTraining(EncodedObserver(FlattenEncoder(height=5, width=6),
                                              LinearObserver(state_dim=4, obs_dim=30, input_dim=1)).double(),
                              ridge=0.1, optimizer="gauss-newton", num_samples=B * (T - 1), lr=1.0)
    _trainer(3).fit(module, _full_batch(states, inputs, images))
    assert full_objective(module, states, inputs, images) == pytest.approx(closed.fit_report.objective, rel=1e-9)


def test_resume_and_ddp_rebuild_the_same_preconditioner(tmp_path):
    from pytorch_lightning.callbacks import ModelCheckpoint

    states, inputs, images = _problem()
    build = lambda: ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(),  # noqa: E731
                                     ridge=0.1, optimizer="gauss-newton", rank=10, lr=0.5, momentum=0.3,
                                     num_samples=B * (T - 1))
    loader = lambda: DataLoader(TrajectoryWindows(states, inputs, images), batch_size=None,  # noqa: E731
                                sampler=EpochBatches(B * (T - 1), 16, seed=3))
    whole = build()
    _trainer(4).fit(whole, loader())
    keep = ModelCheckpoint(dirpath=tmp_path, every_n_epochs=1, save_top_k=-1, filename="{epoch}")
    pl.Trainer(max_epochs=2, logger=False, enable_progress_bar=False, enable_model_summary=False,
               callbacks=[keep]).fit(build(), loader())
    resumed = build()
    pl.Trainer(max_epochs=4, logger=False, enable_progress_bar=False, enable_model_summary=False,
               enable_checkpointing=False).fit(resumed, loader(), ckpt_path=str(tmp_path / "epoch=1.ckpt"))
    for key, value in whole.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[key], value, rtol=0, atol=1e-10, msg=key)

    assert_ddp_equals_one_process(build, 3, atol=1e-11)  # the sketch's products summed over the ranks


def test_what_gauss_newton_cannot_train_is_refused_by_name():
    observer = LinearObserver(state_dim=4, obs_dim=12, input_dim=1)
    with pytest.raises(OptionError, match="optimizer: 'gauss-newton' takes smooth objectives"):
        ObserverTraining(observer, l1=0.1, optimizer="gauss-newton")
    with pytest.raises(OptionError, match="rank: "):
        ObserverTraining(observer, optimizer="gauss-newton", rank=0)
    koopman = KoopmanObserver(lifting=StateLifting(state_dim=4), obs_dim=12, input_dim=1)
    with pytest.raises(OptionError, match="optimizer: 'gauss-newton' needs an observer linear in its parameters"):
        ObserverTraining(koopman, optimizer="gauss-newton")
    cnn = EncodedObserver(SmallCNN(height=8, width=8, features=3), LinearObserver(state_dim=4, obs_dim=3, input_dim=1))
    with pytest.raises(OptionError, match=r"linear head only; 8 other trainable parameters \(encoder\."):
        ObserverTraining(cnn, optimizer="gauss-newton")
    optimizer = PreconditionedGradientDescent(observer.linear_head())
    with pytest.raises(OptionError, match="preconditioner is not built yet"):
        optimizer.step()


def test_with_the_ball_every_step_is_projected_and_lands_near_admm():
    from .test_training import _Invariants

    states, inputs, images = _problem()
    gain = torch.tensor([[0.3, -0.5, 0.2, 0.1]], dtype=torch.float64)
    options = dict(ridge=0.1, max_norm=0.05, gain=gain)  # the ball is active
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    closed.fit(states, inputs, images, **options, solver="admm", tol=1e-8, max_iter=50000)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), **options,
                              optimizer="gauss-newton", lr=1.0, num_samples=B * (T - 1))
    invariants = _Invariants()
    _trainer(30, [invariants]).fit(module, _full_batch(states, inputs, images))
    assert max(invariants.norms) <= 0.05 + 1e-12
    # the Euclidean projection after a non-Euclidean step: near the constrained optimum, not at it (2.5e-3)
    reached = full_objective(module, states, inputs, images)
    assert 0 <= reached - closed.fit_report.objective <= 1e-2 * closed.fit_report.objective
    assert float(spectral_norm(module.observer.internal_dynamics(gain))) <= 0.05 + 1e-12
