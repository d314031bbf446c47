"""Seeded initial conditions for training and test rollouts.

Balance: uniform in a box around upright. The paper's box for its 0.352 m pole is x ±l/3, θ ±15°,
ẋ ±0.05 m/s, θ̇ ±5°/s; for dm-control's l = 1 m pole that box is x ±1/3 m. dm-control's LQG teacher does
not hold all of it under the paper's test (``benchmarks/teacher_box.py``: from the box's corners the
cart runs past 0.5 m), so the default is that box scaled by :data:`BALANCE_SCALE`, the largest scale at
which the teacher passed the paper's test from every corner and from 200 random draws
(``BENCHMARKS.md``, "Teacher initial box").

Swing-up: hanging down (θ = π) with small noise.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_choice, check_int

# Half-widths of the paper's box for a pole of length l = 1 m: (x, θ, ẋ, θ̇).
PAPER_BOX = np.array([1.0 / 3.0, math.radians(15.0), 0.05, math.radians(5.0)])
BALANCE_SCALE = 0.6
SWING_UP_NOISE = np.array([0.05, math.radians(5.0), 0.05, math.radians(5.0)])

Task = Literal["balance", "swingup"]


def balance_box(scale: float = BALANCE_SCALE) -> np.ndarray:
    """Half-widths ``(4,)`` of the balance box: :data:`PAPER_BOX` times ``scale``."""
    if not (isinstance(scale, int | float) and 0 < scale <= 10):
        raise OptionError(f"scale: expected a number in (0, 10], found {scale!r}")
    return PAPER_BOX * scale


def box_corners(half_widths: np.ndarray) -> np.ndarray:
    """The ``2^4`` corners of the box ``[-h, h]``, shape ``(16, 4)``."""
    signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 4, indexing="ij")).reshape(4, -1).T
    return signs * np.asarray(half_widths)


def draw_initial_states(count: int, seed: int, task: Task = "balance", *, scale: float = BALANCE_SCALE) -> np.ndarray:
    """``count`` initial states ``(x, θ, ẋ, θ̇)``, shape ``(count, 4)``, from ``seed`` alone.

    Balance: uniform in :func:`balance_box` ``(scale)``. Swing-up: ``θ = π`` plus uniform noise of
    :data:`SWING_UP_NOISE` (``scale`` unused).
    """
    check_choice(task, ("balance", "swingup"), "task")
    check_int(count, "count", low=0)
    check_int(seed, "seed", low=0)
    rng = np.random.default_rng(seed)
    if task == "balance":
        half = balance_box(scale)
        return rng.uniform(-half, half, size=(count, 4))
    states = rng.uniform(-SWING_UP_NOISE, SWING_UP_NOISE, size=(count, 4))
    states[:, 1] += math.pi
    return states
