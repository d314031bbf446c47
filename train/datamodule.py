"""Demonstrations as Lightning data: trajectories split into train and validation, windows of ``k`` steps.

A sample is a window of ``k + 1`` consecutive steps of one trajectory: the teacher's estimates
``states (k+1, n)``, its commands ``inputs (k, m)`` and the frames ``images (k+1, p)`` flattened, kept as
``uint8`` codes until the batch reaches the observer (read there as ``code / 255``). Windows never cross
trajectories, and the split is by trajectory, never by sample, so validation steps are never neighbours
of training steps. Everything is deterministic for a seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch
from p2t.envs.demonstrations import Demonstrations
from torch.utils.data import DataLoader, Dataset

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int, check_number


class TrajectoryWindows(Dataset):
    """The windows of ``window + 1`` consecutive steps of every trajectory, starting every ``stride`` steps.

    Args:
        states: ``(B, T, n)`` float; inputs: ``(B, T-1, m)`` float, or ``None`` (folded observers);
        images: ``(B, T, p)`` (``uint8`` stays ``uint8``); window: ``k >= 1`` steps (``k <= T - 1``).
        measurements: what the teacher's sensors read, ``(B, T, q)``, served as ``"measurements"``, or ``None``.
        frames: images per step: ``C > 1`` serves each step's stack of the last ``C`` frames, ``(C p)``, the
            oldest first and the trajectory's first frame repeated before it has ``C`` (as
            :func:`~p2t_torch.pixels.stack_frames` and the policy); gathered per batch, never stored.
        stride: steps between window starts (1: every window; ``window``: windows that share only their end
            states, so each frame is encoded about once per epoch instead of ``window + 1`` times).
    """

    def __init__(self, states: torch.Tensor, inputs: torch.Tensor | None, images: torch.Tensor, window: int = 1,
                 frames: int = 1, stride: int = 1, measurements: torch.Tensor | None = None):
        self.window = check_int(window, "window", low=1)
        self.frames = check_int(frames, "frames", low=1)
        self.stride = check_int(stride, "stride", low=1)
        batch, horizon = states.shape[:2]
        if self.window > horizon - 1:
            raise OptionError(f"window: {window} steps do not fit trajectories of {horizon} samples")
        self.states, self.inputs, self.images, self.measurements = states, inputs, images, measurements
        self.starts_per_trajectory = (horizon - self.window - 1) // self.stride + 1
        self.trajectories = batch

    def __len__(self) -> int:
        return self.trajectories * self.starts_per_trajectory

    def locate(self, index: int) -> tuple[int, int]:
        """``(trajectory, first step)`` of window ``index``."""
        trajectory, position = divmod(index, self.starts_per_trajectory)
        return trajectory, position * self.stride

    def __getitem__(self, index: int | list[int]) -> dict[str, torch.Tensor]:
        """One window, or a whole batch at once for a list of indices (one gather per array, stacked along a
        leading batch dimension: what the data module's batch sampler asks for)."""
        if not isinstance(index, int):
            return self._batch(torch.as_tensor(index, dtype=torch.long))
        trajectory, start = self.locate(index)
        steps = slice(start, start + self.window + 1)
        item = {"states": self.states[trajectory, steps], "images": self._frames(trajectory, torch.arange(
            start, start + self.window + 1))}
        if self.inputs is not None:
            item["inputs"] = self.inputs[trajectory, start:start + self.window]
        if self.measurements is not None:
            item["measurements"] = self.measurements[trajectory, steps]
        return item

    def _frames(self, rows, steps: torch.Tensor) -> torch.Tensor:
        """The images at ``steps`` of trajectories ``rows``: ``(..., p)``, or their stacks ``(..., C p)``."""
        if self.frames == 1:
            return self.images[rows, steps]
        stacked = (steps.unsqueeze(-1) + torch.arange(self.frames) - (self.frames - 1)).clamp(min=0)
        rows = rows.unsqueeze(-1) if isinstance(rows, torch.Tensor) else rows
        return self.images[rows, stacked].flatten(-2)

    def _batch(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        trajectory, start = index // self.starts_per_trajectory, (index % self.starts_per_trajectory) * self.stride
        steps = start.unsqueeze(1) + torch.arange(self.window + 1)  # (b, k+1)
        rows = trajectory.unsqueeze(1)
        batch = {"states": self.states[rows, steps], "images": self._frames(rows, steps)}
        if self.inputs is not None:
            batch["inputs"] = self.inputs[rows, steps[:, :-1]]
        if self.measurements is not None:
            batch["measurements"] = self.measurements[rows, steps]
        return batch


class EpochBatches(torch.utils.data.Sampler):
    """Batches of indices of ``range(size)``: in order, or shuffled by a permutation drawn from ``(seed, epoch)``,
    the same for the same epoch in every run, so a run resumed at an epoch boundary sees the batches the
    uninterrupted run saw. Lightning calls :meth:`set_epoch` before each epoch."""

    def __init__(self, size: int, batch_size: int, seed: int, shuffle: bool = True):
        self.size, self.batch_size, self.seed, self.shuffle, self.epoch = size, batch_size, seed, shuffle, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return -(-self.size // self.batch_size)

    def __iter__(self):
        # A generator: the order is drawn at the first batch, after Lightning's set_epoch. (On a resumed run
        # Lightning creates the iterator before set_epoch; an eager permutation used the stale epoch.)
        if self.shuffle:
            generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
            order = torch.randperm(self.size, generator=generator)
        else:
            order = torch.arange(self.size)
        yield from order.split(self.batch_size)


def split_trajectories(count: int, validation: float | int, seed: int) -> tuple[list[int], list[int]]:
    """Train and validation trajectory indices of ``count``: ``validation`` trajectories (an int) or that
    fraction of them (a float in ``[0, 1)``, at least one when positive), drawn by a seeded permutation.

    Raises:
        OptionError: a split that leaves no training trajectory, or a bad ``validation``.
    """
    if isinstance(validation, bool) or not isinstance(validation, int | float):
        raise OptionError(f"validation: expected a count or a fraction in [0, 1), found {validation!r}")
    if isinstance(validation, float):
        fraction = check_number(validation, "validation", low=0.0)
        if fraction >= 1.0:
            raise OptionError(f"validation: a fraction must be below 1, found {validation!r}")
        held = max(1, round(fraction * count)) if fraction > 0 else 0
    else:
        held = check_int(validation, "validation", low=0)
    if held >= count:
        raise OptionError(f"validation: holding out {held} of {count} trajectories leaves none to train on")
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed)).tolist()
    return sorted(order[held:]), sorted(order[:held])


class DemonstrationsDataModule(pl.LightningDataModule):
    """Saved :class:`~p2t.envs.demonstrations.Demonstrations` for training observers.

    Args:
        path: the ``.npz`` written by ``collect`` (or give ``demonstrations``).
        trajectories: use the first this many (``None``: all).
        validation: held-out trajectories, a count or a fraction.
        window: ``k``, steps per sample (1: the paper's one-step regression; more for rollout losses).
        batch_size: windows per batch; ``None``: every training window in one batch (full-batch descent).
        folded: no inputs (for folded observers).
        frames: images per step (``C > 1``: stacks of the last ``C``, for encoders of frame stacks).
        stride: steps between window starts (see :class:`TrajectoryWindows`).
        seed: the split's and the shuffling's seed.
        measurements: serve the teacher's encoder readings (:meth:`Demonstrations.encoder_readings
            <p2t.envs.demonstrations.Demonstrations.encoder_readings>`) as ``"measurements"``.
    """

    def __init__(self, path: str | None = None, *, trajectories: int | None = None, validation: int | float = 0.2,
                 window: int = 1, batch_size: int | None = 256, folded: bool = False, frames: int = 1, seed: int = 0,
                 demonstrations: Demonstrations | None = None, stride: int = 1, measurements: bool = False):
        super().__init__()
        if (path is None) == (demonstrations is None):
            raise OptionError("path: give the demonstrations file (path) or the demonstrations, not both or neither")
        self.path = None if path is None else Path(path)
        self.trajectories = None if trajectories is None else check_int(trajectories, "trajectories", low=1)
        self.validation = validation
        self.window = check_int(window, "window", low=1)
        self.batch_size = None if batch_size is None else check_int(batch_size, "batch_size", low=1)
        self.folded = bool(folded)
        self.frames = check_int(frames, "frames", low=1)
        self.stride = check_int(stride, "stride", low=1)
        self.seed = check_int(seed, "seed", low=0)
        self.measurements = bool(measurements)
        self._demonstrations = demonstrations
        self.train_set: TrajectoryWindows | None = None
        self.val_set: TrajectoryWindows | None = None

    def demonstrations(self) -> Demonstrations:
        if self._demonstrations is None:
            self._demonstrations = Demonstrations.load(self.path)
        return self._demonstrations

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is not None:
            return
        demos = self.demonstrations()
        count = len(demos) if self.trajectories is None else self.trajectories
        if count > len(demos):
            raise OptionError(f"trajectories: {count} requested, the data hold {len(demos)}")
        train, held = split_trajectories(count, self.validation, self.seed)
        self.train_indices, self.val_indices = train, held
        self.train_set = self._windows(demos, train)
        self.val_set = self._windows(demos, held) if held else None

    def _windows(self, demos: Demonstrations, indices: list[int]) -> TrajectoryWindows:
        part = demos.select(np.asarray(indices))
        inputs = None if self.folded else torch.from_numpy(part.commanded)
        readings = torch.from_numpy(part.encoder_readings()) if self.measurements else None
        return TrajectoryWindows(torch.from_numpy(part.estimates), inputs, torch.from_numpy(part.observation_codes()),
                                 self.window, self.frames, self.stride, readings)

    @property
    def num_train_samples(self) -> int:
        """One-step samples (transitions) in the training trajectories: the ``N`` of the closed form's sum."""
        self.setup()
        return self.train_set.trajectories * (self.train_set.states.shape[1] - 1)

    def _loader(self, dataset: TrajectoryWindows, shuffle: bool) -> DataLoader:
        size = len(dataset) if self.batch_size is None else self.batch_size
        batches = EpochBatches(len(dataset), size, self.seed, shuffle=shuffle)
        return DataLoader(dataset, batch_size=None, sampler=batches)  # each item is a whole batch

    def train_dataloader(self) -> DataLoader:
        self.setup()
        return self._loader(self.train_set, shuffle=self.batch_size is not None)

    def val_dataloader(self) -> DataLoader | list:
        self.setup()
        return [] if self.val_set is None else self._loader(self.val_set, shuffle=False)


__all__ = ["DemonstrationsDataModule", "EpochBatches", "TrajectoryWindows", "split_trajectories"]
