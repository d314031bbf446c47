"""The settings of ``p2t run`` (:class:`CameraRunConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from p2t.experiments.settings import Settings

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int, check_number


@dataclass
class CameraRunConfig(Settings):
    """A deployment (:func:`~p2t.envs.deploy.export_deployment`; ``p2t fit`` writes one beside each observer) on a
    camera or a video.

    Attributes:
        policy: the deployment file.
        camera: an OpenCV camera index; ``video``: a video file or an image sequence (``frames/%06d.png``) instead.
        steps, seconds: stop after this many ticks or seconds (the first reached; neither: until the stream
            ends or Ctrl-C).
        rate_hz: ticks a second (``None``: the deployment's); ``pace``: keep it (``False``: back to back).
        resize: resize every frame to the camera size the deployment was fitted on, before its preprocessing.
        actuator: ``"module:function"``, a callable ``force -> applied force or None`` that drives the motor;
            ``None``: a dry run, torques only recorded.
        initial_estimate: ``x̂_0`` (``None``: the deployment's).
    """

    PRESETS: ClassVar[str] = "camera"

    policy: str | None = None
    camera: int = 0
    video: str | None = None
    steps: int | None = None
    seconds: float | None = None
    rate_hz: float | None = None
    pace: bool = True
    resize: bool = False
    actuator: str | None = None
    initial_estimate: list[float] | None = None

    def __post_init__(self) -> None:
        check_int(self.camera, "camera", low=0)
        if self.steps is not None:
            check_int(self.steps, "steps", low=1)
        for name in ("seconds", "rate_hz"):
            if getattr(self, name) is not None:
                check_number(getattr(self, name), name, low=0.0, strict=True)
        if self.actuator is not None and (not isinstance(self.actuator, str) or self.actuator.count(":") != 1
                                          or not all(self.actuator.split(":"))):
            raise OptionError(f"actuator: expected 'module:function', found {self.actuator!r}")
        if self.initial_estimate is not None and (
                not isinstance(self.initial_estimate, list) or
                not all(isinstance(v, int | float) and math.isfinite(v) for v in self.initial_estimate)):
            raise OptionError(f"initial_estimate: expected a list of finite numbers, found {self.initial_estimate!r}")


__all__ = ["CameraRunConfig"]
