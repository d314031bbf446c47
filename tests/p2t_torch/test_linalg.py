from fractions import Fraction

import numpy as np
import pytest
import scipy.linalg
import torch

from p2t_torch.errors import DtypeError, OptionError, ShapeError
from p2t_torch.linalg import (
    code_product,
    columns_product,
    gram,
    integer_gram,
    orthonormal_range,
    project_spectral_ball,
    psd_solve,
    solve_discrete_lyapunov,
    spd_power,
    spectral_norm,
    spectral_radius,
    transposed_product,
    weighted_spectral_norm,
)


def test_spectral_norm_and_radius_pencil_and_paper():
    # [[0, 2], [0, 0]]: nilpotent (rho = 0) but ||.||_2 = 2.
    m = torch.tensor([[0.0, 2.0], [0.0, 0.0]], dtype=torch.float64)
    assert float(spectral_radius(m)) == pytest.approx(0.0, abs=1e-12)
    assert float(spectral_norm(m)) == pytest.approx(2.0)


def test_projection_clips_singular_values():
    m = torch.diag(torch.tensor([2.0, 0.3], dtype=torch.float64))
    rotation = torch.tensor([[0.6, -0.8], [0.8, 0.6]], dtype=torch.float64)
    projected = project_spectral_ball(rotation @ m @ rotation.T, 1.0)
    clipped = torch.diag(torch.tensor([1.0, 0.3], dtype=torch.float64))
    torch.testing.assert_close(projected, rotation @ clipped @ rotation.T)
    inside = 0.5 * rotation
    torch.testing.assert_close(project_spectral_ball(inside, 1.0), inside)


def test_lyapunov_matches_scipy_and_certifies():
    generator = torch.Generator().manual_seed(0)
    m = torch.randn(5, 5, generator=generator, dtype=torch.float64)
    m = 0.9 * m / spectral_radius(m)
    p = solve_discrete_lyapunov(m, torch.eye(5, dtype=torch.float64))
    # scipy solves A X A^H - X + Q = 0; with A = M^T that is M^T X M - X + Q = 0.
    expected = scipy.linalg.solve_discrete_lyapunov(m.T.numpy(), np.eye(5))
    np.testing.assert_allclose(p.numpy(), expected, rtol=1e-10, atol=1e-10)
    norm = float(weighted_spectral_norm(m, p))
    assert norm < 1.0
    assert norm == pytest.approx(np.sqrt(1 - 1 / np.linalg.eigvalsh(expected).max()), rel=1e-9)


def test_psd_solve_is_pinv_for_singular_gram():
    generator = torch.Generator().manual_seed(1)
    factor = torch.randn(6, 3, generator=generator, dtype=torch.float64)
    gram = factor @ factor.T  # rank 3
    rhs = torch.randn(6, 2, generator=generator, dtype=torch.float64)
    torch.testing.assert_close(psd_solve(gram, rhs), torch.linalg.pinv(gram, hermitian=True) @ rhs)
    torch.testing.assert_close(psd_solve(gram, rhs, ridge=0.5),
                               torch.linalg.solve(gram + 0.5 * torch.eye(6, dtype=torch.float64), rhs))


def test_spd_power_and_range():
    p = torch.tensor([[4.0, 0.0], [0.0, 9.0]], dtype=torch.float64)
    torch.testing.assert_close(spd_power(p, 0.5), torch.diag(torch.tensor([2.0, 3.0], dtype=torch.float64)))
    with pytest.raises(OptionError, match="^weight: expected a positive-definite"):
        spd_power(-p, 0.5)
    with pytest.raises(OptionError, match="^P: expected a positive-definite"):
        spd_power(-p, 0.5, name="P")
    z = torch.tensor([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]], dtype=torch.float64)
    assert orthonormal_range(z).shape == (3, 1)


@pytest.mark.parametrize("columns,blocks", [(7, 4), (600, 4), (600, 3), (601, 5)])
def test_blocked_gram_matches_numpy(columns, blocks):
    generator = np.random.default_rng(columns + blocks)
    matrix = generator.standard_normal((50, columns))
    expected = matrix.T @ matrix
    result = gram(torch.from_numpy(matrix), blocks=blocks).numpy()
    np.testing.assert_allclose(result, expected, rtol=1e-12, atol=1e-10)
    assert np.array_equal(result, result.T)


@pytest.mark.parametrize("columns,blocks", [(7, 4), (600, 4), (601, 5)])
def test_gram_is_symmetric_even_when_the_kernel_is_not(monkeypatch, columns, blocks):
    # Some BLAS kernels (seen on an AVX2-only EPYC) give X^T X with a last-bit asymmetry: stand one in.
    import p2t_torch.linalg as linalg

    def lopsided(left, right):
        product = left @ right
        return product + 1e-9 * torch.triu(torch.ones_like(product), diagonal=1) if product.shape[0] > 1 else product

    monkeypatch.setattr(linalg, "_product", lopsided)
    matrix = torch.from_numpy(np.random.default_rng(3).standard_normal((40, columns)))
    result = gram(matrix, blocks=blocks)
    assert torch.equal(result, result.mT)
    torch.testing.assert_close(result, matrix.mT @ matrix, rtol=0, atol=1e-8)
    torch.linalg.cholesky(result[:5, :5] + torch.eye(5, dtype=result.dtype))  # what Cholesky reads is symmetric


