"""The comparison's settings (:class:`CompareConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal, get_args

from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.compare.students import COMPARE_STUDENTS
from p2t.experiments.settings import Settings

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int

EpochTies = Literal["later", "earlier"]  # p2t.train.callbacks.EPOCH_TIES, without importing Lightning


@dataclass
class CompareConfig(Settings):
    """Settings of a comparison (defaults: the ``paper`` preset).

    Attributes:
        experiment: the sweep preset whose camera, demonstrations and starts are used (``paper``, ``main``, ``tiny``).
        sizes: numbers of demonstrations; students: which of the registered students
            (:data:`~p2t.experiments.compare.students.COMPARE_STUDENTS`; default: every one).
        epochs: gradient epochs of every learned student; lrs: the learning rates tried (chosen on validation).
        pooling: the ``pooled-linear`` encoder's area-averaging factor (it must divide the frame's height and width).
        frames: stacked frames for the CNN baselines; features: the CNN's output size; window: steps per window
            of the deep Koopman losses; stride: steps between those windows' starts (``None``: ``window``, so
            consecutive windows share one state and each frame is encoded about once an epoch; 1: every window).
        test, validation: closed-loop starts (the sweep's); ridge: on the linear observer's ``L``.
        robustness: success under :data:`DISTURBANCES` at the largest size.
        checkpoint_every: 0 keeps each learned student's last epoch; ``k > 0`` closes its loop on the validation
            starts every ``k`` epochs (and after the last) and keeps its best epoch's weights
            (:class:`~p2t.train.callbacks.BestEpochOnValidation`); that check's success is also what chooses the rate.
        epoch_ties: which of two equally scored checks is kept, ``"later"`` (the longer-trained model) or
            ``"earlier"`` (what the committed ``search`` run used).
    """

    PRESETS: ClassVar[str] = "compare"

    env: dict = field(default_factory=dict)  # unused: the camera is the experiment preset's
    experiment: str = "paper"
    sizes: list[int] = field(default_factory=lambda: [10, 20, 40, 80, 150])
    students: list[str] = field(default_factory=COMPARE_STUDENTS.names)
    epochs: int = 15
    lrs: list[float] = field(default_factory=lambda: [1e-3, 3e-3])
    pooling: int = 5
    frames: int = 2
    features: int = 32
    window: int = 8
    stride: int | None = None
    test: int = 100
    validation: int = 20
    ridge: float = 1e-2
    robustness: bool = True
    checkpoint_every: int = 5
    epoch_ties: EpochTies = "later"
    seed: int = 0

    def __post_init__(self) -> None:
        COMPARE_STUDENTS.check(self.students)
        if not self.sizes or any(not isinstance(s, int) or s < 1 for s in self.sizes):
            raise OptionError(f"sizes: expected positive whole numbers of demonstrations, found {self.sizes!r}")
        if not self.lrs or any(not isinstance(lr, int | float) or lr <= 0 for lr in self.lrs):
            raise OptionError(f"lrs: expected positive learning rates, found {self.lrs!r}")
        for name, low in (("epochs", 1), ("pooling", 1), ("frames", 1), ("features", 1), ("window", 1), ("test", 1),
                          ("validation", 1)):
            check_int(getattr(self, name), name, low=low)
        if self.stride is not None:
            check_int(self.stride, "stride", low=1)
        check_int(self.checkpoint_every, "checkpoint_every", low=0)
        if self.epoch_ties not in get_args(EpochTies):
            raise OptionError(f"epoch_ties: expected one of {list(get_args(EpochTies))}, found {self.epoch_ties!r}")
        height, width = self.experiment_config().env_config().observation_shape
        if height % self.pooling or width % self.pooling:
            raise OptionError(f"pooling: {self.pooling} must divide the {self.experiment!r} camera's "
                              f"{height}x{width} frames")

    def experiment_config(self) -> ExperimentConfig:
        """The sweep's settings (camera, data, starts) with this comparison's sizes and counts."""
        base = ExperimentConfig.preset(self.experiment)
        base.sizes = sorted(set(base.sizes) | set(self.sizes))
        base.test, base.validation, base.seed = self.test, self.validation, self.seed
        return base


__all__ = ["CompareConfig"]
