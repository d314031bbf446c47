import cv2
import numpy as np
import pytest
from p2t.envs.image_ops import (
    Brightness,
    CameraShift,
    Crop,
    GaussianBlur,
    Occlusion,
    OtsuThreshold,
    Pipeline,
    PixelNoise,
    Resize,
    hardware_preprocessing,
)

from p2t_torch.errors import OptionError


def bar_frame(height=20, width=30, column=10):
    """A dark frame with a bright 4-pixel-wide vertical bar starting at ``column``, and a dim halo."""
    frame = np.full((height, width), 10, dtype=np.uint8)
    frame[:, column - 1:column + 5] = 60
    frame[:, column:column + 4] = 220
    return frame


def test_otsu_separates_bar_from_background_and_halo():
    out = Pipeline([OtsuThreshold()])(bar_frame())
    assert set(np.unique(out)) == {0, 255}
    assert (out[:, 10:14] == 255).all() and (out[:, :9] == 0).all() and (out[:, 15:] == 0).all()


def test_otsu_of_a_flat_frame_is_black():
    assert (Pipeline([OtsuThreshold()])(np.full((5, 6), 77, np.uint8)) == 0).all()


def test_blur_matches_opencv_and_keeps_mass():
    frame = bar_frame()
    out = Pipeline([GaussianBlur(5, 1.0)])(frame)
    np.testing.assert_array_equal(out, cv2.GaussianBlur(frame, (5, 5), 1.0))
    assert abs(int(out.astype(int).sum()) - int(frame.astype(int).sum())) < 0.01 * frame.astype(int).sum()


def test_crop_and_resize_shapes():
    pipeline = Pipeline([Crop(2, 3, 10, 20), Resize(5, 10)])
    assert pipeline.output_shape((20, 30)) == (5, 10)
    out = pipeline(bar_frame())
    assert out.shape == (5, 10) and out.dtype == np.uint8
    # the crop keeps exactly the chosen window
    np.testing.assert_array_equal(Pipeline([Crop(2, 3, 10, 20)])(bar_frame()), bar_frame()[2:12, 3:23])


def test_crop_too_large_is_refused():
    with pytest.raises(OptionError, match="do not fit a 20x30 frame"):
        Pipeline([Crop(15, 0, 10, 5)]).output_shape((20, 30))


def test_occlusion_covers_the_requested_area_and_stays_put_within_an_episode():
    frame = np.full((40, 50), 200, dtype=np.uint8)
    pipeline = Pipeline([Occlusion(area=0.2)], seed=3)
    pipeline.reset(0, frame.shape)
    first, second = pipeline(frame), pipeline(frame)
    np.testing.assert_array_equal(first, second)
    assert abs((first == 0).mean() - 0.2) < 0.02
    pipeline.reset(1, frame.shape)
    assert not np.array_equal(pipeline(frame), first)  # a new episode moves the occluder


def test_fixed_occlusion_position():
    frame = np.full((10, 10), 255, dtype=np.uint8)
    out = Pipeline([Occlusion(area=0.04, position=(0.0, 0.0))])(frame)
    assert (out[:2, :2] == 0).all() and (out == 0).sum() == 4


def test_noise_is_seeded_and_changes_every_frame():
    frame = np.full((8, 8), 100, dtype=np.uint8)
    a, b = Pipeline([PixelNoise(5.0)], seed=1), Pipeline([PixelNoise(5.0)], seed=1)
    a.reset(7, frame.shape), b.reset(7, frame.shape)
    first_a, first_b = a(frame), b(frame)
    np.testing.assert_array_equal(first_a, first_b)
    assert not np.array_equal(a(frame), first_a)
    assert 3.0 < float(np.std(first_a.astype(float))) < 7.0


def test_brightness_clips():
    out = Pipeline([Brightness(gain=2.0, offset=-10.0)])(np.array([[0, 100, 200]], dtype=np.uint8))
    np.testing.assert_array_equal(out, [[0, 190, 255]])


def test_camera_shift_moves_the_image_right_and_down():
    frame = np.zeros((10, 12), dtype=np.uint8)
    frame[4, 5] = 255
    out = Pipeline([CameraShift(rows=1, columns=2)])(frame)
    assert out[5, 7] == 255 and out.sum() == 255


def test_spec_round_trip_rebuilds_the_same_pipeline():
    pipeline = Pipeline([*hardware_preprocessing(), Occlusion(0.1, count=2), PixelNoise(3.0), CameraShift(0, -1)],
                        seed=5)
    rebuilt = Pipeline.from_spec(pipeline.spec())
    frame = bar_frame()
    pipeline.reset(2, frame.shape), rebuilt.reset(2, frame.shape)
    np.testing.assert_array_equal(pipeline(frame), rebuilt(frame))
    assert rebuilt.spec() == pipeline.spec()


@pytest.mark.parametrize(("make", "message"), [
    (lambda: GaussianBlur(4), "kernel: expected an odd int"),
    (lambda: Occlusion(area=1.5), r"area: expected a number in \[0, 1\]"),
    (lambda: PixelNoise(std=-1.0), "std: expected a number"),
    (lambda: Pipeline.from_spec({"ops": [{"kind": "sepia"}]}), "unknown kind 'sepia'"),
    (lambda: Pipeline.from_spec({"ops": [{"kind": "blur", "radius": 3}]}), "image op 'blur'"),
    (lambda: Pipeline([np.zeros(3)]), "expected image operations"),
    (lambda: Pipeline([OtsuThreshold()])(np.zeros((4, 4), np.float32)), "expected a uint8 array"),
])
def test_bad_options_are_refused(make, message):
    with pytest.raises(OptionError, match=message):
        make()
