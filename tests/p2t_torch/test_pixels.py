import numpy as np
import pytest
import torch
from p2t.envs.rendering import to_float

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.pixels import as_intensities, centred_gram, check_pixels, code_column_sums, pixel_gram


def test_uint8_codes_read_as_the_renderers_floats():
    codes = np.arange(256, dtype=np.uint8).reshape(16, 16)
    expected = torch.from_numpy(to_float(codes))  # the environment's own uint8 -> float32 conversion
    assert torch.equal(as_intensities(torch.from_numpy(codes), torch.float32), expected)
    floats = torch.rand(3, 4, dtype=torch.float64)
    assert torch.equal(as_intensities(floats, torch.float64), floats)
    assert as_intensities(torch.tensor([255], dtype=torch.uint8), torch.float64).item() == 1.0


@pytest.mark.parametrize("outer", [False, True])
def test_pixel_gram_from_codes_matches_the_float_product(outer):
    generator = torch.Generator().manual_seed(1)
    codes = torch.randint(0, 256, (30, 12), generator=generator, dtype=torch.uint8)
    pixels = codes.double() / 255
    expected = pixels @ pixels.mT if outer else pixels.mT @ pixels
    result = pixel_gram(pixels, codes, outer=outer)
    torch.testing.assert_close(result, expected, rtol=1e-14, atol=1e-13)
    torch.testing.assert_close(pixel_gram(pixels, outer=outer), expected, rtol=1e-14, atol=1e-13)


def test_pixel_checks_name_the_argument():
    with pytest.raises(ShapeError, match="frames: expected floating-point intensities or uint8 codes"):
        check_pixels(torch.zeros(2, dtype=torch.int8), "frames")
    with pytest.raises(ShapeError, match=r"codes: expected the pixels' shape \(3, 2\), found \(2, 3\)"):
        pixel_gram(torch.zeros(3, 2, dtype=torch.float64), torch.zeros(2, 3, dtype=torch.uint8))


def test_synthetic_uint8_frames_are_the_rounded_sketches():
    from p2t_torch.synthetic import image_like_demonstrations

    settings = dict(num_trajectories=3, horizon=12, height=10, width=14, seed=4)
    estimates, floats = image_like_demonstrations(**settings)
    same_estimates, codes = image_like_demonstrations(**settings, frames_dtype=torch.uint8)
    assert codes.dtype == torch.uint8 and torch.equal(same_estimates, estimates)
    assert torch.equal(codes, (floats * 255).round().to(torch.uint8))
    assert 0 < int((codes > 0).sum()) < codes.numel() // 2  # sparse, and not empty


def test_stack_frames_by_hand():
    from p2t_torch.pixels import stack_frames

    observations = torch.arange(2 * 4 * 2).reshape(2, 4, 2)
    stacked = stack_frames(observations, 3)
    assert stacked[0].tolist() == [[0, 1, 0, 1, 0, 1], [0, 1, 0, 1, 2, 3], [0, 1, 2, 3, 4, 5], [2, 3, 4, 5, 6, 7]]
    assert torch.equal(stack_frames(observations, 1), observations)
    with pytest.raises(OptionError, match="frames: expected an int >= 1"):
        stack_frames(observations, 0)


@pytest.mark.parametrize("samples,pixels", [(5_000, 4), (400_000, 2)])  # N Q^T Q below and above 2^53
def test_the_centred_gram_of_codes_is_exact_to_one_rounding(samples, pixels):
    generator = torch.Generator().manual_seed(0)
    codes = torch.full((samples, pixels), 250, dtype=torch.uint8)  # a bright background, changing in a few frames
    codes[torch.rand(samples, pixels, generator=generator) < 0.02] = 90
    wide = codes.to(torch.int64)
    by_hand = samples * (wide.mT @ wide) - torch.outer(wide.sum(0), wide.sum(0))  # N Q^T Q - (Q^T 1)(Q^T 1)^T
    expected = by_hand.double() / (samples * 255 * 255)
    intensities = codes.double() / 255
    centred = centred_gram(pixel_gram(intensities, codes), intensities.sum(0), samples, exact=True)
    torch.testing.assert_close(centred, expected, rtol=4e-16, atol=0)
    # in floating point the shared digits cancel: the same matrix, 5e-11 off at 5,000 frames and 3e-7 at 400,000
    floating = centred_gram(intensities.mT @ intensities, intensities.sum(0), samples, exact=False)
    torch.testing.assert_close(floating, expected, rtol=1e-6, atol=0)


def test_code_column_sums_are_exact_over_many_blocks():
    codes = torch.full((1_000, 3), 255, dtype=torch.uint8)
    codes[::3, 1] = 0
    sums = code_column_sums(codes, rows_per_block=7)
    assert sums.dtype == torch.int64
    assert sums.tolist() == [255_000, 255 * (1_000 - 334), 255_000]
