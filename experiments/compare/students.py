"""The comparison's students, one registration each in :data:`COMPARE_STUDENTS`.

Closed forms (no learning rate): the paper's ``linear`` observer; ``pooled-linear`` (a frozen ``pooling x
pooling`` area-averaging encoder and the closed form on its features); ``sensor-filter`` (ridge from the frame
to what the teacher's encoders read, ``(x, θ)``, fed to the teacher's own Kalman filter and LQR: the teacher
with its encoders replaced by a camera, :class:`~p2t_torch.SensorFilterObserver`).

Learned (AdamW, a budget of optimizer steps, held-out early stopping): ``keypoints-sensor-filter`` (a
spatial-softmax CNN trained *through* the sensor-filter's closed-form read-out, which is refitted after
training: the neural virtual sensor feeding the teacher's filter); ``keypoints-linear`` (the same encoder
trained through the paper observer's closed-form head); ``cnn-linear`` (a small CNN and the linear observer,
end to end); ``cloned-cnn`` (the last frames → the torque, behaviour cloning); ``deep-koopman`` (a CNN
encoder to a latent that holds the state, free linear latent dynamics, multi-step prediction and linearity
losses; in closed loop a Kalman filter in the latent model with the teacher's gain on its state) and
``deep-koopman-lqr`` (the same filter, LQR designed in the learned latent model).

A recipe takes a :class:`StudentContext` (the data, the settings, the camera, the teacher's gain) and a
learning rate, and returns a :class:`Trained`. Lightning and the neural models are imported when a recipe runs,
not with this module: the ``p2t`` command line reads the registry's names to parse its settings.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.envs.teachers import lqg_teacher
from p2t.experiments.balance.pipeline import FORCE_LIMIT, teacher_gain
from p2t.experiments.students import StudentRegistry

from p2t_torch import LinearObserver, OutputFeedbackPolicy, SensorFilterObserver
from p2t_torch.diagnostics import one_step_errors
from p2t_torch.errors import OptionError
from p2t_torch.pixels import stack_frames

if TYPE_CHECKING:
    import pytorch_lightning as pl
    from p2t.models import SmallCNN
    from p2t.train.callbacks import BestStepOnHeldOut, HeldOutOutcome

COMPARE_STUDENTS = StudentRegistry("compare")
DEEP_KOOPMAN = {"deep-koopman": False, "deep-koopman-lqr": True}  # name: the latent LQR (else the teacher's gain)
LQR_WEIGHTS = ((50.0, 100.0, 1.0, 1.0), 0.1)  # the teacher's Q and R, for the latent LQR's cost D^T Q D


@dataclass
class Trained:
    """A trained student: its closed-loop policy, training seconds and parameter count; its held-out
    teacher-forced state RMSE per state (``None`` for a policy without a state) or command RMSE; for a learned
    row the kept step, its held-out error and the training curve ``[[step, error], ...]``."""

    policy: torch.nn.Module
    seconds: float
    parameters: int
    lr: float | None = None
    state_rmse: list[float] | None = None
    command_rmse: float | None = None
    step: int | None = None
    error: float | None = None
    curve: list = field(default_factory=list)
    facts: dict = field(default_factory=dict)


@dataclass
class StudentContext:
    """What a recipe builds a student from.

    Attributes:
        name: the student's registered name; size: demonstrations; seed: the training seed.
        data: the first ``size`` demonstrations; train, held: their held-in and held-out parts (``train``
            with its mirror images when ``config.mirror``).
        config: the comparison's settings (:class:`~p2t.experiments.compare.config.CompareConfig`).
        env: the camera and plant; gain: the teacher's ``K (1, 4)``.
        cache: shared across the recipes of one run (a deep Koopman model serves two controllers).
    """

    name: str
    size: int
    seed: int
    data: Demonstrations
    train: Demonstrations
    held: Demonstrations
    config: Any
    env: PixelCartPoleConfig
    gain: torch.Tensor
    cache: dict = field(default_factory=dict)

    @property
    def image_shape(self) -> tuple[int, int]:
        return tuple(self.env.observation_shape)

    def cnn(self, features: int | None = None, frames: int | None = None) -> SmallCNN:
        """The deep baselines' small CNN on the last ``frames`` (default ``config.frames``) frames."""
        from p2t.models import SmallCNN

        height, width = self.image_shape
        return SmallCNN(height=height, width=width, frames=self.config.frames if frames is None else frames,
                        features=self.config.features if features is None else features)

    def keypoint_cnn(self, frames: int = 1, features: int | None = None):
        """The spatial-softmax CNN on ``frames`` frames (its keypoints, or ``features`` linear maps of them)."""
        from p2t.models import KeypointCNN

        height, width = self.image_shape
        return KeypointCNN(height=height, width=width, frames=frames, keypoints=self.config.keypoints,
                           downsample=self.config.downsample, features=features)

    def windows(self, window: int = 1, frames: int = 1, stride: int = 1, measurements: bool = False):
        """The held-in demonstrations in batches of windows (a ``DemonstrationsDataModule``)."""
        from p2t.train.datamodule import DemonstrationsDataModule

        return DemonstrationsDataModule(demonstrations=self.train, validation=0, window=window, frames=frames,
                                        batch_size=self.config.batch_size, seed=self.seed, stride=stride,
                                        measurements=measurements)

    def on_state(self, observer) -> OutputFeedbackPolicy:
        """The teacher's gain on the observer's estimate."""
        return OutputFeedbackPolicy(observer, self.gain.to(observer.parameter_like()), limit=FORCE_LIMIT)

    def check(self, model: torch.nn.Module, error: Callable[[torch.nn.Module], dict]) -> BestStepOnHeldOut:
        from p2t.train.callbacks import BestStepOnHeldOut

        return BestStepOnHeldOut(model, error, self.config.check_every)

    def fit(self, module: pl.LightningModule, data, check: BestStepOnHeldOut) -> tuple[HeldOutOutcome, float]:
        """Train for ``config.steps`` optimizer steps on ``config.accelerator``/``config.devices``; the check's
        outcome and the seconds of training, without the held-out checks."""
        import pytorch_lightning as pl

        trainer = pl.Trainer(max_steps=self.config.steps, max_epochs=-1, logger=False, enable_checkpointing=False,
                             enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                             limit_val_batches=0, callbacks=[check], accelerator=self.config.accelerator,
                             devices=self.config.devices)
        started = time.perf_counter()
        trainer.fit(module, data)
        seconds = time.perf_counter() - started - check.seconds
        outcome = check.outcome()
        outcome.model.cpu()
        return outcome, seconds

    def trained(self, model: torch.nn.Module, build, seconds: float, lr: float, outcome: HeldOutOutcome) -> Trained:
        """The student ``build(best model)`` at the outcome's best step, with its curve and error."""
        return Trained(build(copy.deepcopy(outcome.model)), seconds, count_parameters(model), lr,
                       outcome.details.get("rmse"), outcome.details.get("command_rmse"), outcome.step, outcome.error,
                       [[step, float(details["error"])] for step, details in outcome.history])


