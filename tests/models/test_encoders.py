"""Encoders: output sizes known up front, the fixed preprocessing equal to OpenCV's, bad input named."""

import numpy as np
import pytest
import torch
from p2t.envs.image_ops import GaussianBlur, OtsuThreshold, Pipeline, Resize
from p2t.models import FlattenEncoder, KeypointCNN, PreprocessEncoder, ResNet18Encoder, SmallCNN, encoder_from_spec
from p2t.models.encoders import gaussian_kernel, otsu_threshold

from p2t_torch.errors import OptionError, ShapeError


def _scene(count=4, height=40, width=50, seed=0):
    """Frames like a cart-pole's: a dark pole and cart on a light background, with sensor noise."""
    rng = np.random.default_rng(seed)
    frames = np.full((count, height, width), 200, dtype=np.int64)
    for k in range(count):
        top = rng.integers(5, 20)
        frames[k, top:top + 15, 10 + 5 * k:14 + 5 * k] = 40
        frames[k, 30:36, 5 + 3 * k:25 + 3 * k] = 90
    return np.clip(frames + rng.integers(-20, 21, frames.shape), 0, 255).astype(np.uint8)


def _opencv(frames, ops):
    pipeline, out = Pipeline(ops), []
    for frame in frames:
        pipeline.reset(0, frame.shape)
        out.append(pipeline(frame))
    return np.stack(out).reshape(len(frames), -1).astype(np.float64)


@pytest.mark.parametrize("kernel,sigma", [(5, 0.0), (9, 2.0), (7, 1.3)])
def test_blur_agrees_with_opencv_within_one_grey_level(kernel, sigma):
    frames = _scene()
    encoder = PreprocessEncoder(height=40, width=50, blur_kernel=kernel, blur_sigma=sigma).double()
    ours = encoder(torch.from_numpy(frames)).numpy() * 255
    theirs = _opencv(frames, [GaussianBlur(kernel, sigma)])
    difference = np.abs(ours - theirs)
    assert difference.max() <= 1.0 + 1e-9 and difference.mean() < 0.1  # OpenCV rounds in fixed point


def test_downsampling_and_threshold_agree_with_opencv():
    frames = _scene()
    encoder = PreprocessEncoder(height=40, width=50, blur_kernel=5, downsample=5)
    ours = encoder(torch.from_numpy(frames)).double().numpy() * 255
    theirs = _opencv(frames, [GaussianBlur(5), Resize(8, 10)])
    assert np.abs(ours - theirs).max() <= 1.0 + 1e-6 and encoder.output_dim == 80
    binary = PreprocessEncoder(height=40, width=50, blur_kernel=5, downsample=5, threshold=True)
    ours = binary(torch.from_numpy(frames)).double().numpy()
    theirs = _opencv(frames, [GaussianBlur(5), Resize(8, 10), OtsuThreshold(high=1)])
    assert set(np.unique(ours)) <= {0.0, 1.0} and (ours != theirs).mean() < 0.01


def test_gaussian_kernel_and_otsu_by_hand():
    assert gaussian_kernel(5, 0.0).tolist() == [1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16]
    kernel = gaussian_kernel(9, 2.0)
    expected = np.exp(-np.arange(-4, 5) ** 2 / 8.0)
    np.testing.assert_allclose(kernel.numpy(), expected / expected.sum(), rtol=1e-14)
    # Two grey levels 10 and 200: every threshold in [10, 199] separates them; the first maximum is 10.
    codes = torch.tensor([[10] * 6 + [200] * 4])
    assert otsu_threshold(codes).tolist() == [10]


def test_a_frame_of_one_grey_level_thresholds_to_zero():
    encoder = PreprocessEncoder(height=4, width=5, threshold=True)
    assert torch.equal(encoder(torch.full((2, 4, 5), 77, dtype=torch.uint8)), torch.zeros(2, 20))


