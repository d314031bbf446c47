"""The sketched Gauss-Newton preconditioner: Ritz values against an explicit eigendecomposition, the tail
estimate against the spectrum it bounds, and training with it reaching the ridge closed form."""

import warnings

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from p2t.models import EncodedObserver, FlattenEncoder, SmallCNN
from p2t.train.datamodule import EpochBatches, TrajectoryWindows
from p2t.train.preconditioning import (
    PreconditionedGradientDescent,
    SketchedPreconditioner,
    exact_preconditioner,
    sketched_preconditioner,
)
from p2t.train.proximal import MetricProxState, ProximalTerm, metric_prox
from p2t.train.training import ObserverTraining, full_objective
from torch.utils.data import DataLoader

from p2t_torch import KoopmanObserver, LinearObserver, SensorFilterObserver
from p2t_torch.errors import OptionError
from p2t_torch.lifting import ChebyshevLifting, StateLifting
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


def test_at_full_rank_the_exact_matrix_gives_the_sketchs_preconditioner_from_one_pass():
    matrix = _psd([10.0 ** -k for k in range(6)] + [0.0] * 4)
    exact = exact_preconditioner(matrix, damping=1e-3)
    sketched = sketched_preconditioner(lambda vectors: matrix @ vectors, 10, 10, damping=1e-3)
    assert exact.tail == sketched.tail == 0.0 and exact.rank == sketched.rank == 10
    torch.testing.assert_close(exact.eigenvalues, sketched.eigenvalues, rtol=0, atol=1e-12)
    gradient = torch.randn(3, 10, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    torch.testing.assert_close(exact.apply(gradient), sketched.apply(gradient), rtol=1e-8, atol=1e-8)
    # in training: a rank of every live column forms H in one pass; it equals the products' H
    states, inputs, images = _problem()
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), ridge=0.1,
                              optimizer="gauss-newton", lr=1.0, num_samples=B * (T - 1))
    calls = []
    product = module.gauss_newton_product
    module.gauss_newton_product = lambda vectors: calls.append(vectors.shape) or product(vectors)
    _trainer(1).fit(module, _full_batch(states, inputs, images))
    assert calls == []  # the default rank holds every column here: no sketch products
    hessian = module.gauss_newton_matrix()
    eye = torch.eye(hessian.shape[0], dtype=torch.float64)
    torch.testing.assert_close(hessian, product(eye), rtol=1e-10, atol=1e-12)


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
    with pytest.raises(OptionError, match="rank: "):
        ObserverTraining(observer, optimizer="gauss-newton", rank=0)
    with pytest.raises(OptionError, match="inner_max_iter: "):
        ObserverTraining(observer, optimizer="gauss-newton", inner_max_iter=0)
    with pytest.raises(OptionError, match="inner_tol: "):
        ObserverTraining(observer, optimizer="gauss-newton", inner_tol=0.0)
    optimizer = ObserverTraining(observer, l1=0.1, optimizer="gauss-newton", inner_max_iter=7, num_samples=10,
                                 inner_tol=1e-9).configure_optimizers()
    assert (optimizer.inner_max_iter, optimizer.inner_tol) == (7, 1e-9)
    with pytest.raises(OptionError, match="l1_dynamics: LinearObserver declares no dynamics blocks"):
        ObserverTraining(observer, l1=0.1, l1_dynamics=0.1, optimizer="gauss-newton")
    sensor = SensorFilterObserver(A=0.5 * torch.eye(4), B=torch.ones(4, 1), C=torch.eye(2, 4), process_cov=torch.eye(4),
                                  obs_dim=12)
    with pytest.raises(OptionError, match="optimizer: 'gauss-newton' needs an observer linear in its parameters"):
        ObserverTraining(sensor, optimizer="gauss-newton")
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


def test_the_metric_prox_agrees_with_cvxpy():
    """The inner problem alone: argmin_w ½ tr((w - x₀) Q (w - x₀)ᵀ) + Σ l1_c |w_c| + ι(||w[:, :3]||_2 <= r)."""
    import cvxpy as cp

    generator = torch.Generator().manual_seed(4)
    m, r = 9, 4
    basis = torch.linalg.qr(torch.randn(m, r, generator=generator, dtype=torch.float64)).Q
    curvatures = torch.tensor([300.0, 20.0, 1.0, 0.05], dtype=torch.float64)
    tail = 0.2
    point = torch.randn(3, m, generator=generator, dtype=torch.float64)
    l1 = torch.cat([torch.zeros(4, dtype=torch.float64), torch.full((5,), 0.3, dtype=torch.float64)])
    term = ProximalTerm(l1=l1, ball=slice(0, 3), radius=0.5)
    found = metric_prox(point, basis, curvatures, tail, term, MetricProxState(), tol=1e-10, max_iter=20000)
    metric = basis @ torch.diag(curvatures - tail) @ basis.t() + tail * torch.eye(m, dtype=torch.float64)
    w = cp.Variable((3, m))
    root = torch.linalg.cholesky(metric).numpy()
    loss = 0.5 * cp.sum_squares((w - point.numpy()) @ root) + cp.sum(cp.abs(w) @ l1.numpy())
    cp.Problem(cp.Minimize(loss), [cp.sigma_max(w[:, :3]) <= 0.5]).solve(solver="CLARABEL")
    reached = 0.5 * torch.trace((found - point) @ metric @ (found - point).t()) + (found.abs() @ l1).sum()
    assert float(reached) <= loss.value * (1 + 1e-9)  # no worse than cvxpy's optimum
    np.testing.assert_allclose(found.numpy(), w.value, atol=1e-4)  # (flat along the 0.05 curvature)
    assert float(torch.linalg.matrix_norm(found[:, :3], ord=2)) <= 0.5 + 1e-12
    assert int((found[:, 3:] == 0).sum()) == int((np.abs(w.value[:, 3:]) < 1e-6).sum()) > 0


