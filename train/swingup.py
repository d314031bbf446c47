"""The pixel swing-up experiment (``p2t swingup``): the paper's nonlinear half on dm-control's cart-pole.

Teacher: an iLQR swing-up reference planned on the nominal model, tracked by TVLQR with an EKF on the
quantised encoders, then the LQR at upright (:func:`envs.teachers.swing_up_teacher`). Students: observers
fitted on the teacher's demonstrations (its estimates, its clipped torques and the camera frames), driving
:class:`~p2t_torch.TrackingPolicy` along the same reference from pixels alone. Layout of a run folder::

    swingup.yaml        every setting
    reference.npz       the planned reference and its gains (planned once, reused)
    data/train.npz      teacher demonstrations from the training starts (resumable collection)
    metrics.json        per student and size: test score, fit cost; the teacher on the same starts
    plots/*.png         Fig. 5 (best and worst rollouts), filmstrip, success against demonstrations
    report.md           the report (see :func:`write_swingup_report`)
"""

from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from envs.closed_loop import ClosedLoop, run_closed_loop, run_closed_loops
from envs.collect import collect
from envs.demonstrations import Demonstrations
from envs.image_ops import GaussianBlur
from envs.initial_states import SWING_UP_NOISE, draw_initial_states
from envs.pixel_cartpole import PixelCartPoleConfig
from envs.scoring import off_rail, score_swing_up
from envs.swing_up import SwingUpReference, swing_up_reference
from envs.teachers import LQGRecipe, SwingUpRecipe, swing_up_teacher
from p2t_torch import KoopmanObserver, LinearObserver, TrackingPolicy
from p2t_torch.errors import OptionError
from p2t_torch.lifting import authors_lifting, paper_lifting
from p2t_torch.observers import Observer
from p2t_torch.validation import check_int, check_number
from train.config import ConfigFile
from train.dagger import fit_with_dagger
from train.pipeline import FORCE_LIMIT, write_json

# Our angle is 0 upright and π hanging, and the swing runs from π over 4.66 rad down to 0; the authors'
# θ ∈ [0, 2π] measures from hanging. The lifting's domain is theirs moved onto our swing: θ in
# [-π/2, 3π/2] (period 2π) and the cart in [-2, 2] m (the rail ends at ±1.8 m; [-1, 1] would alias
# x = 1.1 with x = -0.9 in the Fourier features).
SWING_UP_RANGES = [(-2.0, 2.0), (-math.pi / 2, 3 * math.pi / 2), (-10.0, 10.0), (-20.0, 20.0)]

STUDENTS = ("koopman-authors", "koopman-paper", "koopman-linear-input", "linear", "koopman-authors+balance",
            "koopman-authors+dagger")
WITH_BALANCE = "+balance"  # a student also fitted on the balance demonstrations (see SwingUpConfig)
WITH_DAGGER = "+dagger"  # a student refitted on its own rollouts labelled by the teacher (train.dagger)
# The design choices (TVLQR's final weight, 3 s of hold in the demonstrations, the ridge) were measured on
# rollouts seeded from 13; the test rollouts are seeded from 17 and were not used to choose anything.
TRAIN_SEED, DESIGN_SEED, TEST_SEED, BALANCE_SEED = 11, 13, 17, 19


def make_observer(name: str, obs_dim: int) -> Observer:
    """A fresh student observer: the Koopman observer on the authors' 48-dim or the paper's 56-dim lifting
    (bilinear, or without the ``u C_i z`` terms), or the linear observer (what the lifting buys); a
    ``"+balance"`` or ``"+dagger"`` name is the same observer (it differs in its data)."""
    name = name.removesuffix(WITH_BALANCE).removesuffix(WITH_DAGGER) if name in STUDENTS else name
    if name == "koopman-authors":
        return KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1)
    if name == "koopman-paper":
        return KoopmanObserver(lifting=paper_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1)
    if name == "koopman-linear-input":
        return KoopmanObserver(lifting=authors_lifting(SWING_UP_RANGES), obs_dim=obs_dim, input_dim=1, bilinear=False)
    if name == "linear":
        return LinearObserver(state_dim=4, obs_dim=obs_dim, input_dim=1)
    raise OptionError(f"students: unknown student {name!r}; expected some of {list(STUDENTS)}")


