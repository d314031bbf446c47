"""Sampled augmentation: demonstration frames replicated with random disturbances drawn by ``envs.image_ops``.

The sampled counterpart of the marginalised fit (:mod:`p2t_torch.robust`): copy ``c`` of frame ``k`` of
trajectory ``b`` is the frame through ``Pipeline(ops, seed)`` reset at episode ``(c, b, k)``, so each
frame gets its own draw (as the marginalised model assumes) and any copy is recomputed exactly from the
stored parameters (:meth:`Augmentation.spec`: the operations, the number of copies, the seed) instead of
being stored. The demonstrations are never altered: :meth:`Augmentation.images` returns a new array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from p2t.envs.image_ops import ImageOp, Pipeline

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int


@dataclass(frozen=True)
class Augmentation:
    """``copies`` disturbed copies of every frame, drawn by ``ops`` from ``seed``."""

    ops: tuple[ImageOp, ...]
    copies: int
    seed: int = 0

    def __post_init__(self):
        if not self.ops:
            raise OptionError("ops: an augmentation needs at least one image operation")
        Pipeline(self.ops)  # refuses anything that is not an envs.image_ops operation
        check_int(self.copies, "copies", low=1)
        check_int(self.seed, "seed", low=0)

    def spec(self) -> dict:
        """The parameters every copy is recomputed from."""
        return {"copies": self.copies, **Pipeline(self.ops, seed=self.seed).spec()}

    def images(self, frames: np.ndarray) -> np.ndarray:
        """``frames (B, T, H, W)`` uint8 → ``(copies * B, T, H, W)``, copy-major (a new array)."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.dtype != np.uint8:
            raise OptionError(f"frames: expected uint8 (B, T, H, W), found {frames.dtype} {frames.shape}")
        pipeline = Pipeline(self.ops, seed=self.seed)
        batch, horizon, height, width = frames.shape
        out = np.empty((self.copies, batch, horizon, height, width), dtype=np.uint8)
        for copy in range(self.copies):
            for trajectory in range(batch):
                for step in range(horizon):
                    pipeline.reset((copy, trajectory, step), (height, width))
                    out[copy, trajectory, step] = pipeline(frames[trajectory, step])
        return out.reshape(self.copies * batch, horizon, height, width)

    def repeat(self, array: np.ndarray) -> np.ndarray:
        """``array (B, ...)`` (states, inputs) repeated to match :meth:`images`, ``(copies * B, ...)``."""
        array = np.asarray(array)
        return np.concatenate([array] * self.copies, axis=0)


__all__ = ["Augmentation"]
