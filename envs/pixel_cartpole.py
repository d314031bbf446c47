"""dm-control's cart-pole as a pixel environment: camera frames for students, privileged state for teachers.

The plant is dm-control's MuJoCo model (RK4), run at a configurable control rate with physics
sub-steps, masses scaled away from the nominal model, process noise on the applied force and
quantised encoders for the teacher, after the paper's simulation.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from dm_control import suite
from p2t.envs.cartpole_model import wrap_angle
from p2t.envs.image_ops import ImageOp, Pipeline
from p2t.envs.rendering import LOOKS, CartPoleRenderer, Look

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_choice, check_int, check_number


@dataclass(frozen=True)
class PixelCartPoleConfig:
    """Settings (paper defaults).

    Attributes:
        task: dm-control's ``"balance"`` or ``"swingup"`` domain task (model and start).
        control_rate: Hz (60 balance, 30 swing-up in the paper).
        physics_step: MuJoCo's time step; ``1 / (control_rate * physics_step)`` must be an integer.
        mass_scale: cart and pole masses (and inertia) times this over the nominal model (paper: 1.05).
        force_noise: the applied force gets ``force_noise / sqrt(dt) * N(0, 1)`` on top (N; paper: 0.05).
        encoder_counts: quantisation of the teacher's encoders, counts per pole length and per 2π.
        height, width, camera, look: the camera (see :class:`~p2t.envs.rendering.CartPoleRenderer`).
        image_ops: :mod:`~p2t.envs.image_ops` operations applied to every rendered frame, in order
            (preprocessing and disturbances); ``image_seed`` seeds their random draws.
    """

    task: str = "balance"
    control_rate: float = 60.0
    physics_step: float = 1.0 / 120.0
    mass_scale: float = 1.05
    force_noise: float = 0.05
    encoder_counts: int = 600
    height: int = 125
    width: int = 160
    camera: str = "fixed"
    look: Look = "clean"
    image_ops: tuple[ImageOp, ...] = ()
    image_seed: int = 0

    def __post_init__(self) -> None:
        """Each field's type and range, one line naming it (a config file is read through here)."""
        for name in ("control_rate", "physics_step", "mass_scale"):
            check_number(getattr(self, name), name, low=0.0, strict=True)
        check_number(self.force_noise, "force_noise", low=0.0)
        for name, low in (("encoder_counts", 1), ("height", 1), ("width", 1), ("image_seed", 0)):
            check_int(getattr(self, name), name, low=low)
        for name in ("task", "camera", "look"):
            if not isinstance(getattr(self, name), str):
                raise OptionError(f"{name}: expected a name, found {getattr(self, name)!r}")
        check_choice(self.task, ("balance", "swingup"), "task")
        check_choice(self.look, LOOKS, "look")  # the camera is checked against the model when it is built
        if isinstance(self.image_ops, ImageOp) or not isinstance(self.image_ops, list | tuple):
            found = type(self.image_ops).__name__
            raise OptionError(f"image_ops: expected a sequence of image operations, found {found}"
                              + (f"; wrap it in a list: [{found}(...)]" if isinstance(self.image_ops, ImageOp) else ""))

    @property
    def observation_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the frames a student sees: the render size after :attr:`image_ops`."""
        return Pipeline(self.image_ops).output_shape((self.height, self.width))

    def to_dict(self) -> dict:
        """Plain data for configs and dataset headers (image operations by :meth:`Pipeline.spec`)."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        fields["image_ops"] = Pipeline(self.image_ops, seed=self.image_seed).spec()["ops"]
        return fields

    @classmethod
    def from_dict(cls, fields: dict) -> PixelCartPoleConfig:
        """Inverse of :meth:`to_dict`."""
        fields = dict(fields)
        fields["image_ops"] = Pipeline.from_spec({"ops": fields.get("image_ops", [])}).ops
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - known)
        if unknown:
            raise OptionError(f"config: unknown field(s) {unknown}; expected some of {sorted(known)}")
        return cls(**fields)

    def replace(self, **changes) -> PixelCartPoleConfig:
        return dataclasses.replace(self, **changes)

    @property
    def substeps(self) -> int:
        ratio = 1.0 / (self.control_rate * self.physics_step)
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise OptionError(f"control_rate: 1 / (control_rate * physics_step) = {ratio:.6g} must be a whole "
                              "number of physics steps")
        return round(ratio)

    @property
    def dt(self) -> float:
        return 1.0 / self.control_rate


def encoder_readings(states: np.ndarray, counts: int, pole_length: float = 1.0) -> np.ndarray:
    """What the encoders read in true states ``(..., 4)``: ``(x, θ)`` rounded to ``pole_length / counts`` and
    ``2π / counts``, ``(..., 2)``; the same readings a rollout's teacher was given."""
    steps = np.array([pole_length / counts, 2 * math.pi / counts])
    return np.round(np.asarray(states)[..., :2] / steps) * steps


