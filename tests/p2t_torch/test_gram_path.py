import numpy as np
import pytest
import torch

from p2t_torch import LinearObserver, gram_path
from p2t_torch.errors import OptionError
from p2t_torch.gram_path import calibrated_path, choose_path, float32_fault, int8_fault, resolve_gram_path
from p2t_torch.linalg import FLOAT32_EXACT, _bounded_row_blocks, _integer_gram_float32, integer_gram
from p2t_torch.pixels import pixel_gram


def codes_of(rows, columns, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 256, size=(rows, columns), dtype=np.uint8))


@pytest.mark.parametrize("path", ["int8", "float32", "float64"])
@pytest.mark.parametrize("rows,columns", [(1, 1), (300, 37), (700, 5), (0, 4)])
def test_each_forced_path_is_exact(path, rows, columns):
    codes = codes_of(rows, columns)
    expected = codes.numpy().astype(np.int64).T @ codes.numpy().astype(np.int64)  # independent: numpy int64
    result = integer_gram(codes, path=path)
    assert result.dtype == torch.float64
    np.testing.assert_array_equal(result.numpy(), expected.astype(np.float64))


def test_float64_path_in_row_blocks_is_exact():
    from p2t_torch.linalg import _integer_gram_float64

    codes = codes_of(1000, 9, seed=4)
    expected = codes.numpy().astype(np.int64).T @ codes.numpy().astype(np.int64)
    np.testing.assert_array_equal(_integer_gram_float64(codes, block_bytes=8 * 9 * 256).numpy(), expected)


def test_float32_path_is_exact_past_float32s_integers():
    # 0/255 columns: centred sums of squares ~ 3,000 * 128^2 = 2.9 * 2^24, so one float32 product would
    # sum past 2^24; the path cuts the rows into blocks that stay within it (and the window cuts them too).
    generator = np.random.default_rng(11)
    codes = (generator.integers(0, 2, size=(3000, 6)) * 255).astype(np.uint8)
    codes[:, 0] = 255  # a constant column: centred to zero
    codes[:, 1] = generator.integers(0, 256, size=3000)
    expected = codes.astype(np.int64).T @ codes.astype(np.int64)
    for block_bytes in (64 << 20, 4 * 6 * 700):
        result = _integer_gram_float32(torch.from_numpy(codes), block_bytes=block_bytes)
        np.testing.assert_array_equal(result.numpy(), expected.astype(np.float64))


def test_float32_blocks_keep_every_partial_sum_within_float32s_integers():
    codes = torch.from_numpy((np.random.default_rng(3).integers(0, 2, size=(5000, 4)) * 255).astype(np.uint8))
    shifted = codes.to(torch.float32) - 128.0
    blocks = _bounded_row_blocks(shifted)
    assert len(blocks) >= 5  # 5,000 * ~128^2 is ~4.9 * 2^24
    assert torch.equal(torch.cat(blocks), shifted)  # every row, in order
    for block in blocks:  # Cauchy-Schwarz: every partial sum of S_b^T S_b is within max_j ||s_j||^2
        assert float(block.double().square().sum(dim=0).max()) < FLOAT32_EXACT


def test_a_rounding_float32_kernel_is_never_used(monkeypatch):
    # A reduced-precision kernel that writes (or accumulates) bf16: integer sums past 2^8 are rounded.
    monkeypatch.setattr(gram_path, "_float32_product", lambda left, right: (left @ right).to(torch.bfloat16).float())
    float32_fault.cache_clear()
    try:
        chosen = resolve_gram_path("float32")
        assert chosen.name == "float64"
        assert "float32 products are inexact here" in chosen.reason and "path='float32' is refused" in chosen.reason
        monkeypatch.delenv("P2T_INTEGER_GRAM", raising=False)
        assert resolve_gram_path().name != "float32"
        assert "float32 products are inexact" in resolve_gram_path().reason
    finally:
        float32_fault.cache_clear()


def test_environment_forces_a_path(monkeypatch):
    monkeypatch.setenv("P2T_INTEGER_GRAM", "float64")
    chosen = resolve_gram_path()
    assert chosen.name == "float64" and "P2T_INTEGER_GRAM=float64" in chosen.reason
    monkeypatch.setenv("P2T_INTEGER_GRAM", "int8")
    assert resolve_gram_path().name == ("int8" if int8_fault() is None else "float64")
    assert resolve_gram_path("float64").name == "float64"  # an explicit path wins over the environment
    monkeypatch.setenv("P2T_INTEGER_GRAM", "float32")
    assert resolve_gram_path().name == ("float32" if float32_fault() is None else "float64")
    assert resolve_gram_path(device="meta").name == "float64"
    monkeypatch.setenv("P2T_INTEGER_GRAM", "fast")
    with pytest.raises(OptionError, match="P2T_INTEGER_GRAM: expected one of .*found 'fast'"):
        resolve_gram_path()
    with pytest.raises(OptionError, match="path: expected one of"):
        integer_gram(codes_of(3, 2), path="int4")


def test_calibration_times_both_products_and_is_cached(monkeypatch):
    monkeypatch.delenv("P2T_INTEGER_GRAM", raising=False)
    chosen = calibrated_path(torch.get_num_threads())
    assert chosen.name in ("int8", "float32", "float64")
    assert "calibrated" in chosen.reason and all(name in chosen.reason for name in ("int8", "float32", "float64"))
    assert calibrated_path(torch.get_num_threads()) is chosen  # once per process
    if int8_fault() is None and float32_fault() is None:  # exact kernels: the calibration decides
        assert resolve_gram_path() is chosen
    else:  # an inexact one is never used, whatever the timings say
        refused = {name for name, fault in (("int8", int8_fault()), ("float32", float32_fault())) if fault}
        assert resolve_gram_path().name not in refused