def held_out_split(size: int, fraction: float) -> tuple[list[int], list[int]]:
    """``(held-in, held-out)`` indices of ``size`` demonstrations: ``max(1, round(fraction size))`` held out, drawn
    by a permutation seeded by ``size`` alone, so every student and seed at a size sees the same split."""
    held = max(1, round(fraction * size))
    if held >= size:
        raise OptionError(f"held_out: holding out {held} of {size} demonstrations leaves none to learn from")
    order = np.random.default_rng(1000 + size).permutation(size)
    return sorted(order[held:].tolist()), sorted(order[:held].tolist())


def train_student(name: str, demos, size: int, config: Any, env, lr: float, seed: int | None = None,
                  cache: dict | None = None) -> Trained:
    """Train student ``name`` (:data:`~p2t.experiments.compare.students.COMPARE_STUDENTS`) on the first ``size``
    demonstrations at learning rate ``lr`` and ``seed`` (default: the first of ``config.seeds``).

    ``cache`` is shared by the recipes of one run (each deep Koopman model's two controllers share a model)."""
    student = COMPARE_STUDENTS[name]
    seed = config.seed if seed is None else seed
    torch.manual_seed(seed)
    data = demos.select(range(size))
    inside, outside = held_out_split(size, config.held_out)
    train = data.select(np.asarray(inside))
    if config.mirror:
        train = Demonstrations.concatenate([train, train.mirrored()])
    context = StudentContext(name=name, size=size, seed=seed, data=data, train=train,
                             held=data.select(np.asarray(outside)), config=config, env=env, gain=teacher_gain(env),
                             cache={} if cache is None else cache)
    return student.recipe(context, lr)


