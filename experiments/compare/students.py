"""The comparison's students, one registration each in :data:`COMPARE_STUDENTS`.

The paper's ``linear`` observer (closed form); ``pooled-linear`` (a frozen preprocessing encoder,
``pooling x pooling`` area averaging, and the closed form on its features); ``cnn-linear`` (a small CNN encoder +
linear observer, end to end); ``virtual-sensor`` (the last frames → the state, the teacher's gain on it);
``cloned-cnn`` (the last frames → the torque, behaviour cloning); ``deep-koopman`` (CNN encoder to a latent with
stable linear dynamics and a linear decoder) with the teacher's gain on its decoded state, and
``deep-koopman-lqr`` (LQR designed in its learned latent model); the same two with bilinear latent dynamics
``z' = A z + B u + Σ_i u_i C_i z`` (``deep-koopman-bilinear``, ``-bilinear-lqr``: the LQR of its linearisation at
``z = 0, u = 0``, which is ``(A, B)``).

A recipe takes a :class:`StudentContext` (the data, the settings, the camera, the teacher's gain, the
validation score) and a learning rate, and returns a :class:`Trained`. Lightning and the neural models are
imported when a recipe runs, not with this module: the ``p2t`` command line reads the registry's names to
parse its settings, and starts faster without them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.envs.teachers import lqg_teacher
from p2t.experiments.balance.pipeline import FORCE_LIMIT
from p2t.experiments.students import StudentRegistry

from p2t_torch import LinearObserver, OutputFeedbackPolicy, SensorFilterObserver

if TYPE_CHECKING:
    import pytorch_lightning as pl
    from p2t.models import SmallCNN
    from p2t.models.baselines import DeepKoopman, LatentLQRPolicy
    from p2t.train.callbacks import BestEpochOnValidation
    from p2t.train.datamodule import DemonstrationsDataModule

COMPARE_STUDENTS = StudentRegistry("compare")
DEEP_KOOPMAN = {"deep-koopman": (False, False), "deep-koopman-lqr": (False, True),  # name: (bilinear, latent LQR)
                "deep-koopman-bilinear": (True, False), "deep-koopman-bilinear-lqr": (True, True)}
LQR_WEIGHTS = ((50.0, 100.0, 1.0, 1.0), 0.1)  # the teacher's Q and R, for the latent LQR's cost D^T Q D


@dataclass
class Trained:
    """A trained student: its closed-loop policy, training seconds and parameter count; with epoch checks, the
    kept epoch, its validation success and every check's ``{epoch: success}``."""

    policy: torch.nn.Module
    seconds: float
    parameters: int
    lr: float | None = None
    epoch: int | None = None
    validation: float | None = None
    validation_by_epoch: dict = field(default_factory=dict)