@dataclass
class SwingUpConfig(ConfigFile):
    """Every choice of a swing-up run (defaults: the ``paper`` preset).

    Attributes:
        env: the pixel cart-pole at 30 Hz (dm-control's swing-up model, the stabilisation camera and blur).
        seconds: the reference's length (3.0 s: the shortest the dm-control pole swings up in within the
            force bound); planning_limit: its force bound (N); plan_iterations: iLQR's limit; terminal: the
            TVLQR's final weight (see :func:`~envs.swing_up.swing_up_reference`).
        demo_hold: samples recorded after the reference in each demonstration (near upright);
            hold_excitation: the teacher's white command noise (N) in that hold (see
            :class:`~envs.teachers.SwingUpTeacher`).
        test_hold: test steps after the reference (150: 5 s held upright).
        sizes: demonstrations of the success-against-data sweep (the main student only);
            size: demonstrations of every student's row (the paper's 20).
        students: which of :data:`STUDENTS` to fit and score.
        balance_demos, balance_scale: for the ``"+balance"`` students, this many demonstrations of the
            stabilisation teacher (LQG at the swing-up rate) from the balance box ×``balance_scale``, added
            to the swing-up ones: swing-ups alone show the camera little of the pole near upright, and
            the students that fail reach upright and lose the pole there. Demonstrations in which that
            teacher leaves 30° of upright are dropped (the report says how many).
        dagger_rounds, dagger_rollouts, dagger_region: for the ``"+dagger"`` students, rounds of this many
            student rollouts from the training distribution of starts, each labelled by the teacher's EKF
            and added before the refit; a rollout's rows end where the pole first leaves ``dagger_region``
            (rad) of upright after the reference (see :mod:`train.dagger`).
        test: test rollouts; start_noise: 0 starts every rollout exactly hanging at rest (the authors');
            1 draws from the perturbed hanging box :data:`~envs.initial_states.SWING_UP_NOISE`.
        ridge: on ``L``; ridge_dynamics: on the Koopman observer's ``A, B, C`` (0: free).
        workers: processes for collection and evaluation; seed: base of every seed.
    """

    env: dict = field(default_factory=lambda: PixelCartPoleConfig(
        task="swingup", control_rate=30.0, physics_step=1.0 / 90.0, image_ops=(GaussianBlur(9, 2.0),)).to_dict())
    seconds: float = 3.0
    planning_limit: float = 8.0
    plan_iterations: int = 300
    terminal: str = "lqr"
    demo_hold: int = 90
    hold_excitation: float = 0.0
    test_hold: int = 150
    sizes: list[int] = field(default_factory=lambda: [5, 10, 20, 40])
    size: int = 20
    students: list[str] = field(default_factory=lambda: list(STUDENTS))
    balance_demos: int = 40
    balance_scale: float = 1.0
    dagger_rounds: int = 6
    dagger_rollouts: int = 30
    dagger_region: float = 0.6
    test: int = 100
    start_noise: float = 0.0
    ridge: float = 1e-2
    ridge_dynamics: float = 0.0
    workers: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        for name in self.students:
            if name not in STUDENTS:
                raise OptionError(f"students: unknown student {name!r}; expected some of {list(STUDENTS)}")
        if not self.students:
            raise OptionError("students: expected at least one student")
        if not self.sizes or any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in self.sizes):
            raise OptionError(f"sizes: expected positive whole numbers of demonstrations, found {self.sizes!r}")
        for name, low in (("size", 1), ("test", 1), ("balance_demos", 1), ("workers", 1), ("demo_hold", 0),
                          ("dagger_rounds", 0),
                          ("test_hold", 30), ("plan_iterations", 1), ("seed", 0)):
            check_int(getattr(self, name), name, low=low)
        if check_int(self.dagger_rollouts, "dagger_rollouts", low=1) > 1000:  # seeds are numbered within 1000
            raise OptionError(f"dagger_rollouts: expected at most 1000 a round, found {self.dagger_rollouts}")
        for name in ("seconds", "planning_limit", "balance_scale", "dagger_region"):
            check_number(getattr(self, name), name, low=0.0, strict=True)
        for name in ("start_noise", "ridge", "ridge_dynamics", "hold_excitation"):
            check_number(getattr(self, name), name, low=0.0)
        if self.terminal not in ("lqr", "1000Q"):
            raise OptionError(f"terminal: unknown option {self.terminal!r}; expected 'lqr' or '1000Q'")
        if not isinstance(self.env, dict):
            raise OptionError(f"env: expected a mapping of camera and plant settings, found {self.env!r}")
        task = self.env_config().task
        if task != "swingup":
            raise OptionError(f"env: task must be 'swingup' (the model and its start), found {task!r}")

    def env_config(self) -> PixelCartPoleConfig:
        return PixelCartPoleConfig.from_dict(self.env)

    @property
    def demonstrations(self) -> int:
        return max([self.size, *self.sizes])

    @classmethod
    def preset(cls, name: str) -> SwingUpConfig:
        if name == "paper":
            return cls()
        if name == "main":  # the README's main job: a few minutes on 2 cores
            return cls(sizes=[5, 20], test=20)
        if name == "tiny":  # CI: small frames, a short plan, a handful of rollouts
            env = PixelCartPoleConfig(task="swingup", control_rate=30.0, physics_step=1.0 / 90.0, height=24,
                                      width=32, image_ops=(GaussianBlur(3, 0.5),)).to_dict()
            return cls(env=env, plan_iterations=3, demo_hold=5, test_hold=30, sizes=[2, 3], size=3, test=2,
                       students=["koopman-authors", "linear", "koopman-authors+balance", "koopman-authors+dagger"],
                       balance_demos=2, dagger_rounds=1, dagger_rollouts=2, workers=1)
        raise OptionError(f"preset: unknown preset {name!r}; expected one of ['main', 'paper', 'tiny']")