class PixelCartPole:
    """One cart-pole: ``reset(state) -> frame``, ``step(force) -> frame``; frames uint8 ``(H, W)``.

    State ``(x, θ, ẋ, θ̇)`` with ``θ = 0`` upright (wrapped to ``[-π, π)``), read by :attr:`state` (for
    teachers and scoring, never for students) and as quantised :meth:`encoders`.

    Args:
        config: :class:`PixelCartPoleConfig`.
        seed: seeds the force noise and, with the episode count, the image operations' draws.
        renderer: a :class:`CartPoleRenderer` to share with other cart-poles of the same config.
    """

    def __init__(self, config: PixelCartPoleConfig | None = None, seed: int = 0,
                 renderer: CartPoleRenderer | None = None):
        self.config = config = PixelCartPoleConfig() if config is None else config
        if not isinstance(config, PixelCartPoleConfig):
            raise OptionError(f"config: expected a PixelCartPoleConfig, found {type(config).__name__} "
                              "(a dict reads with PixelCartPoleConfig.from_dict)")
        check_int(seed, "seed", low=0)
        self.substeps = config.substeps
        self.physics = suite.load("cartpole", config.task).physics
        model = self.physics.model
        # The motor: ctrl in [-1, 1] times its gear (cartpole.xml: 10), so the force limit is the gear.
        self.force_limit = float(model.actuator_gear[0, 0])
        model.opt.timestep = config.physics_step
        model.body_mass[1:] *= config.mass_scale
        model.body_inertia[1:] *= config.mass_scale
        self.pole_length = 1.0
        # Cart-poles of one config may share a renderer (it renders whichever MjData it is given).
        self.owns_renderer = renderer is None
        self.renderer = renderer or CartPoleRenderer(model.ptr, height=config.height, width=config.width,
                                                     camera=config.camera, look=config.look)
        self.rng = np.random.default_rng(seed)
        self.seed, self.episodes = seed, 0
        self.pipeline = Pipeline(config.image_ops, seed=config.image_seed)
        self.saturated = False
        self.applied_force = 0.0

    @property
    def state(self) -> np.ndarray:
        """True ``(x, θ, ẋ, θ̇)``, float64 ``(4,)``."""
        qpos, qvel = self.physics.data.qpos, self.physics.data.qvel
        theta = float(wrap_angle_np(qpos[1]))
        return np.array([qpos[0], theta, qvel[0], qvel[1]])

    def encoders(self) -> np.ndarray:
        """Quantised ``(x, θ)``: ``encoder_counts`` per pole length and per 2π (:func:`encoder_readings`)."""
        return encoder_readings(self.state, self.config.encoder_counts, self.pole_length)

    def render(self) -> np.ndarray:
        """The student's frame: the camera image through :attr:`PixelCartPoleConfig.image_ops`."""
        return self.pipeline(self.renderer.render(self.physics.data.ptr))

    def metres_per_pixel(self) -> float:
        """Metres along the rail per pixel across the frame (:meth:`CartPoleRenderer.metres_per_pixel`)."""
        return self.renderer.metres_per_pixel(self.physics.data.ptr)

    def close(self) -> None:
        """Free the renderer's GL context (if this cart-pole made it); safe to call twice.

        Call it (or use ``with PixelCartPole(...) as env``) rather than leaving it to garbage collection:
        an interrupt (Ctrl-C) that lands in a finaliser is printed as "Exception ignored" and lost.
        """
        if self.owns_renderer:
            self.renderer.close()

    def __enter__(self) -> PixelCartPole:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def reset(self, state: np.ndarray) -> np.ndarray:
        """Set ``(x, θ, ẋ, θ̇)`` and return the frame."""
        try:
            state = np.asarray(state, dtype=np.float64)
        except (TypeError, ValueError):
            raise OptionError(f"state: expected 4 finite numbers (x, θ, ẋ, θ̇), found {state!r}") from None
        if state.shape != (4,) or not np.isfinite(state).all():
            raise OptionError(f"state: expected 4 finite numbers (x, θ, ẋ, θ̇), found {state!r}")
        with self.physics.reset_context():
            self.physics.data.qpos[:] = state[:2]
            self.physics.data.qvel[:] = state[2:]
            self.physics.data.ctrl[:] = 0.0
            self.physics.data.qfrc_applied[:] = 0.0
        self.saturated, self.applied_force = False, 0.0
        self.pipeline.reset((self.seed, self.episodes), (self.config.height, self.config.width))
        self.episodes += 1
        return self.render()

    def step(self, force: float, render: bool = True) -> np.ndarray | None:
        """Hold ``force`` (N, on the cart) for one control period and return the new frame (``None`` if not ``render``).

        The motor saturates at ±10 N (:attr:`saturated` records it); the process noise is an external
        force on the cart, outside the motor's limit.
        """
        if self.episodes == 0:
            raise OptionError("step: no episode is running; call reset(state) first (the model's default state is "
                              "no start of ours)")
        try:
            force = float(force)
        except (TypeError, ValueError):
            raise OptionError(f"force: expected one finite number (N), found {force!r}") from None
        if not math.isfinite(force):
            raise OptionError(f"force: expected a finite number, found {force!r}")
        ctrl = max(-1.0, min(1.0, force / self.force_limit))
        self.saturated = abs(force) > self.force_limit
        noise = self.config.force_noise / math.sqrt(self.config.dt) * float(self.rng.standard_normal())
        self.applied_force = ctrl * self.force_limit + noise
        self.physics.data.ctrl[:] = ctrl
        self.physics.data.qfrc_applied[0] = noise
        for _ in range(self.substeps):
            self.physics.step()
        return self.render() if render else None


def rail_metres_per_pixel(config: PixelCartPoleConfig) -> float:
    """:meth:`PixelCartPole.metres_per_pixel` of ``config``'s camera (a renderer is made once per camera and size)."""
    return _rail_metres_per_pixel(config.task, config.camera, config.height, config.width)


@functools.cache
def _rail_metres_per_pixel(task: str, camera: str, height: int, width: int) -> float:
    with PixelCartPole(PixelCartPoleConfig(task=task, camera=camera, height=height, width=width)) as cart:
        return cart.metres_per_pixel()


def wrap_angle_np(theta: float) -> float:
    """``θ`` wrapped to ``[-π, π)`` (numpy twin of :func:`~p2t.envs.cartpole_model.wrap_angle`)."""
    return (theta + math.pi) % (2 * math.pi) - math.pi


__all__ = ["PixelCartPole", "PixelCartPoleConfig", "encoder_readings", "wrap_angle", "wrap_angle_np"]
