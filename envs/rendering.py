"""Fast greyscale camera frames of dm-control's cart-pole through ``mujoco.Renderer``.

dm-control's ``physics.render`` costs ~20 ms a 125x160 frame here; ``mujoco.Renderer`` directly, with
shadows, reflections and the skybox off, costs a small fraction of that. Frames are uint8 ``(H, W)``;
:func:`to_float` is the one place where they become floats in ``[0, 1]``.
"""

from __future__ import annotations

import copy
from typing import Literal

import mujoco
import numpy as np

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_choice

Look = Literal["clean", "default"]
LOOKS = ("clean", "default")
TRACKING_CAMERAS = ("lookatcart",)  # follows the cart: its position would be invisible to an observer
# ITU-R 601 luma weights for RGB -> grey.
LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


class CartPoleRenderer:
    """Renders ``(H, W)`` uint8 greyscale frames from a fixed camera.

    Looks:
        - ``"clean"``: floor and rails hidden, black background, white cart and pole: sparse frames,
          like the authors' thresholded images (most pixels exactly 0).
        - ``"default"``: dm-control's own materials (floor grid, rails), still without shadows,
          reflections or skybox.

    Args:
        model: the cart-pole's ``mujoco.MjModel`` (``physics.model.ptr``); a copy is recoloured, so the
            physics' own model is untouched.
        height, width: frame size in pixels.
        camera: a fixed camera's name (default dm-control's ``"fixed"``, which sees the whole rail).
        look: ``"clean"`` or ``"default"``.
    """

    def __init__(self, model: mujoco.MjModel, *, height: int = 125, width: int = 160, camera: str = "fixed",
                 look: Look = "clean"):
        check_choice(look, LOOKS, "look")
        if camera in TRACKING_CAMERAS:
            raise OptionError(f"camera: {camera!r} follows the cart, so the cart's position is invisible in its "
                              "images; use a fixed camera such as 'fixed'")
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise OptionError(f"camera: no camera named {camera!r} in the model")
        for name, value in (("height", height), ("width", width)):
            if not isinstance(value, int) or value < 1:
                raise OptionError(f"{name}: expected an int >= 1, found {value!r}")
        self.model = copy.deepcopy(model)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.height, self.width, self.camera, self.look = height, width, camera, look
        if look == "clean":
            self._recolour_clean()
        self.renderer = mujoco.Renderer(self.model, height=height, width=width)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            self.renderer.scene.flags[flag] = False

    def _recolour_clean(self) -> None:
        for index in range(self.model.ngeom):
            name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, index) or ""
            self.model.geom_matid[index] = -1  # plain colours, no textures
            if name in ("floor", "rail1", "rail2"):
                self.model.geom_rgba[index] = (0.0, 0.0, 0.0, 0.0)
            else:
                self.model.geom_rgba[index] = (1.0, 1.0, 1.0, 1.0)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The frame of ``data``'s current state: uint8 ``(height, width)``."""
        self.renderer.update_scene(data, camera=self.camera)
        rgb = self.renderer.render()
        return np.rint(rgb.astype(np.float32) @ LUMA).astype(np.uint8)

    def close(self) -> None:
        self.renderer.close()


def to_float(frames: np.ndarray) -> np.ndarray:
    """uint8 frames ``(..., H, W)`` to float32 in ``[0, 1]``: the only place pixels become floats."""
    if frames.dtype != np.uint8:
        raise OptionError(f"frames: expected uint8, found {frames.dtype}")
    return frames.astype(np.float32) / np.float32(255.0)
