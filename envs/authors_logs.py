"""The authors' hardware demonstrations (``hardware_cartpole_stabilizing_training_data.npz``) as
:class:`~p2t.envs.demonstrations.Demonstrations`.

The layout, as the authors' Julia script reads it (``examples/rex_cartpole_hardware_learning.jl`` of
LinearPixelsToTorques.jl, through NPZ.jl, which keeps numpy's shapes and indices):

- ``frames (H, W, K)``: the camera's preprocessed frames (Gaussian blur + Otsu), ``K`` of them in time order;
- ``est_states_encoder (4, K)``: the teacher's estimates from the encoders, ``(x, θ, ẋ, θ̇)``;
- ``controls_encoder (K,)``: the teacher's commands;
- ``traj_snippet_start_indices``, ``traj_snippet_end_indices``: one snippet a demonstration. The script takes
  columns ``start + 3 .. end`` (1-based, inclusive) of the states and frames and ``start + 3 .. end - 1`` of
  the controls: numpy's ``[start + 2 : end]`` and ``[start + 2 : end - 1]``.

Snippets differ in length; a :class:`Demonstrations` holds trajectories of one length, so each is cut to
``horizon`` steps (default the shortest snippet's). Frames come as they were stored: ``uint8`` codes, or a
thresholded ``0/1`` (boolean or floats in ``[0, 1]``) read as ``0/255``. A hardware log has no ground truth:
``true_states`` holds the estimates.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
from p2t.envs.demonstrations import Demonstrations

from p2t_torch.errors import DatasetError
from p2t_torch.validation import check_int, check_path

KEYS = ("frames", "est_states_encoder", "controls_encoder", "traj_snippet_start_indices",
        "traj_snippet_end_indices")
FIRST = 2  # numpy's first column of a snippet past its start index (the script's ``3 .+`` on 1-based indices)
TEACHER = "the authors' hardware teacher (encoder estimates, LinearPixelsToTorques.jl)"


def _codes(frames: np.ndarray) -> np.ndarray:
    """Frames as ``uint8`` codes: as stored, or ``[0, 1]`` intensities (a thresholded image) times 255."""
    if frames.dtype == np.uint8:
        return frames
    values = frames.astype(np.float64)
    if not np.isfinite(values).all() or values.min() < 0:
        raise DatasetError("frames: expected uint8 codes or intensities in [0, 1], found non-finite or negative")
    if values.max() <= 1.0:
        values = values * 255.0
    if values.max() > 255.0:
        raise DatasetError(f"frames: expected uint8 codes or intensities in [0, 1], found values up to {values.max()}")
    return np.rint(values).astype(np.uint8)


def import_authors_log(path: str | Path, horizon: int | None = None) -> Demonstrations:
    """The snippets of the authors' hardware log at ``path`` (see the module), each ``horizon`` steps long.

    Raises:
        DatasetError: for a missing or unreadable file, a missing array, shapes that disagree, or a snippet
            shorter than ``horizon`` (or than 2 steps).
    """
    path = check_path(path, "path")
    if not path.is_file():
        raise DatasetError(f"path: no such file {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [key for key in KEYS if key not in data.files]
            if missing:
                raise DatasetError(f"path: {path} is not an authors' hardware log: no {missing} (it holds "
                                   f"{sorted(data.files)})")
            arrays = {key: np.asarray(data[key]) for key in KEYS}
    except DatasetError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise DatasetError(f"path: {path} is not a readable .npz file ({type(error).__name__})") from None
    frames, states = arrays["frames"], arrays["est_states_encoder"]
    controls = arrays["controls_encoder"].reshape(-1)
    starts = arrays["traj_snippet_start_indices"].astype(np.int64).reshape(-1)
    ends = arrays["traj_snippet_end_indices"].astype(np.int64).reshape(-1)
    if frames.ndim != 3 or states.ndim != 2 or states.shape[0] != 4 or states.shape[1] != frames.shape[2]:
        raise DatasetError(f"path: expected frames (H, W, K) and est_states_encoder (4, K), found {frames.shape} "
                           f"and {states.shape}")
    if len(starts) != len(ends) or not len(starts):
        raise DatasetError(f"path: expected as many snippet starts as ends (at least one), found {len(starts)} "
                           f"and {len(ends)}")
    lengths = ends - (starts + FIRST)
    if (starts + FIRST < 0).any() or (ends > states.shape[1]).any() or (ends - 1 > len(controls)).any():
        raise DatasetError(f"path: a snippet runs past the {states.shape[1]} recorded steps")
    horizon = int(lengths.min()) if horizon is None else check_int(horizon, "horizon", low=2)
    if horizon < 2 or (lengths < horizon).any():
        raise DatasetError(f"horizon: every snippet needs {max(horizon, 2)} steps; the shortest has {lengths.min()}")
    first = starts + FIRST
    pick = lambda array, steps: np.stack([array[..., f:f + steps] for f in first])  # noqa: E731 - (B, ..., steps)
    estimates = np.moveaxis(pick(states, horizon), 1, 2)  # (B, T, 4)
    commanded = pick(controls[None], horizon - 1).transpose(0, 2, 1)  # (B, T-1, 1)
    images = np.moveaxis(pick(_codes(frames), horizon), 3, 1)  # (B, T, H, W)
    return Demonstrations(estimates=estimates, true_states=estimates.copy(), commanded=commanded,
                          applied=commanded.copy(), saturated=np.zeros(commanded.shape[:2], dtype=bool),
                          images=np.ascontiguousarray(images), seeds=np.arange(len(first)),
                          config={"teacher": TEACHER, "source": str(path), "snippets": len(first)})


__all__ = ["import_authors_log"]
