"""The eigenbasis ADMM for wide L1 fits: against cvxpy, its dual bounds, and its dual extrapolation."""

import cvxpy as cp
import pytest
import torch

from p2t_torch import KoopmanObserver, LinearObserver
from p2t_torch.lifting import ChebyshevLifting, FourierLifting, StateLifting
from p2t_torch.solvers import eigen_admm
from p2t_torch.solvers.eigen_admm import dual_value, extrapolated

f64 = dict(dtype=torch.float64)


def _wide_data(*, batch=2, horizon=12, n=2, p=60, seed=0):
    """Smooth random-walk states seen through ``p`` random pixels: 22 samples, 60 pixels (wide)."""
    g = torch.Generator().manual_seed(seed)
    states = torch.cumsum(0.3 * torch.randn(batch, horizon, n, generator=g, **f64), dim=1)
    inputs = torch.randn(batch, horizon - 1, 1, generator=g, **f64)
    mixing = torch.randn(n, p, generator=g, **f64)
    images = torch.sigmoid(states @ mixing) + 0.05 * torch.rand(batch, horizon, p, generator=g, **f64)
    return states, inputs, images


def _lifting():
    return StateLifting(2) + FourierLifting(orders=[1], periods=[6.0], components=[1]) + ChebyshevLifting(
        orders=[2], ranges=[(-3.0, 3.0)], components=[0])


@pytest.fixture
def eigen_path_taken(monkeypatch):
    """Records the problems that :func:`solve_eigen_admm` solved."""
    taken = []
    solve = eigen_admm.solve_eigen_admm

    def recording(problem, *args, **kwargs):
        taken.append(problem)
        return solve(problem, *args, **kwargs)

    monkeypatch.setattr("p2t_torch.solvers.admm.solve_eigen_admm", recording)
    return taken


@pytest.mark.parametrize("options", [dict(l1=2e-3), dict(l1=2e-3, l1_dynamics=1e-3)], ids=["pixels", "every-block"])
def test_a_wide_koopman_l1_fit_agrees_with_cvxpy(options, eigen_path_taken):
    states, inputs, images = _wide_data()
    fitted = KoopmanObserver(lifting=_lifting(), obs_dim=60, input_dim=1).double()
    fitted.fit(states, inputs, images, **options, tol=1e-7, max_iter=200_000)
    reference = KoopmanObserver(lifting=_lifting(), obs_dim=60, input_dim=1).double()
    reference.fit(states, inputs, images, **options, solver="cvxpy", tol=1e-10)
    assert len(eigen_path_taken) == 1 and fitted.fit_report.converged
    report, optimum = fitted.fit_report, reference.fit_report.objective
    assert report.objective == pytest.approx(optimum, rel=1e-5)
    assert report.objective - optimum <= report.gap + 1e-8 * optimum  # the certificate bounds the suboptimality
    scale = float(reference.L.detach().abs().max())
    torch.testing.assert_close(fitted.L.detach(), reference.L.detach(), rtol=0, atol=5e-3 * scale)


def test_a_wide_linear_l1_fit_agrees_with_cvxpy(eigen_path_taken):
    states, inputs, images = _wide_data(n=3, seed=1)
    fitted = LinearObserver(state_dim=3, obs_dim=60, input_dim=1).double()
    fitted.fit(states, inputs, images, l1=1e-3, tol=1e-7, max_iter=200_000)
    reference = LinearObserver(state_dim=3, obs_dim=60, input_dim=1).double()
    reference.fit(states, inputs, images, l1=1e-3, solver="cvxpy", tol=1e-10)
    assert len(eigen_path_taken) == 1
    assert fitted.fit_report.objective == pytest.approx(reference.fit_report.objective, rel=1e-5)


def test_ridge_or_a_ball_keeps_the_plain_admm(eigen_path_taken):
    states, inputs, images = _wide_data(n=3, seed=1)
    observer = LinearObserver(state_dim=3, obs_dim=60, input_dim=1).double()
    observer.fit(states, inputs, images, l1=1e-3, ridge=1e-2, max_iter=50_000)
    assert not eigen_path_taken and observer.fit_report.converged


