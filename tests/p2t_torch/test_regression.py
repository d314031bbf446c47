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
