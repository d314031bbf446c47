"""The robustness study's settings (:class:`RobustnessConfig`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.settings import Settings, check_device

from p2t_torch.errors import OptionError


@dataclass
class RobustnessConfig(Settings):
    """Settings of the robust-fitting experiment (defaults: the ``paper`` preset).

    Attributes:
        experiment: the sweep preset whose camera, demonstrations, starts and scoring are used.
        size: demonstrations fitted on (``None``: the experiment's largest size).
        areas, probabilities, stds: the robust fit's candidate occlusion areas, fractions of frames occluded
            and noise levels (grey levels); every combination is fitted and one is chosen on the validation
            starts.
        occlusions, noises, shifts: the test curves: occluded fraction, noise σ, camera shift (px).
        validation_conditions: the disturbances the validation score averages over, beside the clean loops.
        test, validation: closed-loop starts; ridge: on ``L``; device: where the fits run (``"cpu"``, ``"cuda:N"``).
        mirror, translate: both fits, plain and robust, also on the demonstrations' mirrors and moved copies
            (:attr:`ExperimentConfig.mirror`, :attr:`ExperimentConfig.translate`); off by default.
    """

    PRESETS: ClassVar[str] = "robustness"

    env: dict = field(default_factory=dict)  # unused: the camera is the experiment preset's
    experiment: str = "paper"
    size: int | None = None
    areas: list[float] = field(default_factory=lambda: [0.1, 0.2])
    probabilities: list[float] = field(default_factory=lambda: [1e-4, 1e-3, 1e-2, 1.0])
    stds: list[float] = field(default_factory=lambda: [0.0, 1.0, 10.0])
    occlusions: list[float] = field(default_factory=lambda: [0.05, 0.1, 0.2, 0.3])
    noises: list[float] = field(default_factory=lambda: [5.0, 10.0, 20.0])
    shifts: list[int] = field(default_factory=lambda: [1, 2, 4])
    validation_area: float = 0.1
    validation_std: float = 10.0
    test: int = 100
    validation: int = 20
    ridge: float = 1e-2
    seed: int = 0
    mirror: bool = False
    translate: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        check_device(self.device)
        for name in ("areas", "occlusions"):
            values = getattr(self, name)
            if any(not isinstance(v, int | float) or not 0 <= v < 1 for v in values):
                raise OptionError(f"{name}: expected occluded fractions in [0, 1), found {values!r}")
        for name in ("stds", "noises"):
            values = getattr(self, name)
            if any(not isinstance(v, int | float) or v < 0 for v in values):
                raise OptionError(f"{name}: expected noise levels >= 0 (grey levels), found {values!r}")
        if any(not isinstance(v, int | float) or not 0 < v <= 1 for v in self.probabilities):
            raise OptionError(f"probabilities: expected fractions of frames in (0, 1], found {self.probabilities!r}")
        if any(not isinstance(v, int) for v in self.shifts):
            raise OptionError(f"shifts: expected whole pixels, found {self.shifts!r}")
        if not self.areas or not self.stds or not self.probabilities:
            raise OptionError("areas, probabilities, stds: the robust fit needs at least one candidate of each")
        self.experiment_config()

    def experiment_config(self) -> ExperimentConfig:
        base = ExperimentConfig.preset(self.experiment)
        if self.size is not None:
            base.sizes = sorted(set(base.sizes) | {self.size})
        base.test, base.validation, base.seed, base.ridge = self.test, self.validation, self.seed, self.ridge
        # replace() checks the copies against the camera (translate needs the clean look) and their types
        return dataclasses.replace(base, mirror=self.mirror, translate=self.translate, device=self.device)

    @property
    def fitted_size(self) -> int:
        return self.size if self.size is not None else max(self.experiment_config().sizes)


__all__ = ["RobustnessConfig"]
