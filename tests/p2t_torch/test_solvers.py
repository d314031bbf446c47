"""Pencil-and-paper cases and cross-checks: closed form vs FISTA vs ADMM vs cvxpy (Clarabel, SCS)."""

import numpy as np
import pytest
import torch

from p2t_torch import LinearObserver
from p2t_torch.linalg import spectral_norm, weighted_spectral_norm

TIGHT = {"fista": dict(tol=1e-9, max_iter=200_000), "admm": dict(tol=1e-9, max_iter=200_000),
         "cvxpy": dict(tol=1e-9), "cvxpy-scs": dict(tol=1e-9)}


def _fit(data, solver, **options):
    _, states, inputs, images = data
    observer = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double()
    return observer.fit(states, inputs, images, solver=solver, **options, **TIGHT[solver]).fit_report


def test_scalar_lasso_pencil_and_paper():
    # One state, no dynamics to learn (x_1 = 0), one pixel: minimise sum (l y_b + d - t_b)^2 + lam |l|.
    # Centred: l = S(sum y~ t~, lam / 2) / sum y~^2 (S the soft threshold), d = mean(t) - l mean(y).
    y = torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64)
    t = torch.tensor([0.1, 0.9, 2.2, 2.8], dtype=torch.float64)
    lam = 1.0
    states = torch.stack([torch.zeros(4, dtype=torch.float64), t], dim=1).unsqueeze(-1)  # (4, 2, 1)
    images = torch.stack([torch.zeros(4, dtype=torch.float64), y], dim=1).unsqueeze(-1)
    yc, tc = y - y.mean(), t - t.mean()
    expected = float(max(float(yc @ tc) - lam / 2, 0.0) / float(yc @ yc))
    for solver in ("fista", "admm", "cvxpy"):
        observer = LinearObserver(state_dim=1, obs_dim=1).double()
        observer.fit(states, None, images, l1=lam, solver=solver, **TIGHT[solver])
        # A gap of tol * F bounds the objective; the arguments are then within ~sqrt(tol).
        assert float(observer.L.detach()) == pytest.approx(expected, abs=1e-5), solver
        assert float(observer.d.detach()) == pytest.approx(float(t.mean()) - expected * float(y.mean()), abs=1e-5)


def test_scalar_constraint_is_active_with_equality():
    # x_{k+1} = 0.9 x_k exactly; with |a| <= 0.5 the constrained optimum is a = 0.5 on the boundary.
    x = 0.9 ** torch.arange(10, dtype=torch.float64)
    states = x.reshape(1, 10, 1)
    images = torch.zeros(1, 10, 2, dtype=torch.float64)
    for solver in ("fista", "admm", "cvxpy"):
        observer = LinearObserver(state_dim=1, obs_dim=2).double()
        observer.fit(states, None, images, max_norm=0.5, solver=solver, **TIGHT[solver])
        assert abs(float(observer.A.detach())) <= 0.5 + 1e-12
        assert float(observer.A.detach()) == pytest.approx(0.5, abs=1e-6), solver


@pytest.mark.parametrize("options", [
    dict(l1=0.1),
    dict(l1=0.1, ridge=0.05),
    dict(l1=0.1, max_norm=0.3),
    dict(l1=0.0, ridge=0.1, max_norm=0.3),
    dict(l1=0.05, max_norm=0.3, weighted=True),
], ids=["l1", "l1+ridge", "l1+ball", "ridge+ball", "l1+weighted"])
def test_iterative_solvers_agree_with_cvxpy(noisy_small_problem, options):
    system = noisy_small_problem[0]
    options = dict(options)
    if options.pop("weighted", False):
        options["weight"] = torch.diag(torch.tensor([1.0, 3.0, 0.5], dtype=torch.float64))
    if "max_norm" in options:
        options["gain"] = system.K
    reference = _fit(noisy_small_problem, "cvxpy", **options)
    for solver in ("fista", "admm", "cvxpy-scs"):
        report = _fit(noisy_small_problem, solver, **options)
        assert report.objective == pytest.approx(reference.objective, rel=1e-4), solver
        if report.gap is not None:
            assert report.objective - reference.objective <= report.gap + 1e-9 * reference.objective
        if "max_norm" in options:
            norm = report.weighted_norm if "weight" in options else report.spectral_norm
            assert norm <= options["max_norm"] * (1 + 1e-12)
            assert norm == pytest.approx(options["max_norm"], rel=1e-6), f"{solver}: constraint should be active"


def test_inactive_constraint_changes_nothing(noisy_small_problem):
    system = noisy_small_problem[0]
    free = _fit(noisy_small_problem, "fista", l1=0.1, gain=system.K)
    assert free.spectral_norm < 10.0  # so a ball of radius 10 is inactive
    constrained = _fit(noisy_small_problem, "fista", l1=0.1, max_norm=10.0, gain=system.K)
    assert constrained.objective == pytest.approx(free.objective, rel=1e-7)
    assert constrained.spectral_norm == pytest.approx(free.spectral_norm, rel=1e-4)


def test_cvxpy_and_fista_agree_on_the_constrained_matrices(noisy_small_problem):
    system, states, inputs, images = noisy_small_problem
    fitted = {}
    for solver in ("fista", "cvxpy"):
        observer = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double()
        observer.fit(states, inputs, images, l1=0.1, max_norm=0.3, gain=system.K, solver=solver, **TIGHT[solver])
        fitted[solver] = observer
    dyn = {s: o.internal_dynamics(system.K) for s, o in fitted.items()}
    np.testing.assert_allclose(dyn["fista"].numpy(), dyn["cvxpy"].numpy(), atol=1e-4)
    assert float(spectral_norm(dyn["fista"])) == pytest.approx(0.3, rel=1e-9)
    weight = torch.eye(3, dtype=torch.float64)
    assert float(weighted_spectral_norm(dyn["cvxpy"], weight)) <= 0.3 + 1e-12