def test_every_residual_gives_a_lower_bound():
    # min_l ||X l - t||^2 + lam |l|_1 per column; any residual R, scaled to dual feasibility, bounds it below.
    g = torch.Generator().manual_seed(3)
    design, targets = torch.randn(15, 40, generator=g, **f64), torch.randn(15, 2, generator=g, **f64)
    lam = torch.full((40,), 0.5, **f64)
    optima = []
    for column in range(2):
        coef = cp.Variable(40)
        problem = cp.Problem(cp.Minimize(cp.sum_squares(design.numpy() @ coef - targets[:, column].numpy())
                                         + 0.5 * cp.norm1(coef)))
        optima.append(problem.solve(solver=cp.CLARABEL))
    for trial in range(5):
        residual = torch.randn(15, 2, generator=g, **f64) * (0.1 + trial)
        bound = dual_value(residual, 2.0 * (design.mT @ residual).mT, targets, lam)
        assert bool((bound <= torch.tensor(optima, **f64) + 1e-7).all())
    # At the optimum's own residual the bound is tight.
    coef = cp.Variable(40)
    cp.Problem(cp.Minimize(cp.sum_squares(design.numpy() @ coef - targets[:, 0].numpy())
                           + 0.5 * cp.norm1(coef))).solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12)
    residual = design @ torch.as_tensor(coef.value, **f64) - targets[:, 0]
    tight = dual_value(residual[:, None], 2.0 * (design.mT @ residual)[None], targets[:, :1], lam)
    assert float(tight[0]) == pytest.approx(optima[0], rel=1e-6)


def test_extrapolation_cancels_two_geometric_modes():
    # R_t = R* + 0.5^t v + (-0.3)^t u: the affine combination of R_1..R_3 that zeroes the differences is R*.
    g = torch.Generator().manual_seed(4)
    limit, v, u = (torch.randn(10, 1, generator=g, **f64) for _ in range(3))
    residuals = [limit + 0.5 ** t * v + (-0.3) ** t * u for t in range(4)]
    gradients = [(2.0 * r).mT for r in residuals]  # any linear map of R
    residual, gradient = extrapolated(residuals, gradients)
    torch.testing.assert_close(residual, limit, rtol=0, atol=1e-5)
    torch.testing.assert_close(gradient, (2.0 * residual).mT, rtol=1e-9, atol=1e-9)


def test_float64_steps_alone_reach_the_same_certified_optimum(monkeypatch, eigen_path_taken):
    # STALL_CHECKS = 0 switches the float32 steps off at the first check: every step in float64.
    states, inputs, images = _wide_data(seed=5)
    fits = []
    for stall in (eigen_admm.STALL_CHECKS, 0):
        monkeypatch.setattr(eigen_admm, "STALL_CHECKS", stall)
        observer = KoopmanObserver(lifting=_lifting(), obs_dim=60, input_dim=1).double()
        fits.append(observer.fit(states, inputs, images, l1=2e-3, tol=1e-6, max_iter=200_000).fit_report)
    assert len(eigen_path_taken) == 2 and all(report.converged for report in fits)
    mixed, plain = fits
    assert abs(mixed.objective - plain.objective) <= mixed.gap + plain.gap


def test_rows_that_the_pixels_fit_exactly_stop_at_once(eigen_path_taken):
    # Targets that are an exact sparse pixel combination for one row and zero for another: both still certify.
    g = torch.Generator().manual_seed(6)
    images = torch.rand(2, 12, 60, generator=g, **f64)
    states = torch.zeros(2, 12, 2, **f64)
    states[:, 1:, 0] = 3.0 * images[:, 1:, 7]  # x_{k+1} = 3 y_{k+1, 7}: one pixel, no dynamics
    observer = LinearObserver(state_dim=2, obs_dim=60).double()
    observer.fit(states, None, images, l1=1e-4, tol=1e-6, max_iter=200_000)
    assert len(eigen_path_taken) == 1 and observer.fit_report.converged
    gain = observer.L.detach()
    assert float(gain[1].abs().max()) == 0.0  # the zero row: nothing to explain
    assert float(gain[0, 7]) == pytest.approx(3.0, rel=1e-2)