@dataclass
class StudentContext:
    """What a recipe builds a student from.

    Attributes:
        name: the student's registered name; size: demonstrations; data: the first ``size`` of them.
        config: the comparison's settings (:class:`~p2t.experiments.compare.config.CompareConfig`).
        env: the camera and plant; gain: the teacher's ``K (1, 4)``.
        score: ``policy -> validation success``, or ``None`` (no epoch checks).
        cache: shared across the recipes of one run (a deep Koopman model serves two controllers).
    """

    name: str
    size: int
    data: Demonstrations
    config: Any
    env: PixelCartPoleConfig
    gain: torch.Tensor
    score: Callable[[Any], float] | None = None
    cache: dict = field(default_factory=dict)

    @property
    def image_shape(self) -> tuple[int, int]:
        return tuple(self.env.observation_shape)

    def cnn(self, features: int | None = None) -> SmallCNN:
        """The deep baselines' CNN on the last ``config.frames`` frames."""
        from p2t.models import SmallCNN

        height, width = self.image_shape
        return SmallCNN(height=height, width=width, frames=self.config.frames,
                        features=self.config.features if features is None else features)

    def windows(self, window: int = 1, frames: int | None = None, stride: int = 1) -> DemonstrationsDataModule:
        from p2t.train.datamodule import DemonstrationsDataModule

        return DemonstrationsDataModule(demonstrations=self.data, validation=0, window=window,
                                        frames=self.config.frames if frames is None else frames, batch_size=128,
                                        seed=self.config.seed, stride=stride)

    def on_state(self, observer) -> OutputFeedbackPolicy:
        """The teacher's gain on the observer's estimate."""
        return OutputFeedbackPolicy(observer, self.gain.to(observer.parameter_like()), limit=FORCE_LIMIT)

    def check_for(self, model: torch.nn.Module, controllers: dict) -> BestEpochOnValidation | None:
        """The epoch check of ``model``'s ``controllers`` (``None`` without checks)."""
        from p2t.train.callbacks import BestEpochOnValidation

        if self.config.checkpoint_every > 0 and self.score is not None:
            return BestEpochOnValidation(model, controllers, self.score, self.config.checkpoint_every,
                                         self.config.epoch_ties)
        return None

    def fit(self, module: pl.LightningModule, data: DemonstrationsDataModule,
            check: BestEpochOnValidation | None = None) -> float:
        """Train for ``config.epochs``; the seconds of training, without the epoch checks' closed loops."""
        import pytorch_lightning as pl

        trainer = pl.Trainer(max_epochs=self.config.epochs, logger=False, enable_checkpointing=False,
                             enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                             limit_val_batches=0, callbacks=[check] if check is not None else [])
        started = time.perf_counter()
        trainer.fit(module, data)
        return time.perf_counter() - started - (check.seconds if check is not None else 0.0)

    def trained(self, model: torch.nn.Module, build, seconds: float, lr: float,
                check: BestEpochOnValidation | None) -> Trained:
        """The student from ``build(model)``, at its best checked epoch when there is a ``check``."""
        parameters = count_parameters(model)
        if check is None:
            return Trained(build(model), seconds, parameters, lr)
        epoch, validation = check.best_epoch(self.name)
        return Trained(build(check.best_model(self.name)), seconds, parameters, lr, epoch, validation,
                       {str(e): v for e, v in check.history[self.name]})


def count_parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def closed_form(context: StudentContext, observer, **options) -> Trained:
    """Fit ``observer`` in closed form (ridge on ``L``, and ``options``) on the context's data."""
    data = context.data
    states, inputs = torch.from_numpy(data.estimates), torch.from_numpy(data.commanded)
    started = time.perf_counter()
    observer.fit(states, inputs, torch.from_numpy(data.observation_codes()), ridge=context.config.ridge, **options)
    return Trained(OutputFeedbackPolicy(observer, context.gain, limit=FORCE_LIMIT), time.perf_counter() - started,
                   count_parameters(observer))


@COMPARE_STUDENTS.register("linear", closed_form=True)
def linear(context: StudentContext, lr: float) -> Trained:
    height, width = context.image_shape
    return closed_form(context, LinearObserver(state_dim=4, obs_dim=height * width, input_dim=1).double())


@COMPARE_STUDENTS.register("pooled-linear", closed_form=True)
def pooled_linear(context: StudentContext, lr: float) -> Trained:
    from p2t.models import EncodedObserver, PreprocessEncoder

    height, width = context.image_shape
    encoder = PreprocessEncoder(height=height, width=width, downsample=context.config.pooling)
    return closed_form(context, EncodedObserver(encoder, LinearObserver(state_dim=4, obs_dim=encoder.output_dim,
                                                                        input_dim=1)).double())


def sensor_filter_head(context: StudentContext, obs_dim: int) -> SensorFilterObserver:
    """A read-out of the encoders' ``(x, θ)`` feeding the teacher's own Kalman filter (its nominal model and
    process covariance; the measurement covariance from held-out residuals)."""
    kalman = lqg_teacher(dt=context.env.dt, substeps=context.env.substeps).filter
    return SensorFilterObserver(A=kalman.A, B=kalman.B, C=kalman.C, process_cov=kalman.W, obs_dim=obs_dim).double()


@COMPARE_STUDENTS.register("sensor-filter", closed_form=True)
def sensor_filter(context: StudentContext, lr: float) -> Trained:
    """Ridge from the frame to the encoders' ``(x, θ)``, through the teacher's Kalman filter and LQR."""
    height, width = context.image_shape
    readings = torch.from_numpy(context.data.encoder_readings())
    return closed_form(context, sensor_filter_head(context, height * width), measurements=readings)