def count_parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def arrays(data: Demonstrations) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(estimates, commands, frames as uint8 codes)`` of ``data`` as tensors."""
    return (torch.from_numpy(data.estimates), torch.from_numpy(data.commanded),
            torch.from_numpy(data.observation_codes()))


def state_errors(observer, data: Demonstrations) -> list[float]:
    """Teacher-forced one-step RMSE per state on ``data`` (:func:`p2t_torch.diagnostics.one_step_errors`)."""
    states, inputs, images = arrays(data)
    return one_step_errors(observer, states, inputs, images).tolist()


def closed_form(context: StudentContext, make, options: Callable[[Demonstrations], dict] = lambda data: {}) -> Trained:
    """``make()`` fitted in closed form (ridge on ``L``, and ``options(data)``) on every demonstration; its
    held-out error from a fit on the held-in part only."""
    probe = make()
    states, inputs, images = arrays(context.train)
    probe.fit(states, inputs, images, ridge=context.config.ridge, **options(context.train))
    rmse = state_errors(probe, context.held)
    observer = make()
    states, inputs, images = arrays(context.data)
    started = time.perf_counter()
    observer.fit(states, inputs, images, ridge=context.config.ridge, **options(context.data))
    return Trained(OutputFeedbackPolicy(observer, context.gain, limit=FORCE_LIMIT), time.perf_counter() - started,
                   count_parameters(observer), state_rmse=rmse, error=float(np.square(rmse).sum()))


def readings(data: Demonstrations) -> dict:
    return {"measurements": torch.from_numpy(data.encoder_readings())}


def sensor_filter_head(context: StudentContext, obs_dim: int) -> SensorFilterObserver:
    """A read-out of the encoders' ``(x, θ)`` feeding the teacher's own Kalman filter (its nominal model and
    process covariance; the measurement covariance from held-out residuals)."""
    kalman = lqg_teacher(dt=context.env.dt, substeps=context.env.substeps).filter
    return SensorFilterObserver(A=kalman.A, B=kalman.B, C=kalman.C, process_cov=kalman.W, obs_dim=obs_dim).double()


@COMPARE_STUDENTS.register("linear", closed_form=True)
def linear(context: StudentContext, lr: float) -> Trained:
    height, width = context.image_shape
    return closed_form(context, lambda: LinearObserver(state_dim=4, obs_dim=height * width, input_dim=1).double())


@COMPARE_STUDENTS.register("pooled-linear", closed_form=True)
def pooled_linear(context: StudentContext, lr: float) -> Trained:
    from p2t.models import EncodedObserver, PreprocessEncoder

    height, width = context.image_shape

    def make():
        encoder = PreprocessEncoder(height=height, width=width, downsample=context.config.pooling)
        return EncodedObserver(encoder, LinearObserver(state_dim=4, obs_dim=encoder.output_dim, input_dim=1)).double()

    return closed_form(context, make)


@COMPARE_STUDENTS.register("sensor-filter", closed_form=True)
def sensor_filter(context: StudentContext, lr: float) -> Trained:
    """Ridge from the frame to the encoders' ``(x, θ)``, through the teacher's Kalman filter and LQR."""
    height, width = context.image_shape
    return closed_form(context, lambda: sensor_filter_head(context, height * width), readings)


def through_closed_form_head(context: StudentContext, lr: float, head, measurements: bool) -> Trained:
    """The keypoint CNN trained through ``head``'s closed-form solve on each batch; the head refitted on the
    held-in part at every check (held-out error) and on every demonstration at the end."""
    from p2t.models import EncodedObserver
    from p2t.train.closed_form_head import ClosedFormHeadTraining

    encoder = context.keypoint_cnn()
    observer = EncodedObserver(encoder, head(encoder.output_dim).float())
    config = context.config
    options = readings if measurements else (lambda data: {})

    def refit(model, data: Demonstrations):
        states, inputs, images = arrays(data)
        model.fit(states, inputs, images, ridge=config.head_ridge, **options(data))
        return model

    def error(model) -> dict:
        rmse = state_errors(refit(model, context.train), context.held)
        return {"error": float(np.square(rmse).sum()), "rmse": rmse}

    module = ClosedFormHeadTraining(observer, ridge=config.head_ridge, lr=lr, weight_decay=config.weight_decay,
                                    max_steps=config.steps)
    def final(model):  # the head refitted in float64 on every demonstration's features (encoded as trained)
        states, inputs, images = arrays(context.data)
        features = model.features(images).double()
        model = model.double()
        model.observer.fit(states, inputs, features, ridge=config.head_ridge, **options(context.data))
        model.record_fit_report(model.observer.fit_report)
        return context.on_state(model)

    outcome, seconds = context.fit(module, context.windows(measurements=measurements), context.check(observer, error))
    return context.trained(observer, final, seconds, lr, outcome)


@COMPARE_STUDENTS.register("keypoints-sensor-filter")
def keypoints_sensor_filter(context: StudentContext, lr: float) -> Trained:
    return through_closed_form_head(context, lr, lambda features: sensor_filter_head(context, features), True)


@COMPARE_STUDENTS.register("keypoints-linear")
def keypoints_linear(context: StudentContext, lr: float) -> Trained:
    return through_closed_form_head(context, lr, lambda features: LinearObserver(state_dim=4, obs_dim=features,
                                                                                 input_dim=1), False)


@COMPARE_STUDENTS.register("cnn-linear")
def cnn_linear(context: StudentContext, lr: float) -> Trained:
    """The observer recursion on one frame's CNN features, trained end to end."""
    from p2t.models import EncodedObserver
    from p2t.train.training import ObserverTraining

    config = context.config
    observer = EncodedObserver(context.cnn(frames=1), LinearObserver(state_dim=4, obs_dim=config.features,
                                                                      input_dim=1))

    def error(model) -> dict:
        rmse = state_errors(model, context.held)
        return {"error": float(np.square(rmse).sum()), "rmse": rmse}

    module = ObserverTraining(observer, ridge=config.ridge, optimizer="adamw", lr=lr, weight_decay=config.weight_decay,
                              max_steps=config.steps)
    outcome, seconds = context.fit(module, context.windows(), context.check(observer, error))
    return context.trained(observer, context.on_state, seconds, lr, outcome)