# -- steps ----------------------------------------------------------------------------------------


def hanging_starts(config: SwingUpConfig, purpose: str, count: int) -> tuple[np.ndarray, list[int]]:
    """Starts ``(count, 4)``: hanging at rest plus ``start_noise`` times a uniform draw from the hanging box,
    and one seed each (training and test never share a seed)."""
    offset = {"train": TRAIN_SEED, "design": DESIGN_SEED, "test": TEST_SEED}[purpose]
    rng = np.random.default_rng(1000 * config.seed + offset)
    starts = np.tile([0.0, math.pi, 0.0, 0.0], (count, 1))
    starts += config.start_noise * rng.uniform(-SWING_UP_NOISE, SWING_UP_NOISE, size=(count, 4))
    return starts, [100_000 * offset + 1000 * config.seed + i for i in range(count)]


def load_or_plan_reference(config: SwingUpConfig, out: Path) -> SwingUpReference:
    """The run's reference: ``out/reference.npz`` when it was planned with these settings, else planned now."""
    path = out / "reference.npz"
    settings = {"seconds": config.seconds, "planning_limit": config.planning_limit,
                "plan_iterations": config.plan_iterations, "terminal": config.terminal,
                "rate": config.env_config().control_rate, "substeps": config.env_config().substeps}
    stamp = out / "reference.json"
    if path.is_file() and stamp.is_file() and _read_json(stamp) == settings:
        return SwingUpReference.load(path)
    env = config.env_config()
    reference = swing_up_reference(seconds=config.seconds, rate=env.control_rate, substeps=env.substeps,
                                   planning_limit=config.planning_limit, max_iter=config.plan_iterations,
                                   terminal=config.terminal)
    reference.save(path)
    write_json(stamp, settings)
    return reference


