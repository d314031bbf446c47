"""What the pixel gains look at (the paper's Fig. 4 reading): the share of ``|L|`` on pole, cart and static pixels.

The roles come from the renderer: frames of the cart-pole at ``grid`` cart positions across the range the
demonstrations cover, each upright and tilted to the largest angle they show either way. A pixel that
changes when only the pole tilts is a *pole* pixel; one that changes only as the cart moves is a *cart*
pixel; the rest are *static*. (A regression of each pixel on the true ``(x, θ)`` cannot tell them
apart: the pole moves with the cart, and ``x`` varies far more than ``θ`` in the demonstrations.)
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from p2t_torch.errors import OptionError

ROLES = ("static", "cart", "pole")
STATE_NAMES = ("x", "θ", "ẋ", "θ̇")


def pixel_roles(render: Callable[[np.ndarray], np.ndarray], states: np.ndarray, *, grid: int = 9,
                threshold: float = 8.0) -> np.ndarray:
    """``(p,)`` roles (indices into :data:`ROLES`) of the pixels of ``render(state) -> (H, W)`` frames, over the
    ranges of ``x`` and ``|θ|`` in ``states (..., 4)``; a pixel "changes" by more than ``threshold`` grey levels."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, 4)
    if states.shape[0] == 0 or not np.isfinite(states).all():
        raise OptionError("states: expected finite (x, θ, ẋ, θ̇) rows, found none or NaN/Inf")
    tilt = float(np.abs(states[:, 1]).max())
    pole = cart = None
    upright_frames = []
    for x in np.linspace(states[:, 0].min(), states[:, 0].max(), grid):
        upright = np.asarray(render(np.array([x, 0.0, 0.0, 0.0])), dtype=np.float64)
        upright_frames.append(upright)
        for angle in (-tilt, tilt):
            tilted = np.abs(np.asarray(render(np.array([x, angle, 0.0, 0.0])), dtype=np.float64) - upright)
            pole = tilted if pole is None else np.maximum(pole, tilted)
    frames = np.stack(upright_frames)
    cart = frames.max(axis=0) - frames.min(axis=0)
    roles = np.zeros(frames.shape[1:], dtype=np.int64)
    roles[cart > threshold] = ROLES.index("cart")
    roles[pole > threshold] = ROLES.index("pole")
    return roles.reshape(-1)


def gain_shares(gain_l: np.ndarray, roles: np.ndarray) -> dict[str, dict[str, float]]:
    """Per row of ``L (n, p)`` (named by :data:`STATE_NAMES`): the share of ``Σ|L|`` on each role's pixels."""
    magnitude = np.abs(np.asarray(gain_l, dtype=np.float64))
    if magnitude.shape[1] != roles.shape[0]:
        raise OptionError(f"gain_l: {magnitude.shape[1]} pixels per row, the roles cover {roles.shape[0]}")
    shares = {}
    for row, name in zip(magnitude, STATE_NAMES, strict=False):
        total = float(row.sum()) or 1.0
        shares[name] = {role: float(row[roles == index].sum()) / total for index, role in enumerate(ROLES)}
    return shares


__all__ = ["ROLES", "STATE_NAMES", "gain_shares", "pixel_roles"]
