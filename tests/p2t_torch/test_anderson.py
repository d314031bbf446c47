"""Anderson acceleration of ADMM's fixed point: a linear map solved exactly, and the same certified optimum."""

import pytest
import torch

from p2t_torch import LinearObserver
from p2t_torch.errors import OptionError
from p2t_torch.solvers.anderson import AndersonAcceleration


def test_a_linear_contraction_is_solved_in_dimension_plus_one_steps():
    """On ``T(v) = A v + b`` type-II Anderson with memory ``d`` is GMRES on ``(I - A) v = b``: exact after
    ``d + 1`` steps, where the plain iteration (spectral radius 0.99) is still far."""
    generator = torch.Generator().manual_seed(0)
    basis, _ = torch.linalg.qr(torch.randn(4, 4, generator=generator, dtype=torch.float64))
    matrix = basis @ torch.diag(torch.tensor([0.99, 0.9, 0.5, -0.7], dtype=torch.float64)) @ basis.mT
    offset = torch.randn(4, generator=generator, dtype=torch.float64)
    fixed = torch.linalg.solve(torch.eye(4, dtype=torch.float64) - matrix, offset)
    accelerate = AndersonAcceleration(4)
    point, plain = torch.zeros(4, dtype=torch.float64), torch.zeros(4, dtype=torch.float64)
    for _ in range(6):
        point = accelerate.step(point, matrix @ point + offset)
        plain = matrix @ plain + offset
    assert float((point - fixed).norm()) < 1e-8 * float(fixed.norm())
    assert float((plain - fixed).norm()) > 0.1 * float(fixed.norm())


def test_the_safeguard_restarts_when_a_residual_grows():
    accelerate = AndersonAcceleration(3)
    point = torch.zeros(2, dtype=torch.float64)
    accelerate.step(point, torch.ones(2, dtype=torch.float64))
    accelerate.step(torch.ones(2, dtype=torch.float64), torch.full((2,), 1.1, dtype=torch.float64))
    assert accelerate.filled == 1
    # residual 0.71 against 0.14: past SAFEGUARD (1.5x), below REJECT (10x): a restart from the plain image
    grown = accelerate.step(torch.zeros(2, dtype=torch.float64), torch.full((2,), 0.5, dtype=torch.float64))
    assert accelerate.filled == 0 and torch.equal(grown, torch.full((2,), 0.5, dtype=torch.float64))
    assert accelerate.rejections == 0


def test_an_extrapolated_point_whose_residual_explodes_is_dropped_for_the_plain_image():
    accelerate = AndersonAcceleration(3)
    f64 = dict(dtype=torch.float64)
    accelerate.step(torch.zeros(2, **f64), torch.ones(2, **f64))
    extrapolated = accelerate.step(torch.ones(2, **f64), torch.tensor([1.5, 1.2], **f64))
    assert not torch.equal(extrapolated, torch.tensor([1.5, 1.2], **f64))  # a real extrapolation
    back = accelerate.step(extrapolated, extrapolated + 100.0)  # residual 141 against 0.54 before
    assert torch.equal(back, torch.tensor([1.5, 1.2], **f64)) and accelerate.rejections == 1
    assert accelerate.filled == 0


@pytest.mark.parametrize("options", [dict(l1=0.1, max_norm=0.3), dict(l1=0.1)], ids=["l1+ball", "l1"])
def test_accelerated_and_plain_admm_certify_the_same_optimum(noisy_small_problem, options):
    system, states, inputs, images = noisy_small_problem
    gain = {"gain": system.K} if "max_norm" in options else {}
    reports = {}
    for memory in (0, 10):
        observer = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double()
        observer.fit(states, inputs, images, solver="admm", tol=1e-8, max_iter=100_000, acceleration=memory,
                     **options, **gain)
        reports[memory] = observer.fit_report
    plain, accelerated = reports[0], reports[10]
    assert accelerated.converged and plain.converged
    assert accelerated.objective == pytest.approx(plain.objective, rel=1e-7)
    assert abs(accelerated.objective - plain.objective) <= plain.gap + accelerated.gap


def test_a_bad_memory_is_refused(noisy_small_problem):
    _, states, inputs, images = noisy_small_problem
    observer = LinearObserver(state_dim=3, obs_dim=20, input_dim=1).double()
    with pytest.raises(OptionError, match="acceleration: expected an int >= 0"):
        observer.fit(states, inputs, images, l1=0.1, solver="admm", acceleration=-1)
    with pytest.raises(OptionError, match="does not take option"):
        observer.fit(states, inputs, images, l1=0.1, solver="fista", acceleration=5)
