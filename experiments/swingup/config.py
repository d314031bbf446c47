"""The swing-up's settings (:class:`SwingUpConfig`), its students and its seeds."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from p2t.envs.image_ops import GaussianBlur
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.settings import Settings, check_device
from p2t.experiments.students import StudentRegistry

from p2t_torch import KoopmanObserver, LinearObserver
from p2t_torch.errors import OptionError
from p2t_torch.lifting import authors_lifting, paper_lifting
from p2t_torch.observers import Observer
from p2t_torch.validation import check_int, check_number

# Our angle is 0 upright and π hanging, and the swing runs from π over 4.66 rad down to 0; the authors'
# θ ∈ [0, 2π] measures from hanging. The lifting's domain is theirs moved onto our swing: θ in
# [-π/2, 3π/2] (period 2π) and the cart in [-2, 2] m (the rail ends at ±1.8 m; [-1, 1] would alias
# x = 1.1 with x = -0.9 in the Fourier features).
SWING_UP_RANGES = [(-2.0, 2.0), (-math.pi / 2, 3 * math.pi / 2), (-10.0, 10.0), (-20.0, 20.0)]

WITH_BALANCE = "+balance"  # a student also fitted on the balance demonstrations (see SwingUpConfig)
WITH_DAGGER = "+dagger"  # a student refitted on its own rollouts labelled by the teacher (see dagger.py)
WITH_RELABEL = "+relabel"  # a student also fitted on perturbed estimates relabelled by the teacher's filter
SUFFIXES = (WITH_BALANCE, WITH_DAGGER, WITH_RELABEL)
# The design choices (TVLQR's final weight, 3 s of hold in the demonstrations, the ridge) were measured on
# rollouts seeded from 13; the test rollouts are seeded from 17 and were not used to choose anything.
TRAIN_SEED, DESIGN_SEED, TEST_SEED, BALANCE_SEED, RELABEL_SEED = 11, 13, 17, 19, 23


SWINGUP_STUDENTS = StudentRegistry("swingup")  # name -> recipe(obs_dim) -> (observer, its fit options)


@SWINGUP_STUDENTS.register("koopman-authors")
def koopman_authors(obs_dim: int, config) -> tuple[Observer, dict]:
    """The bilinear Koopman observer on the authors' 48-dim lifting."""
    return (KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1),
            {"ridge_dynamics": config.ridge_dynamics})


@SWINGUP_STUDENTS.register("koopman-lifted")
def koopman_lifted(obs_dim: int, config) -> tuple[Observer, dict]:
    """The bilinear Koopman observer on the authors' 48-dim lifting, propagated in the lifted space (it carries
    ``z`` and never re-lifts; every row of ``A, B, C, L, d`` runs)."""
    return (KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1,
                            propagate="lifted"), {"ridge_dynamics": config.ridge_dynamics})


@SWINGUP_STUDENTS.register("koopman-paper")
def koopman_paper(obs_dim: int, config) -> tuple[Observer, dict]:
    """The bilinear Koopman observer on the paper's 56-dim lifting."""
    return (KoopmanObserver(lifting=paper_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1),
            {"ridge_dynamics": config.ridge_dynamics})


@SWINGUP_STUDENTS.register("koopman-linear-input")
def koopman_linear_input(obs_dim: int, config) -> tuple[Observer, dict]:
    """The Koopman observer without the ``u C_i z`` terms."""
    return (KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1, bilinear=False),
            {"ridge_dynamics": config.ridge_dynamics})


@SWINGUP_STUDENTS.register("linear")
def linear(obs_dim: int, config) -> tuple[Observer, dict]:
    """The linear observer: what the lifting buys."""
    return LinearObserver(state_dim=4, obs_dim=obs_dim, input_dim=1), {}


# A "+balance" or "+dagger" student is a registered one fitted on other data; a deep one is trained, not fitted
# (p2t.experiments.swingup.deep). The deep and the lifted-space students are asked for by name (the default
# students are the main job's).
DEEP_STUDENTS = ("keypoints-koopman",)
STUDENTS = (*SWINGUP_STUDENTS.names(), *("koopman-authors" + suffix for suffix in SUFFIXES),
            "koopman-lifted" + WITH_RELABEL, *DEEP_STUDENTS)
BY_NAME_ONLY = ("koopman-lifted", "koopman-lifted" + WITH_RELABEL, *DEEP_STUDENTS)