def test_choice_follows_the_measured_times():
    # An AVX2-only EPYC: int8 10.6 s, float64 0.21 s at 3,000 x 2,000; a VNNI/AMX Xeon: 23 vs 119 ms.
    assert choose_path(10.6, 0.21, "EPYC").name == "float64"
    assert choose_path(0.023, 0.119, "Xeon").name == "int8"
    assert choose_path(0.9, 1.0, "close").name == "float64"  # not clearly faster: the plain path
    assert "int8 23.00 ms, float64 119.00 ms" in choose_path(0.023, 0.119, "Xeon").reason
    # with float32 timed as well: the fastest exact candidate, if clearly ahead of float64
    # (this EPYC's calibration: float32 1.82 ms, float64 4.09 ms)
    assert choose_path(0.178, 0.00409, "EPYC", float32_seconds=0.00182).name == "float32"
    assert choose_path(0.023, 0.119, "Xeon", float32_seconds=0.06).name == "int8"
    # float32's path costs up to 1.6x its product: a product at 0.6x float64's would not pay
    assert choose_path(10.6, 0.21, "close", float32_seconds=0.126).name == "float64"
    assert choose_path(0.1, 0.21, "int8 clear", float32_seconds=0.09).name == "float32"  # both clear: the faster
    assert "int8 10600.00 ms, float32 90.00 ms, float64 210.00 ms" in choose_path(10.6, 0.21, "EPYC", 0.09).reason


def test_a_failing_int8_kernel_is_never_used(monkeypatch):
    def unsupported(*args):
        raise RuntimeError("_int_mm: not implemented for this CPU")

    monkeypatch.setattr(torch, "_int_mm", unsupported)
    int8_fault.cache_clear()
    try:
        chosen = resolve_gram_path("int8")
        assert chosen.name == "float64" and "torch._int_mm failed" in chosen.reason
        chosen = resolve_gram_path("auto")
        assert chosen.name != "int8" and "torch._int_mm failed" in chosen.reason
    finally:
        int8_fault.cache_clear()


def test_an_inexact_int8_kernel_is_never_used(monkeypatch):
    # oneDNN capped to AVX2 (no VNNI) sums u8 x s8 pairs in saturating int16: wrong Grams, seen here.
    real = torch._int_mm

    def saturating(left, right):
        return real(left, right).clamp(-(1 << 15), (1 << 15) - 1)

    monkeypatch.setattr(torch, "_int_mm", saturating)
    int8_fault.cache_clear()
    try:
        chosen = resolve_gram_path("int8")
        assert chosen.name == "float64"
        assert "inexact on this CPU" in chosen.reason and "path='int8' is refused" in chosen.reason
        codes = codes_of(300, 37)
        expected = codes.numpy().astype(np.int64).T @ codes.numpy().astype(np.int64)
        np.testing.assert_array_equal(integer_gram(codes, path="int8").numpy(), expected)
    finally:
        int8_fault.cache_clear()


@pytest.mark.parametrize("outer", [False, True])
def test_pixel_gram_is_the_same_on_both_paths(monkeypatch, outer):
    codes = codes_of(120, 30, seed=5)
    pixels = codes.double() / 255
    results = []
    for path in ("int8", "float32", "float64"):
        monkeypatch.setenv("P2T_INTEGER_GRAM", path)
        results.append(pixel_gram(pixels, codes, outer=outer))
    # exact integers on every path, then one division
    assert torch.equal(results[0], results[1]) and torch.equal(results[1], results[2])


def test_fit_report_names_the_path(monkeypatch):
    generator = torch.Generator().manual_seed(0)
    states = torch.randn(3, 20, 2, generator=generator, dtype=torch.float64)
    images = torch.randint(0, 256, (3, 20, 15), generator=generator, dtype=torch.uint8)
    fits = {}
    for path in ("int8", "float32", "float64"):
        monkeypatch.setenv("P2T_INTEGER_GRAM", path)
        observer = LinearObserver(state_dim=2, obs_dim=15).double().fit(states, None, images, ridge=1e-3)
        if path == "float64" or (int8_fault() if path == "int8" else float32_fault()) is None:
            assert observer.fit_report.gram_path == path
            assert "forced by P2T_INTEGER_GRAM" in observer.fit_report.gram_path_reason
        else:  # this CPU's int8 kernel is not exact: never used, and the report says why
            assert observer.fit_report.gram_path == "float64"
            assert (int8_fault() if path == "int8" else float32_fault()) in observer.fit_report.gram_path_reason
        fits[path] = observer.L.detach().clone()
    torch.testing.assert_close(fits["int8"], fits["float64"], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(fits["float32"], fits["float64"], rtol=1e-12, atol=1e-12)
    floats = LinearObserver(state_dim=2, obs_dim=15).fit(states, None, images.double() / 255, ridge=1e-3)
    assert floats.fit_report.gram_path == "float64"
    assert "floating-point frames" in floats.fit_report.gram_path_reason


def test_rounded_float64_gram_is_the_exact_integer_gram(monkeypatch):
    monkeypatch.setenv("P2T_INTEGER_GRAM", "float64")
    codes = codes_of(2000, 7, seed=8)
    codes[:, 0] = 255  # the largest entries: 2000 * 255^2
    pixels = codes.double() / 255
    exact = codes.numpy().astype(np.int64).T @ codes.numpy().astype(np.int64)
    result = pixel_gram(pixels, codes) * 255 * 255
    np.testing.assert_array_equal(result.round().numpy(), exact)
    torch.testing.assert_close(result, torch.from_numpy(exact).double(), rtol=1e-15, atol=0)
