"""What the pixel gains look at (the paper's Fig. 4 reading): the share of ``|L|`` on pole, cart and static pixels.

Each pixel's intensity over the demonstrations is regressed on the true ``(x, θ)``: a pixel whose intensity
varies (standard deviation above ``threshold`` grey levels) is a *pole* pixel when ``θ`` explains more of its
variation than ``x`` (``|b_θ| std θ > |b_x| std x``), else a *cart* pixel; the rest are *static*.
"""

from __future__ import annotations

import numpy as np

from p2t_torch.errors import OptionError

ROLES = ("static", "cart", "pole")
STATE_NAMES = ("x", "θ", "ẋ", "θ̇")


def pixel_roles(images: np.ndarray, states: np.ndarray, threshold: float = 2.0) -> np.ndarray:
    """``(p,)`` roles (indices into :data:`ROLES`) of the pixels of ``images (N, H, W)`` (or ``(N, p)``) seen in
    true ``states (N, 4)``."""
    pixels = np.asarray(images, dtype=np.float64).reshape(len(images), -1)
    states = np.asarray(states, dtype=np.float64)
    if states.shape != (len(pixels), 4):
        raise OptionError(f"states: expected shape ({len(pixels)}, 4), one per image, found {states.shape}")
    roles = np.zeros(pixels.shape[1], dtype=np.int64)
    varying = pixels.std(axis=0) > threshold
    if not varying.any():
        return roles
    design = np.column_stack([np.ones(len(states)), states[:, 0], states[:, 1]])
    slopes = np.linalg.lstsq(design, pixels[:, varying], rcond=None)[0]  # (3, q)
    by_cart = np.abs(slopes[1]) * states[:, 0].std()
    by_pole = np.abs(slopes[2]) * states[:, 1].std()
    roles[varying] = np.where(by_pole > by_cart, ROLES.index("pole"), ROLES.index("cart"))
    return roles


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