def student_recipe(name: str):
    """The registry entry of student ``name`` (a ``+balance`` or ``+dagger`` name: its registered observer)."""
    if name in STUDENTS:
        for suffix in SUFFIXES:
            name = name.removesuffix(suffix)
    return SWINGUP_STUDENTS[name]


def make_observer(name: str, obs_dim: int, config=None) -> Observer:
    """A fresh student observer of ``name`` (:data:`SWINGUP_STUDENTS`)."""
    return student_recipe(name).recipe(obs_dim, config or SwingUpConfig())[0]


def observer_and_fit_options(name: str, obs_dim: int, config) -> tuple[Observer, dict]:
    """A fresh student observer of ``name`` and the fit options it takes from ``config`` beside the ridge."""
    return student_recipe(name).recipe(obs_dim, config)


@dataclass
class SwingUpConfig(Settings):
    """Every choice of a swing-up run (defaults: the ``paper`` preset).

    Attributes:
        env: the pixel cart-pole at 30 Hz (dm-control's swing-up model, the stabilisation camera and blur).
        seconds: the reference's length (3.0 s: the shortest the dm-control pole swings up in within the
            force bound); planning_limit: its force bound (N); plan_iterations: iLQR's limit; terminal: the
            TVLQR's final weight (see :func:`~p2t.envs.swing_up.swing_up_reference`).
        demo_hold: samples recorded after the reference in each demonstration (near upright);
            hold_excitation: the teacher's white command noise (N) in that hold; swing_excitation: the same along
            the reference (see :class:`~p2t.envs.teachers.SwingUpTeacher`).
        test_hold: test steps after the reference (150: 5 s held upright).
        sizes: demonstrations of the success-against-data sweep (the main student only);
            size: demonstrations of every student's row (the paper's 20).
        students: which of :data:`STUDENTS` to fit and score (default: all but :data:`BY_NAME_ONLY`, the deep
            and the lifted-space ones).
        balance_demos, balance_scale: for the ``"+balance"`` students, this many demonstrations of the
            stabilisation teacher (LQG at the swing-up rate) from the balance box ×``balance_scale``, added
            to the swing-up ones: swing-ups alone show the camera little of the pole near upright, and
            the students that fail reach upright and lose the pole there. Demonstrations in which that
            teacher leaves 30° of upright are dropped (the report says how many).
        dagger_rounds, dagger_rollouts, dagger_region: for the ``"+dagger"`` students, rounds of this many
            student rollouts from the training distribution of starts, each labelled by the teacher's EKF
            and added before the refit; a rollout's rows end where the pole first leaves ``dagger_region``
            (rad) of upright after the reference (see :mod:`p2t.experiments.swingup.dagger`).
        relabel_draws, relabel_noise: for the ``"+relabel"`` students, copies of every demonstrated transition
            from a perturbed estimate, relabelled by the teacher's filter, and the perturbation's standard
            deviation in units of :data:`~p2t.experiments.swingup.relabel.NOISE_UNIT` (see
            :mod:`p2t.experiments.swingup.relabel`); relabel_ridge_dynamics: that student's ridge on ``A, B, C``
            (its copies leave the free dynamics no exact cancellation to exploit, and the ridge keeps its gains
            at their scale: ``||A||`` 13 instead of 10^7). Chosen on 40 design rollouts: 3 draws at 3 units
            held 38/40, 1 draw 34-35/40 at 1, 3 or 10 units, the plain student 29/40.
        translate: fit every student also on its demonstrations moved along the rail by each whole number of
            pixels up to ``translate`` either way (frames shifted, ``x`` moved by the camera's metres per pixel:
            the plant does not depend on ``x``; ``2 translate + 1`` times the samples, read as maps on sufficient
            statistics where the free regressors are well posed); 0, the default, is off. Measured on the
            ``paper`` preset, seed 0, exactly hanging: the plain student 63/100, 64 at 1, 72 at 2, 74 at 4 (mirror
            images, the other symmetry of the balance task, gave 21: the reference swings one way); the
            relabelled student 69, 89 at 2, 95 at 4, 98 at 6, 99 at 8.
        test: test rollouts; start_noise: 0 starts every rollout exactly hanging at rest (the authors');
            1 draws from the perturbed hanging box :data:`~p2t.envs.initial_states.SWING_UP_NOISE`.
        ridge: on ``L``; ridge_dynamics: on the Koopman observer's ``A, B, C`` (0: free).
        deep_steps, deep_lrs, deep_batch: the deep students' training (:mod:`p2t.experiments.swingup.deep`):
            AdamW steps at each learning rate, the rates searched on held-out demonstrations, windows a batch.
        workers: processes for collection and evaluation; seed: base of every seed.
        device: where the closed-form fits run (``"cpu"``, ``"cuda"``, ``"cuda:N"``; the deep student trains on the
            CPU); the observers come back to the CPU for the closed loops.
    """

    PRESETS: ClassVar[str] = "swingup"

    env: dict = field(default_factory=lambda: PixelCartPoleConfig(
        task="swingup", control_rate=30.0, physics_step=1.0 / 90.0, image_ops=(GaussianBlur(9, 2.0),)).to_dict())
    seconds: float = 3.0
    planning_limit: float = 8.0
    plan_iterations: int = 300
    terminal: str = "lqr"
    demo_hold: int = 90
    hold_excitation: float = 0.0
    swing_excitation: float = 0.0
    test_hold: int = 150
    sizes: list[int] = field(default_factory=lambda: [5, 10, 20, 40])
    size: int = 20
    students: list[str] = field(default_factory=lambda: [name for name in STUDENTS if name not in BY_NAME_ONLY])
    balance_demos: int = 40
    balance_scale: float = 1.0
    dagger_rounds: int = 6
    dagger_rollouts: int = 30
    dagger_region: float = 0.6
    relabel_draws: int = 3
    relabel_noise: float = 3.0
    relabel_ridge_dynamics: float = 1e-4
    translate: int = 0
    test: int = 100
    start_noise: float = 0.0
    ridge: float = 1e-2
    ridge_dynamics: float = 0.0
    deep_steps: int = 250
    deep_lrs: list[float] = field(default_factory=lambda: [3e-3, 1e-2, 3e-2, 1e-1])
    deep_batch: int = 512
    workers: int = 2
    device: str = "cpu"
    seed: int = 0

    def __post_init__(self) -> None:
        check_device(self.device)
        for name in self.students:
            if name not in STUDENTS:
                raise OptionError(f"students: unknown student {name!r}; expected some of {list(STUDENTS)}")
        if not self.students:
            raise OptionError("students: expected at least one student")
        if not self.sizes or any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in self.sizes):
            raise OptionError(f"sizes: expected positive whole numbers of demonstrations, found {self.sizes!r}")
        for name, low in (("size", 1), ("test", 1), ("balance_demos", 1), ("workers", 1), ("demo_hold", 0),
                          ("dagger_rounds", 0), ("relabel_draws", 0), ("translate", 0),
                          ("test_hold", 30), ("plan_iterations", 1), ("seed", 0), ("deep_steps", 1),
                          ("deep_batch", 2)):
            check_int(getattr(self, name), name, low=low)
        if check_int(self.dagger_rollouts, "dagger_rollouts", low=1) > 1000:  # seeds are numbered within 1000
            raise OptionError(f"dagger_rollouts: expected at most 1000 a round, found {self.dagger_rollouts}")
        for name in ("seconds", "planning_limit", "balance_scale", "dagger_region"):
            check_number(getattr(self, name), name, low=0.0, strict=True)
        for name in ("start_noise", "ridge", "ridge_dynamics", "hold_excitation", "swing_excitation",
                     "relabel_noise", "relabel_ridge_dynamics"):
            check_number(getattr(self, name), name, low=0.0)
        if not isinstance(self.deep_lrs, list) or not self.deep_lrs or any(
                isinstance(lr, bool) or not isinstance(lr, int | float) or not lr > 0 for lr in self.deep_lrs):
            raise OptionError(f"deep_lrs: expected a list of positive learning rates, found {self.deep_lrs!r}")
        if self.terminal not in ("lqr", "1000Q"):
            raise OptionError(f"terminal: unknown option {self.terminal!r}; expected 'lqr' or '1000Q'")
        if not isinstance(self.env, dict):
            raise OptionError(f"env: expected a mapping of camera and plant settings, found {self.env!r}")
        task = self.env_config().task
        if task != "swingup":
            raise OptionError(f"env: task must be 'swingup' (the model and its start), found {task!r}")
        if self.translate and self.env_config().look != "clean":
            raise OptionError(f"translate: needs the clean look's black background, found look "
                              f"{self.env_config().look!r}")

    def env_config(self) -> PixelCartPoleConfig:
        return PixelCartPoleConfig.from_dict(self.env)

    @property
    def demonstrations(self) -> int:
        return max([self.size, *self.sizes])