@COMPARE_STUDENTS.register("cloned-cnn")
def cloned_cnn(context: StudentContext, lr: float) -> Trained:
    from p2t.models.baselines import ClonedPolicy
    from p2t.train.baselines import CloningTraining

    config = context.config
    policy = ClonedPolicy(context.cnn(), limit=FORCE_LIMIT)
    held_stacks = stack_frames(torch.from_numpy(context.held.observation_codes()), config.frames)[:, :-1]
    held_commands = torch.from_numpy(context.held.commanded)

    def error(model) -> dict:
        stacks = held_stacks.reshape(-1, held_stacks.shape[-1]).float() / 255.0
        predicted = torch.cat([model.command(chunk) for chunk in stacks.split(1024)])
        rms = float((predicted.double() - held_commands.reshape(-1, 1)).square().mean().sqrt())
        return {"error": rms * rms, "command_rmse": rms}

    module = CloningTraining(policy, lr=lr, weight_decay=config.weight_decay, max_steps=config.steps)
    outcome, seconds = context.fit(module, context.windows(frames=config.frames), context.check(policy, error))
    return context.trained(policy, lambda model: model, seconds, lr, outcome)


def koopman_controller(name: str, context: StudentContext):
    """``model -> policy``: a Kalman filter in the learned latent model (gain from the held-in demonstrations'
    one-step residuals) with the teacher's gain on the decoded state, or the latent model's LQR."""
    from p2t.models.baselines import LatentFilterPolicy, latent_filter_gain

    stacks = stack_frames(torch.from_numpy(context.train.observation_codes()), context.config.frames)
    inputs = torch.from_numpy(context.train.commanded)

    def build(model):
        filter_gain = latent_filter_gain(model, stacks, inputs, batch_size=256)  # the latents as trained (float32)
        model = model.double()
        if DEEP_KOOPMAN[name]:
            q, r = LQR_WEIGHTS
            gain = model.latent_lqr_gain(torch.diag(torch.tensor(q)), torch.tensor([[r]]))
        else:
            gain = context.gain.to(torch.float64) @ model.decoder.weight.detach()
        return LatentFilterPolicy(model, gain, filter_gain, limit=FORCE_LIMIT)

    return build