def collect_demonstrations(config: SwingUpConfig, reference: SwingUpReference, out: Path,
                           progress: bool = True) -> Demonstrations:
    """The teacher's demonstrations from the training starts: the reference plus ``demo_hold`` samples."""
    starts, seeds = hanging_starts(config, "train", config.demonstrations)
    return collect(out / "data" / "train.npz", starts, seeds, horizon=reference.horizon + 1 + config.demo_hold,
                   config=config.env_config(), workers=config.workers, progress=progress,
                   teacher=SwingUpRecipe(reference, excitation=config.hold_excitation))


def collect_balance_demonstrations(config: SwingUpConfig, horizon: int, out: Path,
                                   progress: bool = True) -> tuple[Demonstrations, int]:
    """The stabilisation teacher's demonstrations from the balance box, at the swing-up rate and length;
    returns those where it kept the pole within 30° of upright, and how many were dropped."""
    starts = draw_initial_states(config.balance_demos, seed=1000 * config.seed + BALANCE_SEED, task="balance",
                                 scale=config.balance_scale)
    seeds = [100_000 * BALANCE_SEED + 1000 * config.seed + i for i in range(config.balance_demos)]
    demos = collect(out / "data" / "balance.npz", starts, seeds, horizon=horizon, config=config.env_config(),
                    workers=config.workers, progress=progress, teacher=LQGRecipe())
    kept = np.flatnonzero((np.abs(demos.true_states[:, :, 1]) <= math.radians(30.0)).all(axis=1))
    return demos.select(kept), config.balance_demos - len(kept)


def fit_observer(name: str, demos: Demonstrations, size: int, config: SwingUpConfig,
                 balance: Demonstrations | None = None, reference: SwingUpReference | None = None,
                 progress: bool = False) -> tuple[Observer, dict]:
    """Fit student ``name`` on the first ``size`` demonstrations (and on ``balance`` for a ``"+balance"``
    student; then on its own rollouts labelled by the teacher along ``reference`` for a ``"+dagger"`` one),
    in closed form with ridge; returns it and its cost."""
    data = demos.select(range(size))
    if name.endswith(WITH_DAGGER):
        if reference is None:
            raise OptionError(f"reference: student {name!r} needs the reference it is rolled out along")
        obs_dim = int(np.prod(data.images.shape[2:]))
        started = time.perf_counter()
        observer, dagger = fit_with_dagger(functools.partial(make_observer, name, obs_dim), data, config, reference,
                                           functools.partial(tracking_policy, reference=reference, limit=FORCE_LIMIT),
                                           progress=progress)
        info = {"student": name, "size": size, "demonstrations": size, "fit_seconds": time.perf_counter() - started,
                "parameters": sum(p.numel() for p in observer.parameters()),
                "kept_pixels": observer.fit_report.kept_pixels, "samples": observer.fit_report.num_samples,
                "dagger": dagger}
        return observer, info
    if name.endswith(WITH_BALANCE):
        if balance is None:
            raise OptionError(f"balance: student {name!r} needs the balance demonstrations")
        data = Demonstrations.concatenate([data, balance])
    states = torch.from_numpy(data.estimates)
    images = torch.from_numpy(data.observation_codes())
    inputs = torch.from_numpy(data.commanded)
    observer = make_observer(name, images.shape[-1]).double()
    started = time.perf_counter()
    extra = {} if isinstance(observer, LinearObserver) else {"ridge_dynamics": config.ridge_dynamics}
    observer.fit(states, inputs, images, ridge=config.ridge, **extra)
    info = {"student": name, "size": size, "demonstrations": len(data), "fit_seconds": time.perf_counter() - started,
            "parameters": sum(p.numel() for p in observer.parameters()), "kept_pixels": observer.fit_report.kept_pixels,
            "samples": observer.fit_report.num_samples}
    return observer, info


def tracking_policy(observer: Observer, reference: SwingUpReference, limit: float) -> TrackingPolicy:
    return TrackingPolicy(observer, states=reference.states, controls=reference.controls, gains=reference.gains,
                          final_gain=reference.final_gain, limit=limit)


