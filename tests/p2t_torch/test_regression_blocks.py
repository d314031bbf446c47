"""The block regression: penalised blocks beside the pixels, each with its own L1 and ridge weight.

Checked against cvxpy (an independent convex solver of the same program) and, for the closed form,
against numpy's least squares on the augmented system."""

import numpy as np
import pytest
import torch

from p2t_torch.errors import OptionError
from p2t_torch.regression import BallConstraint, Penalised, PixelBlock, RegressionProblem, Regressors, objective
from p2t_torch.solvers import solve

f64 = dict(dtype=torch.float64)


def _problem(samples, pixels, *, l1=(2.0, 0.05), ridge=(0.0, 1e-3), constrained=False, seed=0):
    """Targets (N, 3) from a free offset, a penalised 'dynamics' block (N, 3) and pixels (N, q)."""
    generator = torch.Generator().manual_seed(seed)
    draw = lambda *shape: torch.randn(*shape, generator=generator, **f64)  # noqa: E731
    states = draw(samples, 3)
    images = draw(samples, pixels)
    targets = 0.8 * states + images[:, :3] * 0.5 + 0.1 * draw(samples, 3) + 0.3
    blocks = [Regressors("offset", states.new_ones(samples, 1))]
    penalised = [Penalised("dynamics", states, l1=l1[1], ridge=ridge[1])]
    if constrained:  # the ball then sits on a free copy of the states; 'dynamics' stays penalised
        blocks.append(Regressors("states", draw(samples, 3)))
    constraint = BallConstraint(block="states", radius=0.5) if constrained else None
    return RegressionProblem(targets=targets, blocks=blocks, pixels=PixelBlock(values=images, l1=l1[0], ridge=ridge[0]),
                             constraint=constraint, penalised=penalised)


@pytest.mark.parametrize("samples,pixels", [(60, 20), (15, 40)])  # pixel space, and sample space (wide)
@pytest.mark.parametrize("solver", ["admm", "fista"])
def test_penalised_blocks_with_their_own_weights_match_cvxpy(samples, pixels, solver):
    problem = _problem(samples, pixels)
    reference, _ = solve(problem, "cvxpy", tol=1e-10)
    solution, _ = solve(problem, solver, tol=1e-7, max_iter=200_000)
    best = objective(problem, reference)
    assert objective(problem, solution) == pytest.approx(best, rel=1e-6)
    for name in ("dynamics", "offset"):
        torch.testing.assert_close(solution.coefficients[name], reference.coefficients[name], atol=2e-4, rtol=0)
    torch.testing.assert_close(solution.pixels, reference.pixels, atol=2e-4, rtol=0)
    # The L1 weights differ per block, so the exact zeros do too: the pixels (l1 2) are sparser.
    assert (solution.pixels == 0).float().mean() > (solution.coefficients["dynamics"] == 0).float().mean()


def test_penalised_blocks_under_the_ball_match_cvxpy():
    problem = _problem(60, 20, constrained=True)
    reference, _ = solve(problem, "cvxpy", tol=1e-10)
    solution, _ = solve(problem, "admm", tol=1e-7, max_iter=200_000)
    assert objective(problem, solution) == pytest.approx(objective(problem, reference), rel=1e-6)
    assert float(torch.linalg.matrix_norm(solution.coefficients["states"], ord=2)) <= 0.5 + 1e-12


@pytest.mark.parametrize("samples,pixels", [(60, 20), (15, 40)])
def test_closed_form_with_per_block_ridge_matches_numpy(samples, pixels):
    problem = _problem(samples, pixels, l1=(0.0, 0.0), ridge=(0.3, 2.0))
    solution, name = solve(problem)
    assert name == "lstsq"
    design = np.hstack([problem.penalised[0].values.numpy(), problem.pixels.values.numpy(), np.ones((samples, 1))])
    weights = np.concatenate([np.full(3, 2.0), np.full(pixels, 0.3), [0.0]])  # the offset is free
    augmented = np.vstack([design, np.diag(np.sqrt(weights))])
    rhs = np.vstack([problem.targets.numpy(), np.zeros((design.shape[1], 3))])
    expected = np.linalg.lstsq(augmented, rhs, rcond=None)[0].T
    np.testing.assert_allclose(solution.coefficients["dynamics"].numpy(), expected[:, :3], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(solution.pixels.numpy(), expected[:, 3:3 + pixels], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(solution.coefficients["offset"].numpy(), expected[:, -1:], rtol=1e-8, atol=1e-10)


def test_a_penalised_block_without_l1_among_l1_blocks_is_refused_by_name():
    problem = _problem(60, 20, l1=(2.0, 0.0))
    with pytest.raises(OptionError, match=r"l1: the iterative solvers need l1 > 0 .* found l1 = 0 on \['dynamics'\]"):
        solve(problem, "admm")


def test_block_names_and_the_constrained_block_are_checked():
    problem = _problem(20, 5)
    with pytest.raises(OptionError, match=r"blocks: names must be unique"):
        RegressionProblem(targets=problem.targets, blocks=[*problem.blocks, Regressors("dynamics", problem.targets)],
                          pixels=problem.pixels, penalised=problem.penalised)
    with pytest.raises(OptionError, match=r"constraint: no block named 'A'"):
        RegressionProblem(targets=problem.targets, blocks=problem.blocks, pixels=problem.pixels,
                          constraint=BallConstraint(block="A", radius=1.0))
