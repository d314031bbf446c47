"""Teacher demonstrations: a dataset type with atomic, versioned ``.npz`` files.

Shapes (``B`` trajectories, ``T`` steps, ``n = 4`` states, ``m = 1`` input, ``H x W`` frames):
``estimates (B, T, n)`` the teacher's estimates (what the student regresses on), ``true_states (B, T, n)``,
``commanded (B, T-1, m)`` and ``applied (B, T-1, m)`` forces, ``saturated (B, T-1)``, ``images (B, T, H, W)``
uint8, ``seeds (B,)``, and ``config``: every setting, stored beside the data.
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np
import torch
from p2t.envs.rendering import to_float

from p2t_torch.copies import Copy
from p2t_torch.errors import DatasetError, NonFiniteError, OptionError, ShapeError
from p2t_torch.validation import check_path

FORMAT = "p2t_torch.demonstrations/1"
ARRAYS = ("estimates", "true_states", "commanded", "applied", "saturated", "images", "seeds")


@functools.cache
def package_versions() -> dict[str, str]:
    """Versions of the packages that shape the data."""
    versions = {}
    for name in ("p2t_torch", "torch", "numpy", "mujoco", "dm-control"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def _file_mode(path: Path) -> int:
    """The mode a new file gets here (``0o666`` less the umask), or the mode of the file it replaces."""
    if path.exists():
        return path.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@dataclass
class Demonstrations:
    """A collection of teacher trajectories (see the module docstring for the shapes)."""

    estimates: np.ndarray
    true_states: np.ndarray
    commanded: np.ndarray
    applied: np.ndarray
    saturated: np.ndarray
    images: np.ndarray
    seeds: np.ndarray
    config: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.estimates.ndim != 3:
            raise ShapeError(f"estimates: expected shape (B, T, n), found {self.estimates.shape}")
        batch, horizon, n = self.estimates.shape
        expected = {"true_states": (batch, horizon, n), "commanded": (batch, horizon - 1, None),
                    "applied": (batch, horizon - 1, None), "saturated": (batch, horizon - 1),
                    "images": (batch, horizon, None, None), "seeds": (batch,)}
        for name, shape in expected.items():
            found = getattr(self, name).shape
            if len(found) != len(shape) or any(s is not None and s != f for s, f in zip(shape, found, strict=True)):
                raise ShapeError(f"{name}: expected shape {shape}, found {found}")
        if self.images.dtype != np.uint8:
            raise ShapeError(f"images: expected uint8 frames, found {self.images.dtype}")
        for name in ("estimates", "true_states", "commanded", "applied"):
            bad = int((~np.isfinite(getattr(self, name))).sum())
            if bad:
                raise NonFiniteError(f"{name}: {bad} non-finite value(s); a demonstration holds finite numbers only")

    def __len__(self) -> int:
        return self.estimates.shape[0]

    def observation_codes(self) -> np.ndarray:
        """Frames as they were rendered, flattened row-major: ``(B, T, H * W)`` uint8 (a view, no copy).

        ``LinearObserver.fit`` reads uint8 as ``code / 255``: the same intensities as :meth:`observations`
        in a quarter of float32's memory, with the pixel Gram formed exactly in integers.
        """
        batch, horizon = self.images.shape[:2]
        return self.images.reshape(batch, horizon, -1)

    def encoder_readings(self) -> np.ndarray:
        """What the teacher's encoders read along the trajectories: quantised ``(x, θ)`` of the true states
        with the recorded camera's ``encoder_counts``, shape ``(B, T, 2)`` (what a virtual sensor regresses).

        Raises:
            DatasetError: when the data do not record the camera they were taken with.
        """
        from p2t.envs.pixel_cartpole import PixelCartPoleConfig, encoder_readings

        if "env" not in self.config:
            raise DatasetError("encoder_readings: the demonstrations do not record the camera they were taken with")
        env = PixelCartPoleConfig.from_dict(self.config["env"])
        return encoder_readings(self.true_states, env.encoder_counts)

    def observations(self) -> np.ndarray:
        """Frames as floats in ``[0, 1]``, flattened row-major: ``(B, T, H * W)`` float32."""
        batch, horizon = self.images.shape[:2]
        return to_float(self.images).reshape(batch, horizon, -1)

    def select(self, indices) -> Demonstrations:
        """The trajectories at ``indices`` (a slice or index array)."""
        return Demonstrations(**{name: getattr(self, name)[indices] for name in ARRAYS}, config=dict(self.config))

    @staticmethod
    def concatenate(parts: list[Demonstrations]) -> Demonstrations:
        if not parts:
            raise DatasetError("concatenate: no demonstrations given")
        return Demonstrations(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in ARRAYS},
                              config=dict(parts[0].config))

    def mirrored(self) -> Demonstrations:
        """The cart-pole's reflection about the camera's centre line: every frame flipped left to right, every
        state and force negated (``x, θ, ẋ, θ̇, u → -x, -θ, -ẋ, -θ̇, -u``); new arrays, ``self`` is untouched.

        The balance task's dynamics are odd (``f(-x, -u) = -f(x, u)``) and the ``fixed`` camera looks at the
        origin from the front, so a mirrored demonstration is one the teacher could have given from the
        mirrored start, up to the renderer's anti-aliasing, which is not exactly symmetric (measured in
        ``benchmarks/symmetry_small_data.py``). Swing-up is not: its angle winds from ``π``, not about 0.
        """
        flipped = {"estimates": -self.estimates, "true_states": -self.true_states, "commanded": -self.commanded,
                   "applied": -self.applied, "images": np.ascontiguousarray(self.images[..., ::-1])}
        return Demonstrations(**{name: flipped.get(name, getattr(self, name).copy()) for name in ARRAYS},
                              config={**self.config, "mirrored": not self.config.get("mirrored", False)})

    def translated(self, pixels: int, metres_per_pixel: float) -> Demonstrations:
        """The cart-pole moved along the rail: every frame shifted ``pixels`` columns to the right (left when
        negative) over the black background, and ``x`` of every state moved by ``pixels * metres_per_pixel``;
        new arrays, ``self`` is untouched.

        The plant does not depend on ``x``, and a camera square-on to the rail sees the move as a shift
        (:meth:`~p2t.envs.pixel_cartpole.PixelCartPole.metres_per_pixel`), so a translated demonstration is the
        teacher's estimates and forces from a start ``pixels * metres_per_pixel`` along the rail, up to
        perspective on the bodies' sides (measured in ``benchmarks/symmetry_small_data.py``).

        Raises:
            OptionError: ``pixels`` not an int, or ``metres_per_pixel`` not a positive number.
            DatasetError: a lit pixel would leave the frame (the column shifted out is not black: a
                background such as dm-control's floor, or a cart near the edge).
        """
        moved = self.translations([pixels], metres_per_pixel)
        moved.config = {**self.config, "translated_px": self.config.get("translated_px", 0) + int(pixels)}
        return moved

    def translations(self, shifts, metres_per_pixel: float) -> Demonstrations:
        """:meth:`translated` by each of ``shifts`` (pixels), concatenated in that order into one set, written
        once into arrays ``len(shifts)`` times the size (no intermediate copies); the same errors."""
        shifts = list(shifts)
        for pixels in shifts:
            if isinstance(pixels, bool) or not isinstance(pixels, int | np.integer):
                raise OptionError(f"pixels: expected a whole number of pixels, found {pixels!r}")
        if (isinstance(metres_per_pixel, bool) or not isinstance(metres_per_pixel, int | float)
                or not 0 < metres_per_pixel < np.inf):
            raise OptionError(f"metres_per_pixel: expected a positive number, found {metres_per_pixel!r}")
        width = self.images.shape[-1]
        for pixels in shifts:
            pixels = int(pixels)
            if abs(pixels) >= width:
                raise OptionError(f"pixels: a shift of {pixels} leaves nothing of {width}-pixel-wide frames")
            leaving = self.images[..., width - pixels:] if pixels > 0 else self.images[..., :-pixels]
            if leaving.any():
                raise DatasetError(f"pixels: a shift of {pixels} would move lit pixels off the frame (up to grey "
                                   f"{int(leaving.max())}); translation needs a black background with the "
                                   "cart-pole away from the edges")
        batch = len(self)
        arrays = {name: np.empty((len(shifts) * batch, *getattr(self, name).shape[1:]), getattr(self, name).dtype)
                  for name in ARRAYS}
        for index, pixels in enumerate(int(p) for p in shifts):
            rows = slice(index * batch, (index + 1) * batch)
            for name in ARRAYS:
                if name != "images":
                    arrays[name][rows] = getattr(self, name)
            for name in ("estimates", "true_states"):
                arrays[name][rows, ..., 0] += pixels * float(metres_per_pixel)
            images = arrays["images"][rows]
            if pixels >= 0:
                images[..., :pixels] = 0
                images[..., pixels:] = self.images[..., :width - pixels]
            else:
                images[..., pixels:] = 0
                images[..., :pixels] = self.images[..., -pixels:]
        return Demonstrations(**arrays, config={**self.config, "translations_px": [int(p) for p in shifts]})

    def symmetry_copies(self, *, mirror: bool, shifts, metres_per_pixel: float) -> list[Copy]:
        """The copies that :meth:`mirrored` and :meth:`translations` would write out, as maps for a fit on
        sufficient statistics (:mod:`p2t_torch.copies`): for each shift in ``shifts`` the data moved, then, with
        ``mirror``, their mirror moved (the order of ``translations(concatenate([self, mirrored()]))``, up to
        the order of trajectories). The same checks as :meth:`translations`, on the plain frames and their
        mirrors, and nothing is written.
        """
        shifts = [int(pixels) for pixels in shifts] if shifts is not None else []
        if not isinstance(mirror, bool):
            raise OptionError(f"mirror: expected True or False, found {mirror!r}")
        probe = self.select(slice(0, 0))  # checks shifts and pitch; the frames' edges are checked below
        probe.translations(shifts, metres_per_pixel)
        height, width = self.images.shape[-2:]
        for pixels in shifts:
            edges = [self.images[..., width - pixels:] if pixels > 0 else self.images[..., :-pixels]]
            if mirror:  # the mirror's leaving columns are the plain frames' other edge
                edges.append(self.images[..., :pixels] if pixels > 0 else self.images[..., width + pixels:])
            for leaving in edges:
                if pixels and leaving.any():
                    raise DatasetError(f"pixels: a shift of {pixels} would move lit pixels off the frame (up to "
                                       f"grey {int(leaving.max())}); translation needs a black background with the "
                                       "cart-pole away from the edges")
        state_dim, input_dim = self.estimates.shape[-1], self.commanded.shape[-1]
        pixel = torch.arange(height * width)
        row, column = pixel // width, pixel % width
        eye = lambda size: torch.eye(size, dtype=torch.float64)  # noqa: E731
        flipped = Copy(row * width + (width - 1 - column), -eye(state_dim), torch.zeros(state_dim, dtype=torch.float64),
                       -eye(input_dim))
        copies = []
        for pixels in shifts:
            moved_column = column - pixels
            source = torch.where((moved_column >= 0) & (moved_column < width), row * width + moved_column, -1)
            offset = torch.zeros(state_dim, dtype=torch.float64)
            offset[0] = pixels * float(metres_per_pixel)
            moved = Copy(source, eye(state_dim), offset, eye(input_dim))
            copies.append(moved)
            if mirror:
                copies.append(flipped.then(moved))
        return copies

    def save(self, path: str | Path) -> Path:
        """Write one compressed ``.npz``, atomically: a temporary file in the same folder, then a rename,
        so an interrupted write never leaves a file that reads as whole."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        header = {"format": FORMAT, "config": self.config, "versions": package_versions()}
        handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(handle, "wb") as file:
                np.savez_compressed(file, header=np.array(json.dumps(header)),
                                    **{name: getattr(self, name) for name in ARRAYS})
                file.flush()
                os.fsync(file.fileno())
            os.chmod(temporary, _file_mode(path))  # mkstemp makes it 0600; a dataset is shared like any file
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path) -> Demonstrations:
        """Read a file written by :meth:`save`.

        Raises:
            DatasetError: when the file is missing, truncated or corrupt, or not a demonstrations file.
        """
        path = check_path(path, "path")
        if path.is_dir():
            raise DatasetError(f"path: {path} is a folder; expected a demonstrations .npz file")
        if not path.is_file():
            raise DatasetError(f"{path}: no such demonstrations file")
        try:
            with np.load(path, allow_pickle=False) as archive:
                if "header" not in archive.files:
                    raise DatasetError(f"{path}: not a p2t_torch demonstrations file (no header)")
                header = json.loads(str(archive["header"]))
                if header.get("format") != FORMAT:
                    raise DatasetError(f"{path}: unknown format {header.get('format')!r}, expected {FORMAT!r}")
                missing = [name for name in ARRAYS if name not in archive.files]
                if missing:
                    raise DatasetError(f"{path}: missing arrays {missing}")
                arrays = {name: archive[name] for name in ARRAYS}
        except DatasetError:
            raise
        except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as error:
            raise DatasetError(f"{path}: truncated or corrupt demonstrations file ({error})") from error
        try:
            return cls(**arrays, config=header.get("config", {}))
        except (ShapeError, NonFiniteError) as error:
            raise DatasetError(f"{path}: inconsistent arrays: {error}") from error