@COMPARE_STUDENTS.register("cnn-linear")
def cnn_linear(context: StudentContext, lr: float) -> Trained:
    """The observer recursion on one frame's CNN features, trained end to end."""
    from p2t.models import EncodedObserver, SmallCNN
    from p2t.train.training import ObserverTraining

    height, width = context.image_shape
    observer = EncodedObserver(SmallCNN(height=height, width=width, features=context.config.features),
                               LinearObserver(state_dim=4, obs_dim=context.config.features, input_dim=1))
    check = context.check_for(observer, {context.name: context.on_state})
    seconds = context.fit(ObserverTraining(observer, ridge=context.config.ridge, lr=lr), context.windows(frames=1),
                          check)
    return context.trained(observer, context.on_state, seconds, lr, check)


@COMPARE_STUDENTS.register("virtual-sensor")
def virtual_sensor(context: StudentContext, lr: float) -> Trained:
    """The last frames straight to the state (no pixel gain ``L``, so no ridge)."""
    from p2t.models.baselines import VirtualSensor
    from p2t.train.training import ObserverTraining

    observer = VirtualSensor(context.cnn())
    check = context.check_for(observer, {context.name: context.on_state})
    seconds = context.fit(ObserverTraining(observer, ridge=0.0, lr=lr), context.windows(), check)
    return context.trained(observer, context.on_state, seconds, lr, check)


@COMPARE_STUDENTS.register("cloned-cnn")
def cloned_cnn(context: StudentContext, lr: float) -> Trained:
    from p2t.models.baselines import ClonedPolicy
    from p2t.train.baselines import CloningTraining

    policy = ClonedPolicy(context.cnn(), limit=FORCE_LIMIT)
    check = context.check_for(policy, {context.name: lambda model: model})
    seconds = context.fit(CloningTraining(policy, lr=lr), context.windows(window=1, frames=None), check)
    return context.trained(policy, lambda model: model, seconds, lr, check)


def koopman_controller(name: str, context: StudentContext):
    """``model -> policy`` for a deep Koopman student: the teacher's gain on the decoded state, or the latent LQR."""
    from p2t.models.baselines import DeepKoopmanObserver, LatentLQRPolicy

    if not DEEP_KOOPMAN[name][1]:
        return lambda model: context.on_state(DeepKoopmanObserver(model))

    def latent_lqr(model: DeepKoopman) -> LatentLQRPolicy:
        q, r = LQR_WEIGHTS
        return LatentLQRPolicy(model, model.latent_lqr_gain(torch.diag(torch.tensor(q)), torch.tensor([[r]])),
                               limit=FORCE_LIMIT)
    return latent_lqr


def deep_koopman(context: StudentContext, lr: float) -> Trained:
    """One trained deep Koopman model per ``(size, lr, bilinear)``, shared by its two controllers."""
    from p2t.models.baselines import DeepKoopman
    from p2t.train.baselines import DeepKoopmanTraining

    config, name = context.config, context.name
    bilinear, _ = DEEP_KOOPMAN[name]
    key = ("deep-koopman", context.size, lr, bilinear)
    if key not in context.cache:
        model = DeepKoopman(context.cnn(), bilinear=bilinear)
        stride = config.window if config.stride is None else config.stride
        check = context.check_for(model, {other: koopman_controller(other, context)
                                          for other, (shared, _) in DEEP_KOOPMAN.items()
                                          if shared == bilinear and (other in config.students or other == name)})
        data = context.windows(window=config.window, stride=stride)
        context.cache[key] = model, check, context.fit(DeepKoopmanTraining(model, lr=lr), data, check)
    model, check, seconds = context.cache[key]
    return context.trained(model, koopman_controller(name, context), seconds, lr, check)


for _name in DEEP_KOOPMAN:
    COMPARE_STUDENTS.register(_name)(deep_koopman)


__all__ = ["COMPARE_STUDENTS", "DEEP_KOOPMAN", "StudentContext", "Trained", "closed_form", "count_parameters"]
