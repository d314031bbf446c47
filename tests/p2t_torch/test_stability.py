"""The Lyapunov refit and the closed-loop matrix (p2t_torch.stability)."""

import pytest
import torch

from p2t_torch import LinearObserver, certify
from p2t_torch.errors import OptionError
from p2t_torch.linalg import spectral_radius, weighted_spectral_norm
from p2t_torch.stability import closed_loop_matrix, lyapunov_metric, refit_until_certified

f64 = dict(dtype=torch.float64)


def test_lyapunov_metric_certifies_the_scaled_dynamics():
    m = torch.tensor([[1.2, 0.5], [0.0, 0.3]], **f64)  # unstable: rho = 1.2
    p = lyapunov_metric(m, 0.99)
    scaled = m * (0.99 / 1.2)
    torch.testing.assert_close(scaled.mT @ p @ scaled - p, -torch.eye(2, **f64))
    assert float(weighted_spectral_norm(scaled, p)) < 1.0


def test_refit_until_certified_keeps_a_stable_fit_and_refits_an_unstable_one(sketch_data):
    estimates, images = sketch_data
    stable = LinearObserver(state_dim=4, obs_dim=images.shape[-1]).double().fit(estimates, None, images, ridge=1.0)
    before = stable.A.detach().clone()
    result = refit_until_certified(stable, estimates, None, images, ridge=1.0)
    assert result.refits == 0 and result.spectral_radius < 1.0
    assert torch.equal(stable.A.detach(), before)  # a stable fit is kept as it is
    # An observer whose dynamics are made unstable is refitted in its own metric until certified.
    with torch.no_grad():
        stable.A.mul_(1.5 / float(spectral_radius(stable.A.detach())))
    result = refit_until_certified(stable, estimates, None, images, ridge=1.0, l1=1e-3, tol=1e-2)
    assert result.refits >= 1 and certify(stable).spectral_radius < 1.0 and result.spectral_radius < 1.0
    with pytest.raises(OptionError, match=r"target_radius: expected a number in \(0, 1\), found 1.5"):
        refit_until_certified(stable, estimates, None, images, target_radius=1.5)


def test_closed_loop_matrix_pencil_and_paper():
    # Scalar plant x' = a x + b u, camera y = c x, student x̂' = m x̂ + l y', u = -k x̂:
    # [[a, -b k], [l c a, m - l c b k]].
    a, b, c, k, m, gain = 1.1, 0.5, 2.0, 0.8, 0.3, 0.25
    t = lambda v: torch.tensor([[v]], **f64)  # noqa: E731
    closed = closed_loop_matrix(t(a), t(b), t(k), t(m), t(gain), t(c))
    expected = torch.tensor([[a, -b * k], [gain * c * a, m - gain * c * b * k]], **f64)
    torch.testing.assert_close(closed, expected)