def test_auto_resolves_and_fits_are_deterministic(noisy_small_problem):
    _, states, inputs, images = noisy_small_problem
    make = lambda: LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double()  # noqa: E731
    assert make().fit(states, inputs, images).fit_report.solver == "lstsq"
    first = make().fit(states, inputs, images, l1=0.1)
    second = make().fit(states, inputs, images, l1=0.1)
    assert first.fit_report.solver == "admm"
    for name in "ABLd":
        assert torch.equal(getattr(first, name), getattr(second, name))


def _linear_problem(states, pixels, targets, *, l1):
    """The folded linear observer's regression: free blocks ``[x, 1]``, L1 on the pixels."""
    from p2t_torch.regression import PixelBlock, RegressionProblem, Regressors

    blocks = [Regressors("states", states), Regressors("offset", states.new_ones(states.shape[0], 1))]
    return RegressionProblem(targets=targets, blocks=blocks, pixels=PixelBlock(values=pixels, l1=l1))


@pytest.mark.parametrize("samples,width", [(40, 12), (12, 40)])  # the pixel Gram, and Woodbury via N x N
@pytest.mark.parametrize("inverse_after", [None, 0, 2])  # triangular solves only, inverse at once, switch
def test_pixel_solve_matches_numpy(samples, width, inverse_after):
    from p2t_torch.solvers.admm import _PixelSolve
    from p2t_torch.solvers.reduced import ReducedProblem

    generator = torch.Generator().manual_seed(5)
    draw = lambda *shape: torch.randn(*shape, generator=generator, dtype=torch.float64)  # noqa: E731
    problem = _linear_problem(draw(samples, 2), draw(samples, width), draw(samples, 2), l1=0.1)
    reduced = ReducedProblem(problem, space="sample" if samples < width else "pixel")
    assert (reduced.gram_ll is None) == (samples < width)
    states, pixels = problem.block("states").values.numpy(), problem.pixels.values.numpy()
    free = np.hstack([states, np.ones((samples, 1))])  # unconstrained: [x, 1] are projected out
    projected = pixels - free @ np.linalg.lstsq(free, pixels, rcond=None)[0]
    system = 2.0 * projected.T @ projected + 0.3 * np.eye(width)
    solve = _PixelSolve(reduced, 0.3, inverse_after)
    for _ in range(4):
        rows = draw(3, width)
        expected = np.linalg.solve(system, rows.numpy().T).T
        np.testing.assert_allclose(solve(rows).numpy(), expected, rtol=1e-9, atol=1e-11)
    assert (solve.inverse is not None) == (inverse_after is not None)  # 4 uses > 2


def test_pixel_or_sample_space_by_cost():
    from p2t_torch.errors import OptionError
    from p2t_torch.solvers.reduced import ReducedProblem, pixel_space_is_cheaper

    for samples, width in [(3000, 686), (3000, 3000), (12000, 2509), (10, 1)]:
        assert pixel_space_is_cheaper(samples, width, 4)  # tall: every pixel-space term is the smaller
    # 3000 x 3500: pixel 3500^2 3000 + 3500^3/3 + 200*8*3500^2 = 7.06e10 < sample 3000^2 3500 + 3000^3/3
    # + 200*16*3000*3500 = 7.41e10; at 5000 pixels 1.57e11 > 1.02e11.
    assert pixel_space_is_cheaper(3000, 3500, 4)
    assert not pixel_space_is_cheaper(3000, 5000, 4)
    assert not pixel_space_is_cheaper(3000, 20000, 4) and not pixel_space_is_cheaper(300, 4000, 4)
    generator = torch.Generator().manual_seed(0)
    draw = lambda *shape: torch.randn(*shape, generator=generator, dtype=torch.float64)  # noqa: E731
    problem = _linear_problem(draw(10, 2), draw(10, 40), draw(10, 2), l1=0.1)
    assert ReducedProblem(problem).gram_ll is None and ReducedProblem(problem, space="pixel").gram_ll is not None
    with pytest.raises(OptionError, match="space: expected 'auto', 'pixel' or 'sample', found 'dual'"):
        ReducedProblem(problem, space="dual")


@pytest.mark.parametrize("horizon", [12, 80], ids=["wide", "tall"])
def test_a_state_the_data_never_move_still_certifies(horizon):
    # The second state is 0 throughout: its row's residual is 0, and its dual term must be 0, not inf * 0.
    g = torch.Generator().manual_seed(6)
    images = torch.rand(2, horizon, 60, generator=g, dtype=torch.float64)
    states = torch.zeros(2, horizon, 2, dtype=torch.float64)
    states[:, 1:, 0] = 3.0 * images[:, 1:, 7]
    observer = LinearObserver(state_dim=2, obs_dim=60).double()
    observer.fit(states, None, images, l1=1e-4, ridge=1e-3, tol=1e-6, max_iter=20_000)  # ridge: the plain ADMM
    assert observer.fit_report.converged and observer.fit_report.iterations < 1_000
    assert float(observer.L.detach()[1].abs().max()) == 0.0
