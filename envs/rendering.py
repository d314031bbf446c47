"""Fast greyscale camera frames of dm-control's cart-pole through ``mujoco.Renderer``.

dm-control's ``physics.render`` costs ~20 ms a 125x160 frame here; ``mujoco.Renderer`` directly, with
shadows, reflections and the skybox off, costs a small fraction of that. Frames are uint8 ``(H, W)``;
:func:`to_float` is the one place where they become floats in ``[0, 1]``.
"""

from __future__ import annotations

import copy
from typing import Literal

import cv2
import mujoco
import numpy as np

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_choice

Look = Literal["clean", "default"]
LOOKS = ("clean", "default")
TRACKING_CAMERAS = ("lookatcart",)  # follows the cart: its position would be invisible to an observer
# Our fixed views, as MuJoCo free cameras (``lookat``, ``distance`` m, ``azimuth``/``elevation`` degrees).
# "close": 1.4x nearer than dm-control's "fixed" (4 m), still showing |x| <= 1 m with the cart's 0.2 m
# half-width and the pole from hanging (z = 0) to upright (z = 2) at 125x160 with MuJoCo's 45 degree fovy.
FIXED_VIEWS = {"close": {"lookat": (0.0, 0.0, 1.0), "distance": 2.8, "azimuth": 90.0, "elevation": 0.0}}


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
        camera: a fixed camera: the model's (default dm-control's ``"fixed"``, which sees the whole rail)
            or one of :data:`FIXED_VIEWS` (``"close"``: sees ``|x| <= 1 m`` at 1.4x the resolution).
        look: ``"clean"`` or ``"default"``.
    """

    def __init__(self, model: mujoco.MjModel, *, height: int = 125, width: int = 160, camera: str = "fixed",
                 look: Look = "clean"):
        check_choice(look, LOOKS, "look")
        if camera in TRACKING_CAMERAS:
            raise OptionError(f"camera: {camera!r} follows the cart, so the cart's position is invisible in its "
                              "images; use a fixed camera such as 'fixed'")
        if camera not in FIXED_VIEWS and mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise OptionError(f"camera: no camera named {camera!r} in the model or in FIXED_VIEWS "
                              f"{sorted(FIXED_VIEWS)}")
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
        self._view: str | mujoco.MjvCamera = camera
        if camera in FIXED_VIEWS:
            self._view = mujoco.MjvCamera()
            self._view.type = mujoco.mjtCamera.mjCAMERA_FREE
            for key, value in FIXED_VIEWS[camera].items():
                setattr(self._view, key, value)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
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
        self.renderer.update_scene(data, camera=self._view)
        self.renderer.render(out=self._rgb)
        return cv2.cvtColor(self._rgb, cv2.COLOR_RGB2GRAY)  # ITU-R 601 luma, rounded

    def geom_mask(self, data: mujoco.MjData, geom: str) -> np.ndarray:
        """Where geom ``geom`` is seen in ``data``'s frame (MuJoCo's segmentation rendering): bool ``(H, W)``."""
        index = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom)
        if index < 0:
            raise OptionError(f"geom: no geom named {geom!r} in the model")
        self.renderer.update_scene(data, camera=self._view)
        self.renderer.enable_segmentation_rendering()
        try:
            segments = self.renderer.render()
        finally:
            self.renderer.disable_segmentation_rendering()
        return (segments[..., 0] == index) & (segments[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))

    def metres_per_pixel(self, data: mujoco.MjData) -> float:
        """Metres along the rail per pixel across the frame, at the cart's depth: ``2 D tan(fovy / 2) / H``.

        ``D`` is the distance from the camera to the rail along its view axis, read from the scene's
        OpenGL camera (the mean of its two eyes). Moving the cart by ``s`` times this moves its image by ``s``
        pixels to the right, exactly for the bodies' faces at that depth (perspective shows the sides a
        little). Raises ``OptionError`` when the camera is not square-on to the rail (the rail not along the
        frame's rows), where a move along the rail is not a shift of the frame.
        """
        self.renderer.update_scene(data, camera=self._view)
        eyes = [self.renderer.scene.camera[i] for i in range(2)]
        position = np.mean([eye.pos for eye in eyes], axis=0)
        forward, up = np.asarray(eyes[0].forward, float), np.asarray(eyes[0].up, float)
        right = np.cross(forward, up)
        rail = np.array([1.0, 0.0, 0.0])  # the cart's slide joint moves along world x
        if abs(right @ rail - 1.0) > 1e-6 or abs(forward @ rail) > 1e-6:
            raise OptionError(f"camera: {self.camera!r} is not square-on to the rail (its right axis is "
                              f"{np.round(right, 3).tolist()}), so a move along the rail is not a shift of the frame")
        cart = data.xpos[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "cart")]
        depth = float((cart - position) @ forward)
        camera = eyes[0]
        return depth * (camera.frustum_top - camera.frustum_bottom) / camera.frustum_near / self.height

    def close(self) -> None:
        self.renderer.close()


def to_float(frames: np.ndarray) -> np.ndarray:
    """uint8 frames ``(..., H, W)`` to float32 in ``[0, 1]``: the only place pixels become floats."""
    if frames.dtype != np.uint8:
        raise OptionError(f"frames: expected uint8, found {frames.dtype}")
    return frames.astype(np.float32) / np.float32(255.0)
