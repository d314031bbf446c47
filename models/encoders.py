"""Image encoders: ``(B, H, W)`` or ``(B, C, H, W)`` frames (uint8 codes or float intensities) → features ``(B, p')``.

Every encoder knows its output size at construction (:attr:`ImageEncoder.output_dim`), so an observer
reading its features can be built before any data is seen. ``C`` is the number of stacked grey frames
(the newest last); only the learned encoders take ``frames > 1``.

- :class:`FlattenEncoder`: the identity, the raw-pixel case (``p' = C H W``).
- :class:`PreprocessEncoder`: fixed, in torch: Gaussian blur, integer downsampling, optional Otsu
  threshold, each rounded to 8 bits as :mod:`~p2t.envs.image_ops` (OpenCV) does, so the two agree on the same
  frame to within one grey level (blur, downsampling) and on the threshold's side of almost every pixel.
- :class:`SmallCNN`: three strided convolutions and a linear layer.
- :class:`ConvMapEncoder`: a learned strided convolution, its map flattened (starts as area averaging).
- :class:`KeypointCNN`: convolutions to heat maps and their spatial soft-argmax (keypoint positions).
- :class:`ResNet18Encoder`: torchvision's ResNet-18 with a ``C``-channel first convolution and ``p'``
  outputs, randomly initialised (``weights=None``: nothing is downloaded).

Encoders are rebuilt from :meth:`ImageEncoder.spec` by :func:`encoder_from_spec` (their weights then
load by ``load_state_dict``). Images are read as :mod:`p2t_torch.pixels` reads them: ``uint8`` as
``code / 255``, floats as intensities.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.pixels import check_pixel_values
from p2t_torch.validation import check_int, check_number

_ENCODERS: dict[str, type[ImageEncoder]] = {}


def register_encoder(cls: type[ImageEncoder]) -> type[ImageEncoder]:
    """Class decorator: rebuild encoders of ``cls.kind`` from their spec."""
    _ENCODERS[cls.kind] = cls
    return cls


def encoder_from_spec(spec: dict[str, Any]) -> ImageEncoder:
    """A new encoder (fresh weights) from :meth:`ImageEncoder.spec`.

    Raises:
        OptionError: not a mapping, or an unknown kind.
    """
    if not isinstance(spec, dict) or "kind" not in spec:
        raise OptionError(f"encoder: expected a mapping with a 'kind', found {spec!r}")
    fields = dict(spec)
    kind = fields.pop("kind")
    if kind not in _ENCODERS:
        raise OptionError(f"encoder: unknown kind {kind!r}; expected one of {sorted(_ENCODERS)}")
    return _ENCODERS[kind](**fields)


class ImageEncoder(nn.Module):
    """Base: checks and reshapes images, then :meth:`encode` maps ``(B, C, H, W)`` intensities to ``(B, p')``.

    Attributes:
        height, width: the frame size ``H x W``; frames: ``C``, stacked grey frames per input.
        input_dim: ``C H W``, the flattened input an observer's ``obs_dim`` counts.
        output_dim: ``p'``.
    """

    kind: ClassVar[str] = ""
    passes_codes: ClassVar[bool] = False  # whether uint8 frames may reach an observer's fit as they are

    def __init__(self, *, height: int, width: int, frames: int = 1):
        super().__init__()
        self.height = check_int(height, "height", low=1)
        self.width = check_int(width, "width", low=1)
        self.frames = check_int(frames, "frames", low=1)
        self.input_dim = self.frames * self.height * self.width
        self.output_dim = 0  # set by subclasses

    def spec(self) -> dict[str, Any]:
        """``kind`` and the constructor's arguments (see :func:`encoder_from_spec`)."""
        return {"kind": self.kind, "height": self.height, "width": self.width, "frames": self.frames}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` intensities of the parameters' dtype → ``(B, p')``; TorchScript-compatible."""
        raise NotImplementedError

    @torch.jit.unused
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Checked :meth:`encode` of ``images``: ``(B, H, W)`` (one frame), ``(B, C, H, W)``, or flattened
        ``(B, C H W)``; ``uint8`` codes or float intensities.

        Raises:
            ShapeError: a shape that is none of these for this encoder's ``C, H, W``.
        """
        check_pixel_values(images, "images")
        batched = self.as_frames(images)
        like = next(iter([*self.parameters(), *self.buffers()]), None)  # the encoder's dtype
        dtype = like.dtype if like is not None else (images.dtype if images.is_floating_point() else torch.float32)
        intensities = batched.to(dtype) / 255.0 if batched.dtype == torch.uint8 else batched.to(dtype)
        return self.encode(intensities)

    def as_frames(self, images: torch.Tensor) -> torch.Tensor:
        """``images`` as ``(B, C, H, W)`` (same dtype)."""
        c, h, w = self.frames, self.height, self.width
        shape = tuple(images.shape)
        if images.ndim == 2 and shape[1] == self.input_dim:
            return images.reshape(shape[0], c, h, w)
        if images.ndim == 3 and c == 1 and shape[1:] == (h, w):
            return images.unsqueeze(1)
        if images.ndim == 4 and shape[1:] == (c, h, w):
            return images
        single = f"(B, {h}, {w}), " if c == 1 else ""
        raise ShapeError(f"images: expected {single}(B, {c}, {h}, {w}) or (B, {self.input_dim}) for this "
                         f"{type(self).__name__}, found shape {shape}")


@register_encoder
class FlattenEncoder(ImageEncoder):
    """The identity: intensities flattened, ``p' = C H W`` (an observer on raw pixels)."""

    kind = "flatten"
    passes_codes = True

    def __init__(self, *, height: int, width: int, frames: int = 1):
        super().__init__(height=height, width=width, frames=frames)
        self.output_dim = self.input_dim

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return images.flatten(1)


# OpenCV's kernels for sigma <= 0 and sizes 1..7 (its small_gaussian_tab)
SMALL_GAUSSIAN_KERNELS = {1: [1.0], 3: [0.25, 0.5, 0.25], 5: [0.0625, 0.25, 0.375, 0.25, 0.0625],
                          7: [0.03125, 0.109375, 0.21875, 0.28125, 0.21875, 0.109375, 0.03125]}


def gaussian_kernel(size: int, sigma: float) -> torch.Tensor:
    """OpenCV's ``getGaussianKernel(size, sigma)`` in float64: ``exp(-(i - c)^2 / (2 sigma^2))`` normalised,
    ``c = (size - 1) / 2``; ``sigma <= 0`` means ``0.3 ((size - 1) / 2 - 1) + 0.8``, except that OpenCV then
    uses fixed binomial-like tables for sizes up to 7 (copied here as numbers)."""
    if sigma <= 0 and size in SMALL_GAUSSIAN_KERNELS:
        return torch.tensor(SMALL_GAUSSIAN_KERNELS[size], dtype=torch.float64)
    if sigma <= 0:
        sigma = 0.3 * ((size - 1) * 0.5 - 1) + 0.8
    offsets = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    kernel = torch.exp(-offsets.square() / (2 * sigma * sigma))
    return kernel / kernel.sum()


def otsu_threshold(codes: torch.Tensor) -> torch.Tensor:
    """Otsu's threshold of each frame of integer-valued ``codes (B, K)`` in ``0..255``, shape ``(B,)``: the
    level ``t`` maximising the between-class variance of ``{<= t}`` and ``{> t}`` (the first maximum, as
    OpenCV's ``THRESH_OTSU``)."""
    batch = codes.shape[0]
    levels = codes.long().clamp(0, 255)
    histogram = torch.zeros(batch, 256, dtype=torch.float64, device=codes.device)
    histogram.scatter_add_(1, levels, torch.ones(levels.shape, dtype=torch.float64, device=codes.device))
    probability = histogram / levels.shape[1]
    grey = torch.arange(256, dtype=torch.float64, device=codes.device)
    below = probability.cumsum(1)  # ω(t)
    mean_below = (probability * grey).cumsum(1)  # μ(t)
    total_mean = mean_below[:, -1:]
    between = (total_mean * below - mean_below).square() / (below * (1.0 - below)).clamp(min=1e-300)
    between = torch.where((below > 0) & (below < 1), between, torch.zeros_like(between))
    return between.argmax(1)


@register_encoder
class PreprocessEncoder(ImageEncoder):
    """Fixed preprocessing in torch: blur, downsample, optional Otsu threshold; intensities flattened.

    Each stage rounds to 8-bit codes as the OpenCV operations do on uint8 frames: ``GaussianBlur(kernel,
    sigma)`` (reflect-101 borders), ``Resize`` by area averaging to ``H / downsample x W / downsample``,
    ``OtsuThreshold`` (pixels above each frame's threshold become 1, the others 0; a frame of one grey level
    becomes all 0). ``p' = C (H / downsample) (W / downsample)``. It has no parameters.

    Args:
        blur_kernel: odd kernel size, or 0 for no blur; blur_sigma: 0 derives it from the size.
        downsample: an integer factor dividing ``H`` and ``W`` (1: none).
        threshold: whether to binarise by Otsu's threshold.
    """

    kind = "preprocess"

    def __init__(self, *, height: int, width: int, frames: int = 1, blur_kernel: int = 0, blur_sigma: float = 0.0,
                 downsample: int = 1, threshold: bool = False):
        super().__init__(height=height, width=width, frames=frames)
        self.blur_kernel = check_int(blur_kernel, "blur_kernel", low=0)
        if self.blur_kernel and self.blur_kernel % 2 == 0:
            raise OptionError(f"blur_kernel: expected an odd size (or 0 for no blur), found {blur_kernel!r}")
        if self.blur_kernel > min(self.height, self.width):
            raise OptionError(f"blur_kernel: {blur_kernel} is larger than the {self.height}x{self.width} frame")
        self.blur_sigma = check_number(blur_sigma, "blur_sigma", low=0.0)
        self.downsample = check_int(downsample, "downsample", low=1)
        if self.height % self.downsample or self.width % self.downsample:
            raise OptionError(f"downsample: {downsample} must divide the frame size {self.height}x{self.width}")
        if not isinstance(threshold, bool):
            raise OptionError(f"threshold: expected True or False, found {threshold!r}")
        self.threshold = threshold
        kernel = gaussian_kernel(self.blur_kernel, self.blur_sigma) if self.blur_kernel else torch.ones(1)
        self.register_buffer("kernel", kernel.float(), persistent=False)
        self.output_dim = self.frames * (self.height // self.downsample) * (self.width // self.downsample)

    def spec(self) -> dict[str, Any]:
        return {**super().spec(), "blur_kernel": self.blur_kernel, "blur_sigma": self.blur_sigma,
                "downsample": self.downsample, "threshold": self.threshold}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        batch, frames = images.shape[0], images.shape[1]
        # in place on the fresh tensors each step makes: a batch of 1,000 frames is 160 MB a copy in float64,
        # and a second allocation of it cost more than the arithmetic (measured: 106 -> 60 ms for mul + round)
        codes = images.mul(255.0).round_().reshape(batch * frames, 1, images.shape[2], images.shape[3])
        if self.blur_kernel > 1:
            pad = self.blur_kernel // 2
            kernel = self.kernel.to(codes)
            blurred = F.pad(codes, (pad, pad, pad, pad), mode="reflect")
            blurred = F.conv2d(blurred, kernel.reshape(1, 1, 1, -1))
            codes = F.conv2d(blurred, kernel.reshape(1, 1, -1, 1)).round_()
        if self.downsample > 1:
            codes = F.avg_pool2d(codes, self.downsample).round_()
        if self.threshold:
            flat = codes.flatten(1)
            level = otsu_threshold(flat).to(flat).unsqueeze(1)
            single = flat.amin(1, keepdim=True) == flat.amax(1, keepdim=True)
            binary = (flat > level) & ~single
            return binary.to(images.dtype).reshape(batch, -1)
        return codes.div_(255.0).reshape(batch, -1)


@register_encoder
class SmallCNN(ImageEncoder):
    """Three strided 3x3 convolutions (``channels``, ×2, ×2; ReLU), global average pooling to a 4x4 grid,
    and a linear layer to ``features``.

    ``channels_last`` (the default) keeps the convolution weights and activations in NHWC order, a layout
    only: the same function up to rounding, and faster on CPU in every case measured (a training step
    1.5-1.7x, a forward pass 1.2-1.7x; AVX-512 and AVX2, float32 and float64; ``benchmarks/cnn_speed.py``).
    ``False`` is the plain NCHW path."""

    kind = "cnn"

    def __init__(self, *, height: int, width: int, frames: int = 1, features: int = 32, channels: int = 16,
                 channels_last: bool = True):
        super().__init__(height=height, width=width, frames=frames)
        self.features = check_int(features, "features", low=1)
        self.channels = check_int(channels, "channels", low=1)
        if min(self.height, self.width) < 6:
            raise OptionError(f"height, width: the CNN needs frames of at least 6x6, found {self.height}x{self.width}")
        c = self.channels
        self.body = nn.Sequential(
            nn.Conv2d(self.frames, c, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(c, 2 * c, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(2 * c, 4 * c, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d((4, 4)), nn.Flatten(), nn.Linear(4 * c * 16, self.features))
        self.output_dim = self.features
        self.channels_last = bool(channels_last)
        if self.channels_last:
            self.body.to(memory_format=torch.channels_last)  # later .double() or .to(device) keep the layout

    def spec(self) -> dict[str, Any]:
        return {**super().spec(), "features": self.features, "channels": self.channels}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        return self.body(images)


@register_encoder
class ConvMapEncoder(ImageEncoder):
    """A learned strided convolution whose flattened map keeps where things are: ``channels`` maps of
    ``ceil(H / stride) x ceil(W / stride)`` cells, each a ``kernel x kernel`` window (centred on its cell,
    zero-padded), so ``p' = channels · cells``. It starts as area averaging of each ``stride x stride`` cell
    in its first channel (the frozen pooling encoder, :class:`PreprocessEncoder` without rounding) and small
    random filters in the others, so training it through a closed-form head starts from that head's
    frozen-encoder solution."""

    kind = "conv-map"

    def __init__(self, *, height: int, width: int, frames: int = 1, stride: int = 5, kernel: int | None = None,
                 channels: int = 1):
        super().__init__(height=height, width=width, frames=frames)
        self.stride = check_int(stride, "stride", low=1)
        self.kernel = check_int(stride if kernel is None else kernel, "kernel", low=self.stride)
        self.channels = check_int(channels, "channels", low=1)
        pad = self.kernel - self.stride
        self.padding = (pad // 2, pad - pad // 2)
        self.conv = nn.Conv2d(self.frames, self.channels, self.kernel, stride=self.stride)
        with torch.no_grad():
            nn.init.normal_(self.conv.weight, std=0.1 / self.kernel)
            self.conv.bias.zero_()
            start = self.padding[0]
            self.conv.weight[0].zero_()
            self.conv.weight[0, :, start:start + self.stride, start:start + self.stride] = 1.0 / (
                self.stride * self.stride * self.frames)
        self.cells = (-(-self.height // self.stride), -(-self.width // self.stride))
        self.output_dim = self.channels * self.cells[0] * self.cells[1]

    def spec(self) -> dict[str, Any]:
        return {**super().spec(), "stride": self.stride, "kernel": self.kernel, "channels": self.channels}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        rows = self.cells[0] * self.stride - images.shape[2]
        columns = self.cells[1] * self.stride - images.shape[3]
        low, high = self.padding
        padded = F.pad(images, (low, high + columns, low, high + rows))
        return self.conv(padded).flatten(1)


@register_encoder
class KeypointCNN(ImageEncoder):
    """A spatial-softmax CNN (Levine et al. 2016's deep spatial autoencoder): two convolutions (5x5 stride 2,
    3x3; ReLU), a 1x1 convolution to ``keypoints`` heat maps ``h_j``, and each map's expected image position

        s_j = sum_{u,v} softmax(h_j / τ_j)_{u,v} (u, v),  u, v in [-1, 1] across the map,

    so ``p' = 2 keypoints`` features that move continuously with what they track (a cart, a pole's tip), to
    well below a pixel: the spatial detail that global pooling throws away. ``τ_j`` are learned.
    ``downsample``: area-average the frame by this factor first (4x fewer operations at 2). ``features``: a
    learned linear map of the keypoints to that many outputs (``p' = features``; a deep Koopman latent), as the
    deep spatial autoencoder's (Finn et al. 2016)."""

    kind = "keypoints"

    def __init__(self, *, height: int, width: int, frames: int = 1, keypoints: int = 16, channels: int = 16,
                 downsample: int = 1, features: int | None = None):
        super().__init__(height=height, width=width, frames=frames)
        self.keypoints = check_int(keypoints, "keypoints", low=1)
        self.features = None if features is None else check_int(features, "features", low=1)
        self.channels = check_int(channels, "channels", low=1)
        self.downsample = check_int(downsample, "downsample", low=1)
        if min(self.height, self.width) < 6 * self.downsample:
            raise OptionError(f"height, width: the CNN needs frames of at least 6x6 after downsampling by "
                              f"{self.downsample}, found {self.height}x{self.width}")
        c = self.channels
        self.body = nn.Sequential(nn.AvgPool2d(self.downsample, ceil_mode=True), nn.Conv2d(self.frames, c, 5, stride=2,
                                                                                          padding=2), nn.ReLU(),
                                  nn.Conv2d(c, c, 3, padding=1), nn.ReLU(), nn.Conv2d(c, self.keypoints, 1))
        self.log_temperature = nn.Parameter(torch.zeros(self.keypoints))
        rows = (-(-self.height // self.downsample) + 1) // 2
        columns = (-(-self.width // self.downsample) + 1) // 2
        grid_v, grid_u = torch.meshgrid(torch.linspace(-1, 1, rows), torch.linspace(-1, 1, columns), indexing="ij")
        self.register_buffer("grid", torch.stack([grid_u.flatten(), grid_v.flatten()], dim=1), persistent=False)
        self.project = None if self.features is None else nn.Linear(2 * self.keypoints, self.features)
        self.output_dim = 2 * self.keypoints if self.features is None else self.features

    def spec(self) -> dict[str, Any]:
        spec = {**super().spec(), "keypoints": self.keypoints, "channels": self.channels, "downsample": self.downsample}
        return spec if self.features is None else {**spec, "features": self.features}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        maps = self.body(images).flatten(2)  # (B, K, h w)
        weights = torch.softmax(maps * torch.exp(-self.log_temperature).unsqueeze(-1), dim=-1)
        points = (weights @ self.grid.to(weights)).flatten(1)  # (B, K, 2) -> (B, 2K), (u, v) per keypoint
        return points if self.project is None else self.project(points)


@register_encoder
class ResNet18Encoder(ImageEncoder):
    """torchvision's ResNet-18, randomly initialised (``weights=None``), its first convolution taking ``C``
    channels and its last layer giving ``features``; adaptive pooling fits any frame of at least 32x32."""

    kind = "resnet18"

    def __init__(self, *, height: int, width: int, frames: int = 1, features: int = 32):
        super().__init__(height=height, width=width, frames=frames)
        from torchvision.models import resnet18

        self.features = check_int(features, "features", low=1)
        if min(self.height, self.width) < 32:
            raise OptionError(f"height, width: ResNet-18 needs frames of at least 32x32, found "
                              f"{self.height}x{self.width}")
        network = resnet18(weights=None, num_classes=self.features)
        network.conv1 = nn.Conv2d(self.frames, 64, kernel_size=7, stride=2, padding=3, bias=False)
        nn.init.kaiming_normal_(network.conv1.weight, mode="fan_out", nonlinearity="relu")
        self.network = network
        self.output_dim = self.features

    def spec(self) -> dict[str, Any]:
        return {**super().spec(), "features": self.features}

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.network(images)


def parameter_count(module: nn.Module) -> int:
    """Number of parameters of ``module``."""
    return sum(p.numel() for p in module.parameters())


__all__ = ["ConvMapEncoder", "FlattenEncoder", "ImageEncoder", "KeypointCNN", "PreprocessEncoder", "ResNet18Encoder",
           "SmallCNN", "encoder_from_spec", "gaussian_kernel", "otsu_threshold", "parameter_count", "register_encoder"]
