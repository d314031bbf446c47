"""Composable, seeded image operations on uint8 frames: OpenCV preprocessing and disturbances.

Preprocessing as on the paper's hardware: :class:`GaussianBlur` then :class:`OtsuThreshold`, plus
:class:`Crop` and :class:`Resize`. Disturbances for robustness studies: :class:`Occlusion` (rectangles
covering a fraction of the image), :class:`PixelNoise`, :class:`Brightness` and :class:`CameraShift`.

Every operation maps a uint8 frame ``(H, W)`` to a uint8 frame and is a frozen dataclass, so a
:class:`Pipeline` of them is described by plain data (:meth:`Pipeline.spec`, stored with datasets and
runs) and rebuilt from it (:meth:`Pipeline.from_spec`). Randomness is seeded: :meth:`Pipeline.reset`
starts an episode from ``(seed, episode)``; episode-level draws (where an occluder sits) are made once
per episode, frame-level draws (noise) every frame, so one episode replays exactly.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import cv2
import numpy as np

from p2t_torch.errors import OptionError

MAX_SIDE = 8192  # pixels: a frame side (or a shift) beyond this is a typo, not a camera


def _check_frame(frame: np.ndarray) -> np.ndarray:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 2:
        found = f"{frame.dtype} {frame.shape}" if isinstance(frame, np.ndarray) else type(frame).__name__
        raise OptionError(f"frame: expected a uint8 array of shape (H, W), found {found}")
    return frame


def _check_range(name: str, value: float, low: float, high: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and low <= value <= high):
        raise OptionError(f"{name}: expected a number in [{low:g}, {high:g}], found {value!r}")


@dataclasses.dataclass(frozen=True)
class ImageOp:
    """Base: ``frame (H, W) uint8 -> frame (H', W') uint8``; ``reset`` draws what stays fixed for an episode."""

    kind: ClassVar[str] = ""

    def reset(self, rng: np.random.Generator, shape: tuple[int, int]) -> dict:
        """Episode-level random draws for a frame of ``shape`` (none by default)."""
        return {}

    def apply(self, frame: np.ndarray, episode: dict, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def output_shape(self, shape: tuple[int, int]) -> tuple[int, int]:
        return shape


@dataclasses.dataclass(frozen=True)
class GaussianBlur(ImageOp):
    """``cv2.GaussianBlur`` with an odd ``kernel`` size and ``sigma`` (0: from the kernel size)."""

    kernel: int = 5
    sigma: float = 0.0
    kind: ClassVar[str] = "blur"

    def __post_init__(self):
        if not isinstance(self.kernel, int) or self.kernel < 1 or self.kernel % 2 == 0:
            raise OptionError(f"kernel: expected an odd int >= 1, found {self.kernel!r}")
        _check_range("sigma", self.sigma, 0.0, 1e3)

    def apply(self, frame, episode, rng):
        return cv2.GaussianBlur(frame, (self.kernel, self.kernel), self.sigma)


@dataclasses.dataclass(frozen=True)
class OtsuThreshold(ImageOp):
    """Binarise with Otsu's threshold (``cv2.THRESH_OTSU``): pixels above it become ``high``, others 0.

    A frame with a single grey level has no threshold to find and becomes all 0.
    """

    high: int = 255
    kind: ClassVar[str] = "otsu"

    def __post_init__(self):
        if isinstance(self.high, bool) or not isinstance(self.high, int) or not 1 <= self.high <= 255:
            raise OptionError(f"high: expected the grey of the lit pixels, an int in [1, 255], found {self.high!r}")

    def apply(self, frame, episode, rng):
        if int(frame.min()) == int(frame.max()):
            return np.zeros_like(frame)
        _, binary = cv2.threshold(frame, 0, self.high, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        return binary


@dataclasses.dataclass(frozen=True)
class Crop(ImageOp):
    """Keep rows ``top:top+height`` and columns ``left:left+width``."""

    top: int
    left: int
    height: int
    width: int
    kind: ClassVar[str] = "crop"

    def __post_init__(self):
        for name in ("top", "left", "height", "width"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (0 if name in ("top", "left") else 1):
                raise OptionError(f"{name}: expected an int >= {0 if name in ('top', 'left') else 1}, found {value!r}")

    def output_shape(self, shape):
        if self.top + self.height > shape[0] or self.left + self.width > shape[1]:
            raise OptionError(f"crop: rows {self.top}:{self.top + self.height}, columns {self.left}:"
                              f"{self.left + self.width} do not fit a {shape[0]}x{shape[1]} frame")
        return self.height, self.width

    def apply(self, frame, episode, rng):
        self.output_shape(frame.shape)
        return np.ascontiguousarray(frame[self.top:self.top + self.height, self.left:self.left + self.width])


@dataclasses.dataclass(frozen=True)
class Resize(ImageOp):
    """``cv2.resize`` to ``height x width`` (area averaging when shrinking, bilinear when enlarging)."""

    height: int
    width: int
    kind: ClassVar[str] = "resize"

    def __post_init__(self):
        for name in ("height", "width"):
            if not isinstance(getattr(self, name), int) or not 1 <= getattr(self, name) <= MAX_SIDE:
                raise OptionError(f"{name}: expected an int in [1, {MAX_SIDE}] pixels, found {getattr(self, name)!r}")

    def output_shape(self, shape):
        return self.height, self.width

    def apply(self, frame, episode, rng):
        shrink = self.height * self.width < frame.shape[0] * frame.shape[1]
        interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
        return cv2.resize(frame, (self.width, self.height), interpolation=interpolation)


@dataclasses.dataclass(frozen=True)
class Occlusion(ImageOp):
    """``count`` rectangles of grey ``value`` covering ``area`` of the image in total (before overlap).

    Each rectangle has the frame's aspect ratio and sits at a random place drawn once per episode (an
    object in front of the camera), or at ``position`` (fractions ``(row, column)`` of the frame, for its
    top-left corner) when given.
    """

    area: float = 0.1
    count: int = 1
    value: int = 0
    position: tuple[float, float] | None = None
    kind: ClassVar[str] = "occlusion"

    def __post_init__(self):
        _check_range("area", self.area, 0.0, 1.0)
        if not isinstance(self.count, int) or self.count < 1:
            raise OptionError(f"count: expected an int >= 1, found {self.count!r}")
        _check_range("value", self.value, 0, 255)
        if self.position is not None:
            if len(self.position) != 2:
                raise OptionError(f"position: expected (row, column) fractions, found {self.position!r}")
            for coordinate in self.position:
                _check_range("position", coordinate, 0.0, 1.0)

    def reset(self, rng, shape):
        height, width = shape
        scale = math.sqrt(self.area / self.count)
        box_h, box_w = max(1, round(scale * height)), max(1, round(scale * width))
        if self.area == 0:
            return {"boxes": []}
        boxes = []
        for _ in range(self.count):
            if self.position is not None:
                top, left = round(self.position[0] * (height - box_h)), round(self.position[1] * (width - box_w))
            else:
                top, left = int(rng.integers(0, height - box_h + 1)), int(rng.integers(0, width - box_w + 1))
            boxes.append((top, left, box_h, box_w))
        return {"boxes": boxes}

    def apply(self, frame, episode, rng):
        out = frame.copy()
        for top, left, box_h, box_w in episode["boxes"]:
            out[top:top + box_h, left:left + box_w] = self.value
        return out


@dataclasses.dataclass(frozen=True)
class PixelNoise(ImageOp):
    """Add ``N(0, std^2)`` grey levels to every pixel, independently each frame; round and clip to uint8."""

    std: float = 10.0
    kind: ClassVar[str] = "noise"

    def __post_init__(self):
        _check_range("std", self.std, 0.0, 255.0)

    def apply(self, frame, episode, rng):
        noisy = frame.astype(np.float32) + np.float32(self.std) * rng.standard_normal(frame.shape, dtype=np.float32)
        return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


@dataclasses.dataclass(frozen=True)
class Brightness(ImageOp):
    """``gain * y + offset`` grey levels (clipped): a change of exposure or lighting."""

    gain: float = 1.0
    offset: float = 0.0
    kind: ClassVar[str] = "brightness"

    def __post_init__(self):
        _check_range("gain", self.gain, 0.0, 100.0)
        _check_range("offset", self.offset, -255.0, 255.0)

    def apply(self, frame, episode, rng):
        return np.clip(np.rint(frame.astype(np.float32) * self.gain + self.offset), 0, 255).astype(np.uint8)


@dataclasses.dataclass(frozen=True)
class CameraShift(ImageOp):
    """Translate the image by ``(rows, columns)`` pixels (positive: down, right), edges replicated.

    Approximates a camera moved by a few pixels after the observer was fitted.
    """

    rows: int = 0
    columns: int = 1
    kind: ClassVar[str] = "shift"

    def __post_init__(self):
        for name in ("rows", "columns"):
            if not isinstance(getattr(self, name), int) or abs(getattr(self, name)) > MAX_SIDE:
                raise OptionError(f"{name}: expected an int number of pixels within ±{MAX_SIDE}, found "
                                  f"{getattr(self, name)!r}")

    def apply(self, frame, episode, rng):
        matrix = np.float32([[1, 0, self.columns], [0, 1, self.rows]])
        return cv2.warpAffine(frame, matrix, (frame.shape[1], frame.shape[0]), flags=cv2.INTER_NEAREST,
                              borderMode=cv2.BORDER_REPLICATE)


OPERATIONS: dict[str, type[ImageOp]] = {op.kind: op for op in (GaussianBlur, OtsuThreshold, Crop, Resize, Occlusion,
                                                                 PixelNoise, Brightness, CameraShift)}


class Pipeline:
    """Operations applied in order to every frame: ``Pipeline([GaussianBlur(5), OtsuThreshold()], seed=0)``.

    Call :meth:`reset` at the start of each episode (``episode`` index or seed), then the pipeline on
    each frame. An empty pipeline returns frames unchanged.
    """

    def __init__(self, ops: list[ImageOp] | tuple[ImageOp, ...] = (), seed: int = 0):
        if isinstance(ops, ImageOp):
            raise OptionError(f"ops: expected a sequence of image operations, found one {type(ops).__name__}; "
                              f"wrap it in a list: [{type(ops).__name__}(...)]")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise OptionError(f"seed: expected a whole number >= 0, found {seed!r}")
        for op in ops:
            if not isinstance(op, ImageOp):
                raise OptionError(f"ops: expected image operations from envs.image_ops, found {type(op).__name__}")
        self.ops, self.seed = tuple(ops), int(seed)
        self._episode: list[dict] | None = None
        self._rng = np.random.default_rng([self.seed, 0])

    def __bool__(self) -> bool:
        return bool(self.ops)

    def output_shape(self, shape: tuple[int, int]) -> tuple[int, int]:
        """Frame size after every operation, for an input of ``shape`` ``(H, W)``."""
        for op in self.ops:
            shape = op.output_shape(shape)
        return shape

    def reset(self, episode: int | tuple[int, ...], shape: tuple[int, int]) -> None:
        """Start episode ``episode`` (an int or a tuple of ints) for input frames of ``shape`` ``(H, W)``.

        Its draws are seeded from ``(seed, *episode)`` alone, so an episode replays exactly.
        """
        episode = (episode,) if isinstance(episode, int | np.integer) else tuple(episode)
        self._rng = np.random.default_rng([self.seed, *(int(e) for e in episode)])
        self._episode = []
        for op in self.ops:
            self._episode.append(op.reset(self._rng, shape))
            shape = op.output_shape(shape)

    @property
    def draws(self) -> list[dict]:
        """The current episode's draws, one mapping per operation (an occlusion's ``boxes``, ...)."""
        if self._episode is None:
            raise OptionError("draws: no episode yet; call reset(episode, shape) first")
        return list(self._episode)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        frame = _check_frame(frame)
        if not self.ops:
            return frame
        if self._episode is None:
            self.reset(0, frame.shape)
        for op, episode in zip(self.ops, self._episode, strict=True):
            frame = op.apply(frame, episode, self._rng)
        return frame

    def spec(self) -> dict:
        """Plain data describing the pipeline (for configs and dataset headers)."""
        ops = []
        for op in self.ops:
            fields = {f.name: getattr(op, f.name) for f in dataclasses.fields(op)}
            ops.append({"kind": op.kind, **{k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}})
        return {"seed": self.seed, "ops": ops}

    @classmethod
    def from_spec(cls, spec: dict | None) -> Pipeline:
        """Rebuild from :meth:`spec`'s output (``None``: the empty pipeline)."""
        if not spec:
            return cls()
        ops = []
        for entry in spec.get("ops", []):
            entry = dict(entry)
            kind = entry.pop("kind", None)
            if kind not in OPERATIONS:
                raise OptionError(f"image op: unknown kind {kind!r}; expected one of {sorted(OPERATIONS)}")
            if isinstance(entry.get("position"), list):
                entry["position"] = tuple(entry["position"])
            try:
                ops.append(OPERATIONS[kind](**entry))
            except TypeError as error:
                raise OptionError(f"image op {kind!r}: {error}") from None
        return cls(ops, seed=spec.get("seed", 0))

    def __repr__(self) -> str:
        return f"Pipeline({list(self.ops)!r}, seed={self.seed})"


def hardware_preprocessing(kernel: int = 5) -> list[ImageOp]:
    """The paper's hardware preprocessing: Gaussian blur, then Otsu's threshold."""
    return [GaussianBlur(kernel), OtsuThreshold()]