def deep_koopman(context: StudentContext, lr: float) -> Trained:
    """One deep Koopman model per (size, seed, rate), shared by its two controllers (trained once)."""
    from p2t.models.baselines import DeepKoopman
    from p2t.train.baselines import DeepKoopmanTraining

    config = context.config
    key = ("deep-koopman", context.size, context.seed, lr)
    held_stacks = stack_frames(torch.from_numpy(context.held.observation_codes()), config.frames)
    held_states = torch.from_numpy(context.held.estimates)
    if key not in context.cache:
        model = DeepKoopman(context.cnn())

        def error(model) -> dict:  # the decoded encoding against the teacher's estimate, per state
            codes = held_stacks.reshape(-1, held_stacks.shape[-1])  # uint8, made intensities a chunk at a time
            decoded = torch.cat([model.decoder(model.encode(chunk.float() / 255.0)) for chunk in codes.split(256)])
            rmse = (decoded.double() - held_states.reshape(-1, 4)).square().mean(0).sqrt().tolist()
            return {"error": float(np.square(rmse).sum()), "rmse": rmse}

        stride = config.window if config.stride is None else config.stride
        module = DeepKoopmanTraining(model, lr=lr, weight_decay=config.weight_decay, max_steps=config.steps)
        data = context.windows(window=config.window, frames=config.frames, stride=stride)
        context.cache[key] = context.fit(module, data, context.check(model, error))
    outcome, seconds = context.cache[key]
    trained = context.trained(outcome.model, koopman_controller(context.name, context), seconds, lr, outcome)
    moduli = torch.linalg.eigvals(outcome.model.A.detach().double()).abs().sort(descending=True).values
    trained.facts["latent_eigenvalue_moduli"] = moduli[:6].tolist()  # against the plant's upright mode
    return trained


for _name in DEEP_KOOPMAN:
    COMPARE_STUDENTS.register(_name)(deep_koopman)


__all__ = ["COMPARE_STUDENTS", "DEEP_KOOPMAN", "StudentContext", "Trained", "closed_form", "count_parameters",
           "held_out_split", "train_student"]