@pytest.mark.parametrize("make,size", [
    (lambda: FlattenEncoder(height=40, width=50, frames=2), 4000),
    (lambda: PreprocessEncoder(height=40, width=50, downsample=10), 20),
    (lambda: SmallCNN(height=40, width=50, frames=3, features=7), 7),
    (lambda: ResNet18Encoder(height=40, width=50, frames=2, features=5), 5),
    (lambda: KeypointCNN(height=40, width=50, frames=2, keypoints=6, downsample=2), 12),
    (lambda: KeypointCNN(height=40, width=50, frames=2, keypoints=6, features=9), 9),
])
def test_output_sizes_are_known_before_any_data_and_specs_rebuild(make, size):
    encoder = make()
    assert encoder.output_dim == size
    frames = torch.rand(3, encoder.frames, 40, 50)
    out = encoder(frames)
    assert out.shape == (3, size) and torch.isfinite(out).all()
    assert encoder(frames.flatten(1)).shape == (3, size)  # flattened, as observers pass them
    rebuilt = encoder_from_spec(encoder.spec())
    rebuilt.load_state_dict(encoder.state_dict())
    torch.testing.assert_close(rebuilt(frames), out)


def test_uint8_frames_read_as_code_over_255():
    encoder = SmallCNN(height=16, width=16)
    codes = torch.randint(0, 256, (2, 16, 16), dtype=torch.uint8)
    torch.testing.assert_close(encoder(codes), encoder(codes.float() / 255))


def test_channels_last_cnn_is_the_plain_cnn_in_another_layout():
    torch.manual_seed(0)
    fast = SmallCNN(height=24, width=30, frames=2, features=5).double()
    plain = SmallCNN(height=24, width=30, frames=2, features=5, channels_last=False).double()
    plain.load_state_dict(fast.state_dict())
    assert fast.body[0].weight.is_contiguous(memory_format=torch.channels_last)  # kept through .double()
    assert plain.body[0].weight.is_contiguous()
    frames = torch.rand(3, 2, 24, 30, dtype=torch.float64, requires_grad=True)
    out_fast, out_plain = fast(frames), plain(frames)
    torch.testing.assert_close(out_fast, out_plain)
    grad_fast = torch.autograd.grad(out_fast.square().sum(), [frames, fast.body[0].weight])
    grad_plain = torch.autograd.grad(out_plain.square().sum(), [frames, plain.body[0].weight])
    for a, b in zip(grad_fast, grad_plain, strict=True):
        torch.testing.assert_close(a, b)


def test_resnet18_builds_offline_with_random_weights(monkeypatch):
    import urllib.request

    def refuse(*args, **kwargs):
        raise AssertionError("network access")

    monkeypatch.setattr(urllib.request, "urlopen", refuse)
    first, second = ResNet18Encoder(height=32, width=32), ResNet18Encoder(height=32, width=32)
    assert not torch.equal(first.network.conv1.weight, second.network.conv1.weight)  # not a stored checkpoint


def test_bad_input_is_named():
    encoder = SmallCNN(height=16, width=20, frames=2)
    with pytest.raises(ShapeError, match=r"images: expected \(B, 2, 16, 20\) or \(B, 640\) for this SmallCNN"):
        encoder(torch.rand(3, 16, 20))
    with pytest.raises(ShapeError, match="images: expected"):
        encoder(torch.rand(3, 3, 16, 20))
    with pytest.raises(OptionError, match="downsample: 3 must divide the frame size 16x20"):
        PreprocessEncoder(height=16, width=20, downsample=3)
    with pytest.raises(OptionError, match="blur_kernel: expected an odd size"):
        PreprocessEncoder(height=16, width=20, blur_kernel=4)
    with pytest.raises(OptionError, match="height, width: ResNet-18 needs frames of at least 32x32"):
        ResNet18Encoder(height=16, width=20)
    with pytest.raises(OptionError, match="frames: expected an int >= 1"):
        SmallCNN(height=16, width=20, frames=0)
    with pytest.raises(OptionError, match="encoder: unknown kind 'vit'"):
        encoder_from_spec({"kind": "vit"})
    with pytest.raises(OptionError, match="images: looks like 8-bit frames"):
        encoder(torch.randint(0, 256, (2, 2, 16, 20)).float())