def test_gram_of_a_transposed_view_is_the_outer_product():
    matrix = torch.arange(12.0, dtype=torch.float64).reshape(3, 4)
    assert torch.equal(gram(matrix.mT, min_size=2, blocks=2), matrix @ matrix.mT)
    assert torch.equal(gram(matrix), matrix.mT @ matrix)


@pytest.mark.parametrize("rows,columns,rows_per_block",
                         [(1, 1, 1 << 16), (300, 37, 1 << 16), (300, 37, 7), (40, 3, 40)])
def test_integer_gram_is_exact(rows, columns, rows_per_block):
    generator = np.random.default_rng(rows + columns)
    codes = generator.integers(0, 256, size=(rows, columns), dtype=np.uint8)
    codes[: rows // 2, 0] = 255  # the extremes of the code range: S = Q - 128 spans -128..127
    codes[rows // 2:, -1] = 0
    expected = codes.astype(np.int64).T @ codes.astype(np.int64)  # independent: numpy, int64
    result = integer_gram(torch.from_numpy(codes), rows_per_block=rows_per_block)
    assert result.dtype == torch.float64
    np.testing.assert_array_equal(result.numpy(), expected.astype(np.float64))


def test_integer_gram_refuses_other_dtypes():
    with pytest.raises(DtypeError, match="codes: expected a uint8 matrix, found torch.int16"):
        integer_gram(torch.zeros(3, 2, dtype=torch.int16))
    with pytest.raises(OptionError, match="rows_per_block: expected 1..131071, found 131072"):
        integer_gram(torch.zeros(3, 2, dtype=torch.uint8), rows_per_block=131072)


def test_integer_gram_falls_back_to_float64_without_an_int8_kernel(monkeypatch):
    codes = torch.from_numpy(np.random.default_rng(2).integers(0, 256, size=(50, 6), dtype=np.uint8))
    expected = integer_gram(codes)

    def unsupported(*args):
        raise RuntimeError("_int_mm: not implemented for this CPU")

    monkeypatch.setattr(torch, "_int_mm", unsupported)
    assert torch.equal(integer_gram(codes), expected)


@pytest.mark.parametrize("columns", [1, 4, 30])
@pytest.mark.parametrize("helper, reference", [(transposed_product, lambda m, r: m.T @ r),
                                               (columns_product, lambda m, r: m @ r)],
                         ids=["transposed_product", "columns_product"])
def test_layout_helpers_compute_the_plain_product(helper, reference, columns):
    g = torch.Generator().manual_seed(columns)
    rhs = torch.randn(50, columns, generator=g, dtype=torch.float64)
    matrix = torch.rand(50, 200, generator=g, dtype=torch.float64)
    if helper is columns_product:
        matrix = matrix.mT.contiguous()  # (200, 50), row-major
    product = helper(matrix, rhs)
    assert product.shape == (200, columns)
    np.testing.assert_allclose(product.numpy(), reference(matrix.numpy(), rhs.numpy()), rtol=1e-12, atol=1e-12)


def test_code_product_is_the_exact_sum_rounded_and_the_same_in_any_sample_order():
    generator = torch.Generator().manual_seed(0)
    codes = torch.randint(0, 256, (2_000, 3), generator=generator, dtype=torch.uint8)
    values = torch.randn(2_000, 2, generator=generator, dtype=torch.float64) * torch.tensor([1e3, 1e-3])
    values[::7] += 1e6 * values[::7].sign()  # terms of very different sizes: plain float64 sums round here
    product = code_product(codes, values)
    exact = [[sum(Fraction(int(c)) * Fraction(float(v)) for c, v in zip(codes[:, i], values[:, j], strict=True))
              for j in range(2)] for i in range(3)]
    scale = codes.double().mT @ values.abs()  # Σ |c v|: what a float64 dot product errs by N u of
    error = (product - torch.tensor([[float(x) for x in row] for row in exact], dtype=torch.float64)).abs()
    assert bool((error <= 1e-15 * scale).all())
    order = torch.randperm(2_000, generator=generator)
    # exact integer sums, so no dependence on the BLAS kernel or the order: equal, not close
    assert torch.equal(code_product(codes[order], values[order]), product)


def test_code_product_refuses_what_it_cannot_multiply_exactly():
    with pytest.raises(DtypeError, match="expected a 2-d uint8 tensor"):
        code_product(torch.ones(4, 2), torch.ones(4, 1, dtype=torch.float64))
    with pytest.raises(ShapeError, match=r"values: expected \(4, k\)"):
        code_product(torch.ones(4, 2, dtype=torch.uint8), torch.ones(3, 1, dtype=torch.float64))