def evaluate(policy, config: SwingUpConfig, reference: SwingUpReference, *, observe: str, indices=None,
             record_images: bool = False, purpose: str = "test") -> ClosedLoop:
    """Closed loops from the ``purpose`` starts (``"test"``, or ``"design"`` for choosing settings; those at
    ``indices`` when given), stopped at the rail's end, scored for swing-up.

    A student starts from the reference's hanging state (as the authors' do); the teacher from its encoders.
    """
    starts, seeds = hanging_starts(config, purpose, config.test)
    if indices is not None:
        starts, seeds = starts[indices], [seeds[i] for i in indices]
    scorer = functools.partial(score_swing_up, reference=reference.states.numpy(), dt=1.0 / reference.rate)
    options = dict(config=config.env_config(), horizon=reference.horizon + 1 + config.test_hold, observe=observe,
                   outside=off_rail, scorer=scorer, record_images=record_images,
                   initial_estimate="encoders" if observe == "encoders" else reference.states[0].numpy())
    if observe == "encoders" or record_images:  # the teacher's EKF holds autograd closures that do not pickle
        return run_closed_loop(policy, starts, seeds, **options)
    return run_closed_loops(policy, starts, seeds, workers=config.workers, **options)


def run_swingup(config: SwingUpConfig, out: Path, progress: bool = True) -> dict:
    """The whole experiment into ``out``; returns the metrics (also in ``out/metrics.json``)."""
    from train.swingup_report import swingup_plots

    out.mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir(exist_ok=True)
    config.save(out / "swingup.yaml")
    seconds: dict[str, float] = {}
    started = time.perf_counter()
    reference = load_or_plan_reference(config, out)
    seconds["plan"] = time.perf_counter() - started
    started = time.perf_counter()
    demos = collect_demonstrations(config, reference, out, progress)
    balance, dropped = None, 0
    if any(name.endswith(WITH_BALANCE) for name in config.students):
        balance, dropped = collect_balance_demonstrations(config, demos.images.shape[1], out, progress)
    seconds["collect"] = time.perf_counter() - started
    limit = FORCE_LIMIT
    started = time.perf_counter()
    teacher_loop = evaluate(swing_up_teacher(reference, substeps=config.env_config().substeps), config, reference,
                            observe="encoders")
    seconds["teacher"] = time.perf_counter() - started
    rows, loops = [], {}
    students_started = time.perf_counter()
    jobs = [(name, config.size) for name in config.students]
    jobs += [(config.students[0], size) for size in config.sizes if size != config.size]
    for name, size in tqdm(jobs, desc="swing-up students", unit="fit", disable=not progress):
        observer, info = fit_observer(name, demos, size, config, balance, reference, progress)
        started = time.perf_counter()
        loop = evaluate(tracking_policy(observer, reference, limit), config, reference, observe="pixels")
        info["evaluate_seconds"] = time.perf_counter() - started
        rows.append({**info, "test": loop.score.summary(), "success": loop.score.success.tolist()})
        loops[(name, size)] = (observer, loop)
    seconds["students"] = time.perf_counter() - students_started
    metrics = {"reference": {"steps": reference.horizon, "rate": reference.rate, "converged": reference.converged,
                             "planning_limit": reference.planning_limit,
                             "max_cart": float(reference.states[:, 0].abs().max())},
               "teacher": {"test": teacher_loop.score.summary(), "success": teacher_loop.score.success.tolist()},
               "students": rows, "seconds": seconds,
               "balance": None if balance is None else {"kept": len(balance), "dropped": dropped}}
    main_observer, main_loop = loops[(config.students[0], config.size)]
    metrics["plots"] = swingup_plots(out / "plots", config, reference, teacher_loop, main_loop,
                                     tracking_policy(main_observer, reference, limit), rows)
    write_json(out / "metrics.json", metrics)
    return metrics


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


__all__ = ["STUDENTS", "SWING_UP_RANGES", "SwingUpConfig", "collect_demonstrations", "evaluate", "fit_observer",
           "hanging_starts", "load_or_plan_reference", "make_observer", "run_swingup", "tracking_policy"]
