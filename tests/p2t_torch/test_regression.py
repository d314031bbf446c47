import numpy as np
import pytest
import torch

from p2t_torch.regression import partial_ridge_lstsq


def _reference(free, penalised, targets, ridge):
    """Independent: numpy lstsq on the augmented system [Z Y; 0 sqrt(ridge) I] (full rank cases)."""
    n_free, n_pen = free.shape[1], penalised.shape[1]
    design = np.block([[free, penalised], [np.zeros((n_pen, n_free)), np.sqrt(ridge) * np.eye(n_pen)]])
    rhs = np.vstack([targets, np.zeros((n_pen, targets.shape[1]))])
    coef = np.linalg.lstsq(design, rhs, rcond=None)[0]
    return coef[:n_free], coef[n_free:]


@pytest.mark.parametrize("num_samples,num_pixels,ridge", [(50, 10, 0.0), (50, 10, 0.3), (12, 40, 0.3)])
def test_partial_ridge_matches_augmented_lstsq(num_samples, num_pixels, ridge):
    rng = np.random.default_rng(0)
    free = np.hstack([rng.normal(size=(num_samples, 2)), np.ones((num_samples, 1))])
    penalised = rng.normal(size=(num_samples, num_pixels))
    targets = rng.normal(size=(num_samples, 3))
    fit = partial_ridge_lstsq(*(torch.from_numpy(a) for a in (free, penalised, targets)), ridge=ridge)
    expected_free, expected_pen = _reference(free, penalised, targets, ridge)
    np.testing.assert_allclose(fit.penalised.numpy(), expected_pen, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fit.free.numpy(), expected_free, rtol=1e-8, atol=1e-10)


def test_wide_unregularised_is_minimum_norm_interpolant():
    rng = np.random.default_rng(1)
    free = np.ones((15, 1))
    penalised = rng.normal(size=(15, 60))
    targets = rng.normal(size=(15, 2))
    fit = partial_ridge_lstsq(*(torch.from_numpy(a) for a in (free, penalised, targets)))
    assert float(fit.residual.abs().max()) < 1e-9
    centred = penalised - penalised.mean(0)
    expected = np.linalg.pinv(centred) @ (targets - targets.mean(0))
    np.testing.assert_allclose(fit.penalised.numpy(), expected, atol=1e-9)


def _bright_background_problem(samples=30_000, pixels=60, seed=0):
    """Frames on a bright background that each pixel leaves in a few percent of the samples, an offset column."""
    generator = torch.Generator().manual_seed(seed)
    states = torch.randn(samples, 3, generator=generator, dtype=torch.float64)
    drive = states @ torch.randn(3, pixels, generator=generator, dtype=torch.float64)
    codes = torch.where(drive > 1.5, 180 + (10 * drive).clamp(max=60).round(), torch.full_like(drive, 240.0))
    codes = (codes + torch.randint(-1, 2, codes.shape, generator=generator)).clamp(0, 255).to(torch.uint8)
    free = torch.cat([states, torch.ones(samples, 1, dtype=torch.float64)], 1)
    targets = (states @ torch.randn(3, 2, generator=generator, dtype=torch.float64)
               + codes.double() @ torch.randn(pixels, 2, generator=generator, dtype=torch.float64) / 255e3)
    return free, codes, targets


def test_the_fit_on_codes_does_not_depend_on_the_order_of_the_samples():
    free, codes, targets = _bright_background_problem()
    order = torch.randperm(free.shape[0], generator=torch.Generator().manual_seed(1))
    first, second = (partial_ridge_lstsq(free[rows], codes[rows].double() / 255, targets[rows], 1e-6,
                                         codes=codes[rows]) for rows in (torch.arange(free.shape[0]), order))
    # float64 sample sums and the uncentred Gram gave 1.4e-8 here; centred codes and exact products 1.6e-10
    assert float((first.penalised - second.penalised).norm() / first.penalised.norm()) < 2e-9
    reference = _reference(free.numpy(), codes.double().numpy() / 255, targets.numpy(), 1e-6)[1]
    np.testing.assert_allclose(first.penalised.numpy(), reference, rtol=1e-5, atol=1e-6)
