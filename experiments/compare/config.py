"""The comparison's settings (:class:`CompareConfig`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.compare.students import COMPARE_STUDENTS
from p2t.experiments.settings import Settings

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int, check_nonnegative


@dataclass
class CompareConfig(Settings):
    """Settings of a comparison (defaults: the ``paper`` preset).

    Every learned (deep) row at a size trains for the same budget, ``steps`` optimizer steps of ``batch_size``
    windows (AdamW, ``weight_decay``, cosine decay), on the demonstrations less the ``held_out`` fraction; every
    ``check_every`` steps its teacher-forced state error on the held-out trajectories is recorded (the training
    curve) and the weights of the lowest are kept (early stopping); the learning rate with the lowest held-out
    error among ``lrs`` is chosen at the first seed and reused at the others. Closed-form rows fit every
    demonstration (their held-out error is that of a fit without the held-out trajectories).

    Attributes:
        experiment: the sweep preset whose camera, demonstrations and starts are used (``paper``, ``main``, ``tiny``).
        sizes: numbers of demonstrations; students: which of the registered students
            (:data:`~p2t.experiments.compare.students.COMPARE_STUDENTS`; default: every one).
        seeds: each learned row is trained once per seed (its spread is reported); closed forms need one.
        steps, batch_size, lrs, weight_decay, check_every, held_out: the training protocol above.
        pooling: the ``pooled-linear`` encoder's area-averaging factor (it must divide the frame's height and width).
        frames: stacked frames for the CNN policy, virtual sensor and deep Koopman encoders; features: the small
            CNN's output size (a deep Koopman latent); keypoints, downsample: the keypoint CNN's (its input's
            area-averaging factor); window: steps per window of the deep Koopman losses; stride: steps between
            those windows' starts (``None``: ``window``).
        mirror: train the learned rows on the held-in demonstrations and their mirror images too (the cart-pole's
            reflection symmetry, label-consistent), twice the frames.
        test: closed-loop test starts (the sweep's); ridge: the closed forms' on ``L``; head_ridge: the ridge of
            the heads solved per batch and refitted after training.
        robustness: success under :data:`~p2t.experiments.compare.run.DISTURBANCES` at the largest size (first
            seed).
        excitation: the teacher's dither (N) while it demonstrates (the experiment's ``excitation``: an input
            matrix becomes identifiable; 0, the default, is the paper's undithered teacher).
        accelerator, devices: where Lightning trains the learned rows (``auto``: a GPU where there is one).
        workers: processes of one thread each that train side by side and run the closed loops (``None``: the
            experiment's ``workers``); a GPU run trains in one process.
    """

    PRESETS: ClassVar[str] = "compare"

    env: dict = field(default_factory=dict)  # unused: the camera is the experiment preset's
    experiment: str = "paper"
    sizes: list[int] = field(default_factory=lambda: [10, 20, 40, 80, 150])
    students: list[str] = field(default_factory=COMPARE_STUDENTS.names)
    seeds: list[int] = field(default_factory=lambda: [0])
    steps: int = 600
    batch_size: int = 64
    lrs: list[float] = field(default_factory=lambda: [3e-4, 1e-3, 3e-3, 1e-2, 3e-2])
    weight_decay: float = 1e-4
    check_every: int = 100
    held_out: float = 0.2
    pooling: int = 5
    frames: int = 2
    features: int = 32
    keypoints: int = 16
    downsample: int = 2
    window: int = 4
    stride: int | None = None
    mirror: bool = False
    test: int = 100
    ridge: float = 1e-2
    head_ridge: float = 1e-4
    robustness: bool = True
    excitation: float = 0.0
    accelerator: str = "auto"
    devices: int | str = 1
    workers: int | None = None

    def __post_init__(self) -> None:
        COMPARE_STUDENTS.check(self.students)
        if not self.sizes or any(not isinstance(s, int) or s < 2 for s in self.sizes):
            raise OptionError(f"sizes: expected whole numbers >= 2 of demonstrations (some are held out), "
                              f"found {self.sizes!r}")
        if not self.lrs or any(not isinstance(lr, int | float) or lr <= 0 for lr in self.lrs):
            raise OptionError(f"lrs: expected positive learning rates, found {self.lrs!r}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or any(
                isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.seeds):
            raise OptionError(f"seeds: expected distinct whole numbers >= 0, found {self.seeds!r}")
        for name, low in (("steps", 1), ("batch_size", 2), ("check_every", 1), ("pooling", 1), ("frames", 1),
                          ("features", 4), ("keypoints", 1), ("downsample", 1), ("window", 1), ("test", 1)):
            check_int(getattr(self, name), name, low=low)
        if self.stride is not None:
            check_int(self.stride, "stride", low=1)
        if self.workers is not None:
            check_int(self.workers, "workers", low=1)
        if not isinstance(self.accelerator, str) or not self.accelerator:
            raise OptionError(f"accelerator: expected a Lightning accelerator name (auto, cpu, gpu, ...), "
                              f"found {self.accelerator!r}")
        if not (self.devices == "auto" or (isinstance(self.devices, int) and not isinstance(self.devices, bool)
                                           and self.devices >= 1)):
            raise OptionError(f"devices: expected a whole number >= 1 or 'auto', found {self.devices!r}")
        check_nonnegative(self.weight_decay, "weight_decay")
        check_nonnegative(self.excitation, "excitation")
        if not isinstance(self.held_out, int | float) or not 0 < self.held_out < 1:
            raise OptionError(f"held_out: expected a fraction in (0, 1), found {self.held_out!r}")
        height, width = self.experiment_config().env_config().observation_shape
        if height % self.pooling or width % self.pooling:
            raise OptionError(f"pooling: {self.pooling} must divide the {self.experiment!r} camera's "
                              f"{height}x{width} frames")

    @property
    def seed(self) -> int:
        """The first seed: the demonstrations' and the starts' (the experiment's), and the rate search's."""
        return self.seeds[0]

    def experiment_config(self) -> ExperimentConfig:
        """The sweep's settings (camera, data, starts) with this comparison's sizes and test count."""
        base = ExperimentConfig.preset(self.experiment)
        base.sizes = sorted(set(base.sizes) | set(self.sizes))
        base.test = self.test
        base.excitation = self.excitation
        base.__post_init__()
        return base


__all__ = ["CompareConfig"]
