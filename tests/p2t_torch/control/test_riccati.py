import math

import numpy as np
import pytest
import scipy.linalg
import torch

from p2t_torch.control import dare_residual, dlqe, dlqr, solve_dare
from p2t_torch.errors import OptionError, ShapeError, SolverError

f64 = dict(dtype=torch.float64)


@pytest.mark.parametrize("a,b,q,r", [(1.0, 1.0, 2.0, 0.5), (1.2, 0.5, 1.0, 3.0), (0.5, 2.0, 0.1, 1.0)])
def test_scalar_dare_pencil_and_paper(a, b, q, r):
    # s = a^2 s - a^2 b^2 s^2 / (r + b^2 s) + q  <=>  b^2 s^2 + (r (1 - a^2) - q b^2) s - q r = 0.
    linear = r * (1 - a * a) - q * b * b
    expected = (-linear + math.sqrt(linear**2 + 4 * b * b * q * r)) / (2 * b * b)
    s = solve_dare(*(torch.tensor([[v]], **f64) for v in (a, b, q, r)))
    assert float(s) == pytest.approx(expected, rel=1e-12)
    if a == 1.0 and b == 1.0:  # the integrator: S = (Q + sqrt(Q^2 + 4 Q R)) / 2
        assert float(s) == pytest.approx((q + math.sqrt(q * q + 4 * q * r)) / 2, rel=1e-12)


def test_double_integrator_against_scipy():
    dt = 0.1
    a = torch.tensor([[1.0, dt], [0.0, 1.0]], **f64)
    b = torch.tensor([[0.5 * dt * dt], [dt]], **f64)
    q, r = torch.diag(torch.tensor([1.0, 0.1], **f64)), torch.tensor([[0.01]], **f64)
    k, s, eigenvalues = dlqr(a, b, q, r)
    expected = scipy.linalg.solve_discrete_are(a.numpy(), b.numpy(), q.numpy(), r.numpy())
    np.testing.assert_allclose(s.numpy(), expected, rtol=1e-10)
    assert float(eigenvalues.abs().max()) < 1.0
    assert float(dare_residual(a, b, q, r, s)) < 1e-10 * float(s.norm())


def test_lqr_rollout_cost_equals_x0_s_x0():
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(4, 4, generator=generator, **f64) * 0.6
    b = torch.randn(4, 2, generator=generator, **f64)
    q, r = torch.eye(4, **f64), 0.5 * torch.eye(2, **f64)
    k, s, _ = dlqr(a, b, q, r)
    x = torch.tensor([1.0, -0.5, 0.3, 2.0], **f64)
    expected = float(x @ s @ x)
    cost = 0.0
    for _ in range(2000):
        u = -k @ x
        cost += float(x @ q @ x + u @ r @ u)
        x = a @ x + b @ u
    assert cost == pytest.approx(expected, rel=1e-10)


def test_batched_dare_matches_one_at_a_time():
    generator = torch.Generator().manual_seed(1)
    a = torch.randn(5, 3, 3, generator=generator, **f64)
    b = torch.randn(5, 3, 1, generator=generator, **f64)
    q, r = torch.eye(3, **f64).expand(5, 3, 3), torch.eye(1, **f64).expand(5, 1, 1)
    batched = solve_dare(a, b, q, r)
    for i in range(5):
        torch.testing.assert_close(batched[i], solve_dare(a[i], b[i], q[i], r[i]))


def test_kalman_gain_against_scipy_dual():
    generator = torch.Generator().manual_seed(2)
    a = torch.randn(4, 4, generator=generator, **f64) * 0.5 + torch.eye(4, **f64) * 0.5
    c = torch.tensor([[1.0, 0, 0, 0], [0, 1.0, 0, 0]], **f64)
    w, v = torch.diag(torch.tensor([1.0, 1, 5, 5], **f64)), torch.diag(torch.tensor([2.0, 2], **f64))
    gains = dlqe(a, c, w, v)
    p = scipy.linalg.solve_discrete_are(a.numpy().T, c.numpy().T, w.numpy(), v.numpy())
    np.testing.assert_allclose(gains.P.numpy(), p, rtol=1e-9)
    expected = p @ c.numpy().T @ np.linalg.inv(c.numpy() @ p @ c.numpy().T + v.numpy())
    np.testing.assert_allclose(gains.filter_gain.numpy(), expected, rtol=1e-9)
    np.testing.assert_allclose(gains.predictor_gain.numpy(), a.numpy() @ expected, rtol=1e-9)
    # The error of the predictor form contracts: rho(A - L_p C) < 1.
    assert float(torch.linalg.eigvals(a - gains.predictor_gain @ c).abs().max()) < 1.0


def test_bad_input():
    a, b = torch.eye(2, **f64), torch.ones(2, 1, **f64)
    q, r = torch.eye(2, **f64), torch.eye(1, **f64)
    with pytest.raises(ShapeError, match=r"A: expected a square matrix \(\.\.\., n, n\), found \(2, 3\)"):
        dlqr(torch.ones(2, 3, **f64), b, q, r)
    with pytest.raises(ShapeError, match=r"B: expected shape \(\.\.\., 2, m\) to match A, found \(3, 1\)"):
        dlqr(a, torch.ones(3, 1, **f64), q, r)
    with pytest.raises(OptionError, match="R: expected a positive definite matrix"):
        dlqr(a, b, q, torch.zeros(1, 1, **f64))
    with pytest.raises(OptionError, match="Q: expected a positive semi-definite matrix"):
        dlqr(a, b, -q, r)
    with pytest.raises(OptionError, match="Q: expected a symmetric matrix"):
        dlqr(a, b, torch.tensor([[1.0, 1.0], [0.0, 1.0]], **f64), r)
    with pytest.raises(ShapeError, match=r"Q: expected shape \(\.\.\., 2, 2\)"):
        dlqr(a, b, torch.eye(3, **f64), r)
    nan = a.clone()
    nan[0, 0] = math.nan
    with pytest.raises(ValueError, match="A: 1 non-finite value"):
        dlqr(nan, b, q, r)
    # An unstable mode that the input cannot reach: not stabilisable.
    unstable = torch.diag(torch.tensor([1.5, 0.5], **f64))
    with pytest.raises(SolverError, match="not stabilisable"):
        dlqr(unstable, torch.tensor([[0.0], [1.0]], **f64), q, r)