class _Steps(pl.Callback):
    def __init__(self, gain):
        self.gain, self.norms, self.zeros = gain, [], []

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_index):
        self.norms.append(float(spectral_norm(module.observer.internal_dynamics(self.gain))))
        self.zeros.append(int((module.observer.L == 0).sum()))


@pytest.mark.parametrize("constrained", [False, True])
def test_the_proximal_gauss_newton_step_reaches_admm_with_l1_and_the_ball(constrained):
    states, inputs, images = _problem()
    gain = torch.tensor([[0.3, -0.5, 0.2, 0.1]], dtype=torch.float64)
    options = dict(l1=2.0, ridge=0.1, **(dict(max_norm=0.05, gain=gain) if constrained else {}))
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    closed.fit(states, inputs, images, **options, solver="admm", tol=1e-10, max_iter=100_000)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), **options,
                              optimizer="gauss-newton", rank=12, lr=1.0, momentum=0.6, num_samples=B * (T - 1))
    steps = _Steps(gain)
    _trainer(40, [steps]).fit(module, _full_batch(states, inputs, images))  # a sketch of rank 12 of 36
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-6 * closed.fit_report.objective
    assert min(steps.zeros) > 0 and (module.observer.L != 0).eq(closed.L != 0).all()  # exact zeros, the same support
    if constrained:  # every step inside the ball, which is active (0.077 unconstrained)
        assert max(steps.norms) <= 0.05 + 1e-12 and steps.norms[-1] == pytest.approx(0.05, rel=1e-9)


def test_the_koopman_observer_trains_with_the_authors_l1_on_every_block():
    generator = torch.Generator().manual_seed(5)
    lifting = StateLifting(2) + ChebyshevLifting(orders=[2, 3], ranges=[(-3.0, 3.0), (-3.0, 3.0)], components=[0, 1])
    states = torch.randn(5, 25, 2, generator=generator, dtype=torch.float64)
    inputs = torch.randn(5, 24, 1, generator=generator, dtype=torch.float64)
    images = torch.rand(5, 25, 8, generator=generator, dtype=torch.float64)
    options = dict(l1=2e-2, l1_dynamics=3.0, ridge=1e-3, ridge_dynamics=1e-3)
    closed = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double()
    closed.fit(states, inputs, images, **options, tol=1e-12, max_iter=100_000)
    module = ObserverTraining(KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double(), **options,
                              optimizer="gauss-newton", rank=16, lr=1.0, momentum=0.6, num_samples=5 * 24)
    _trainer(40).fit(module, DataLoader(TrajectoryWindows(states, inputs, images), batch_size=5 * 24))
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-6 * closed.fit_report.objective
    zeros = lambda observer: int(sum((block == 0).sum() for block in observer.dynamics_gains()))  # noqa: E731
    assert zeros(module.observer) == zeros(closed) > 0  # L1 on the dynamics, exactly


def test_the_proximal_gauss_newton_step_descends_on_minibatches():
    states, inputs, images = _problem()
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    closed.fit(states, inputs, images, l1=2.0, ridge=0.1, solver="admm", tol=1e-10, max_iter=100_000)
    module = ObserverTraining(LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double(), l1=2.0, ridge=0.1,
                              optimizer="gauss-newton", lr=1.0, lr_decay=0.8, rank=16, num_samples=B * (T - 1))
    loader = DataLoader(TrajectoryWindows(states, inputs, images), batch_size=None,
                        sampler=EpochBatches(B * (T - 1), 36, seed=3))  # 4 steps an epoch
    _trainer(20).fit(module, loader)
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 2e-3 * closed.fit_report.objective
    assert int((module.observer.L == 0).sum()) > 0


def test_columns_that_stay_black_are_left_out_of_the_step_and_set_to_their_optimum():
    states, inputs, images = _problem()
    images = images.clone()
    images[..., :5] = 0.0  # five pixels that never light: the loss does not depend on their gains
    closed = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    closed.fit(states, inputs, images, l1=2.0, ridge=0.1, solver="admm", tol=1e-10, max_iter=100_000)
    observer = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).double()
    with torch.no_grad():
        observer.L.fill_(0.3)
    module = ObserverTraining(observer, l1=2.0, ridge=0.1, optimizer="gauss-newton", rank=64, lr=1.0,
                              num_samples=B * (T - 1))
    _trainer(3).fit(module, _full_batch(states, inputs, images))
    head_width = 4 + 1 + PIXELS + 1
    assert module.live.tolist() == [*range(5), *range(10, head_width)]  # [A, B] then the lit pixels and d
    assert bool((observer.L[:, :5] == 0).all())
    reached = full_objective(module, states, inputs, images)
    assert abs(reached - closed.fit_report.objective) <= 1e-9 * closed.fit_report.objective
