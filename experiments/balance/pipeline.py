"""The pixels-to-torques experiment, step by step: collect, fit, evaluate, analyse.

Teacher LQG on the nominal model → demonstrations on the true plant → :class:`~p2t_torch.LinearObserver`
fitted on pixels → the student :class:`~p2t_torch.OutputFeedbackPolicy` closes the loop on pixels alone.
Every step reads and writes plain files in a run folder, so the CLI can run them one at a time.
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t.envs.closed_loop import ClosedLoop, run_closed_loops
from p2t.envs.collect import collect
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.initial_states import draw_initial_states
from p2t.envs.pixel_cartpole import PixelCartPoleConfig, rail_metres_per_pixel
from p2t.envs.realtime import SOURCE as RECORDED_SOURCE
from p2t.envs.teachers import LQGRecipe, lqg_teacher
from p2t.experiments.balance.config import ExperimentConfig

from p2t_torch import LinearObserver, certify
from p2t_torch.control import linearize
from p2t_torch.errors import DatasetError, OptionError
from p2t_torch.linalg import spectral_radius
from p2t_torch.saving import SavedObserver
from p2t_torch.stability import closed_loop_matrix, refit_until_certified

FORCE_LIMIT = CartPoleParameters.dm_control().force_limit  # N: dm-control's motor, as the teacher knows it
# Seeds: training, validation and test starts never share a seed.
TRAIN_SEED, VALIDATION_SEED, TEST_SEED = 1, 2, 3


def starts_and_seeds(config: ExperimentConfig, purpose: str, count: int) -> tuple[np.ndarray, list[int]]:
    """Initial states ``(count, 4)`` and per-rollout seeds for ``purpose`` (train / validation / test)."""
    offset = {"train": TRAIN_SEED, "validation": VALIDATION_SEED, "test": TEST_SEED}[purpose]
    task = config.env_config().task
    starts = draw_initial_states(count, seed=1000 * config.seed + offset, task=task, scale=config.box_scale)
    return starts, [100_000 * offset + 1000 * config.seed + i for i in range(count)]


def teacher_gain(env: PixelCartPoleConfig) -> torch.Tensor:
    return lqg_teacher(dt=env.dt, substeps=env.substeps).K.detach().clone()


# -- collect --------------------------------------------------------------------------------------


def collect_training_data(config: ExperimentConfig, path: Path, progress: bool = True) -> Demonstrations:
    """``max(sizes)`` teacher demonstrations (resumes an interrupted collection at ``path``)."""
    count = max(config.sizes)
    starts, seeds = starts_and_seeds(config, "train", count)
    return collect(path, starts, seeds, horizon=config.horizon, config=config.env_config(), workers=config.workers,
                   progress=progress, teacher=LQGRecipe(config.excitation))


def load_training_data(path: Path, config: ExperimentConfig) -> Demonstrations:
    """The demonstrations at ``path``, checked against ``config``'s camera and teacher.

    A run recorded on a camera (:func:`~p2t.envs.realtime.demonstrations_from`, ``source: realtime loop``) keeps
    whatever teacher drove it (a user's own controller on their robot): only its frame size is checked.

    Raises:
        DatasetError: when their frames have another size, or another teacher made a simulated collection
            (dithered or not).
    """
    demos = Demonstrations.load(path)
    made_by = (demos.config or {}).get("teacher", LQGRecipe().identity)
    recorded = (demos.config or {}).get("source") == RECORDED_SOURCE
    if not recorded and made_by != LQGRecipe(config.excitation).identity:
        raise DatasetError(f"data: {path} was demonstrated by {made_by}; this run's teacher is "
                           f"{LQGRecipe(config.excitation).identity}")
    env = config.env_config()
    if demos.images.shape[2:] != env.observation_shape:
        raise DatasetError(f"data: {path} holds {demos.images.shape[2]}x{demos.images.shape[3]} images; this run's "
                           f"camera gives {env.observation_shape[0]}x{env.observation_shape[1]}")
    return demos


# -- fit ------------------------------------------------------------------------------------------


def fit_student(demos: Demonstrations, *, size: int, variant: str, l1: float, ridge: float, form: str,
                gain: torch.Tensor, disturbances=None, mirror: bool = False, translate: int = 0,
                device: str = "cpu") -> SavedObserver:
    """Fit the observer on the first ``size`` demonstrations.

    ``variant``: ``"none"``; ``"spectral"`` (``||A - B K||_2 <= 1``); ``"lyapunov"``: the unconstrained
    fit when its ``ρ(A - B K) < 1`` (certified by its own Lyapunov ``P``), else refits with
    ``||P^{1/2}(A - B K)P^{-1/2}||_2 <= 1``, ``P`` from the current fit's dynamics scaled to ``ρ = 0.99``
    (up to three times). ``disturbances``: marginalised image disturbances (:mod:`p2t_torch.robust`), the
    robust fit of the expected loss (a mask model needs ``l1 = 0`` and the variant ``"none"``). ``mirror``:
    fit on the demonstrations and their mirrors (:meth:`~p2t.envs.demonstrations.Demonstrations.mirrored`), the
    cart-pole's reflection symmetry; the balance task only. ``translate``: also fit on them moved along the
    rail by every whole number of pixels in ``[-translate, translate]``
    (:meth:`~p2t.envs.demonstrations.Demonstrations.translated`, the plant's invariance to ``x``; after the
    mirror when both are asked), ``2 translate + 1`` times the samples; the clean look only (a black
    background), with the camera the demonstrations were taken with. The fits never write the copies out: they
    sum their sufficient statistics (:mod:`p2t_torch.copies`, the same observer; the closed form solves them, the
    robust one their mean images', ADMM runs on their square-root rows). ``device``: where
    the fit runs (the data moved there, the solve on their device); the observer comes back to the CPU.
    """
    if size > len(demos):
        raise OptionError(f"size: {size} trajectories requested, the data hold {len(demos)}")
    data = demos.select(range(size))
    if not isinstance(mirror, bool):
        raise OptionError(f"mirror: expected True or False, found {mirror!r}")
    if isinstance(translate, bool) or not isinstance(translate, int) or translate < 0:
        raise OptionError(f"translate: expected a whole number of pixels >= 0, found {translate!r}")
    copies = None
    if mirror or translate:
        copies = symmetry_copies(data, mirror, translate)  # every fit on sufficient statistics: no copies
    states = torch.from_numpy(data.estimates).to(device)
    images = torch.from_numpy(data.observation_codes()).to(device)  # uint8, read as code / 255 by the fit
    folded = form == "folded"
    inputs = None if folded else torch.from_numpy(data.commanded).to(device)
    observer = LinearObserver(state_dim=4, obs_dim=images.shape[-1], input_dim=0 if folded else 1).double().to(device)
    constraint_gain = None if folded else torch.as_tensor(gain).to(device)
    started = time.perf_counter()
    options = dict(l1=l1, ridge=ridge, **({"disturbances": disturbances} if disturbances else {}))
    tolerance = dict(tol=1e-2)  # iterative solves only (the closed form takes no tolerance)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a stopped iteration is reported in fit_report
        on_copies = {"copies": copies} if copies is not None else {}
        if variant == "spectral":
            observer.fit(states, inputs, images, max_norm=1.0, gain=constraint_gain, **options, **tolerance,
                         **on_copies)
        else:
            observer.fit(states, inputs, images, **options, **(tolerance if l1 > 0 else {}), **on_copies)
        if variant == "lyapunov":
            refit_until_certified(observer, states, inputs, images, gain=constraint_gain, max_refits=3,
                                  **options, **tolerance, **on_copies)
    observer = observer.cpu()  # the closed loops run on the CPU's processes
    report = observer.fit_report
    certificate = certify(observer, None if folded else gain)
    info = {"size": size, "variant": variant, "form": form, "l1": l1, "ridge": ridge,
            "seconds": time.perf_counter() - started, "solver": report.solver, "converged": report.converged,
            "spectral_norm": certificate.spectral_norm, "spectral_radius": certificate.spectral_radius,
            "lyapunov_norm": certificate.lyapunov_norm, "nonzero_L": int((observer.L != 0).sum()),
            "kept_pixels": report.kept_pixels, "mirror": mirror, "translate": translate,
            "disturbances": [{"kind": type(model).__name__, **dataclasses.asdict(model)}
                             for model in disturbances or ()]}
    return SavedObserver(observer=observer, gain=gain, image_shape=tuple(data.images.shape[2:]), info=info,
                         limit=FORCE_LIMIT)


def symmetry_copies(data: Demonstrations, mirror: bool, translate: int):
    """The copies of :func:`translations` (by ``0`` only when ``translate = 0``) and, with ``mirror``, of the
    mirrors, as maps (:meth:`~p2t.envs.demonstrations.Demonstrations.symmetry_copies`) for the fits on
    sufficient statistics; the same checks."""
    pitch = 1.0
    if translate:
        pitch = rail_metres_per_pixel(translation_camera(data))
    return data.symmetry_copies(mirror=mirror, shifts=range(-translate, translate + 1), metres_per_pixel=pitch)


def translation_camera(data: Demonstrations) -> PixelCartPoleConfig:
    """The camera the demonstrations were taken with, checked for moves along the rail (the clean look)."""
    if "env" not in data.config:
        raise OptionError("translate: the demonstrations do not record the camera they were taken with")
    env = PixelCartPoleConfig.from_dict(data.config["env"])
    if env.look != "clean":
        raise OptionError(f"translate: needs the clean look's black background; these frames have the "
                          f"{env.look!r} look, whose floor and rails stay put when the cart moves")
    return env


def translations(data: Demonstrations, translate: int) -> Demonstrations:
    """``data`` moved along the rail by each of ``-translate, ..., translate`` pixels, in one set; the pitch
    from the camera recorded with the data (:func:`~p2t.envs.pixel_cartpole.rail_metres_per_pixel`)."""
    return data.translations(range(-translate, translate + 1), rail_metres_per_pixel(translation_camera(data)))


# -- evaluate -------------------------------------------------------------------------------------


def evaluate_student(student: SavedObserver, config: ExperimentConfig, *, purpose: str = "test",
                     count: int | None = None, env: PixelCartPoleConfig | None = None,
                     record_images: bool = False) -> ClosedLoop:
    """Closed loops of ``student`` on pixels alone from the ``purpose`` starts (scored as the paper)."""
    env = env or config.env_config()
    if tuple(env.observation_shape) != tuple(student.image_shape):
        raise OptionError(f"observer: fitted on {student.image_shape[0]}x{student.image_shape[1]} images, but this "
                          f"camera gives {env.observation_shape[0]}x{env.observation_shape[1]}")
    count = count or (config.test if purpose == "test" else config.validation)
    starts, seeds = starts_and_seeds(config, purpose, count)
    return run_closed_loops(student.policy(), starts, seeds, config=env, horizon=config.test_horizon,
                            observe="pixels", workers=config.workers, record_images=record_images)


def evaluate_teacher(config: ExperimentConfig, *, purpose: str = "test") -> ClosedLoop:
    """The teacher's own closed loops (LQG on the encoders) from the same ``purpose`` starts and seeds as the
    students': what a student's success is read against."""
    env = config.env_config()
    count = config.test if purpose == "test" else config.validation
    starts, seeds = starts_and_seeds(config, purpose, count)
    return run_closed_loops(lqg_teacher(dt=env.dt, substeps=env.substeps), starts, seeds, config=env,
                            horizon=config.test_horizon, observe="encoders", workers=config.workers)


# -- closed-loop analysis -------------------------------------------------------------------------


def linear_analysis(student: SavedObserver, demos: Demonstrations, env: PixelCartPoleConfig) -> dict:
    """Eigenvalues predicted by a linear pixel model ``y ≈ C x + c`` fitted on the training images.

    Returns the spectral radii of the nominal plant with the student in the loop,
    ``[[A, -B K], [L C A, A_s - L C B K]]`` (``A_s = A - B K`` of the observer), and of the
    estimation error ``(I - L C) A``.
    """
    data = demos.select(range(student.info["size"]))
    images = data.observations()[:, 1:].reshape(-1, data.observations().shape[-1]).astype(np.float64)
    states = data.true_states[:, 1:].reshape(-1, 4)
    design = np.concatenate([states, np.ones((len(states), 1))], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, images, rcond=None)
    pixel_map = torch.from_numpy(coefficients[:4].T)  # C (p, 4)
    a, b = linearize(discrete_cartpole(CartPoleParameters.dm_control(), env.dt, env.substeps),
                     torch.zeros(4, dtype=torch.float64), torch.zeros(1, dtype=torch.float64))
    gain_l = student.observer.L.detach()
    k = student.gain
    internal = student.observer.internal_dynamics(None if student.observer.folded else k)
    closed = closed_loop_matrix(a, b, k, internal, gain_l, pixel_map)
    error = (torch.eye(a.shape[0], dtype=a.dtype) - gain_l @ pixel_map) @ a
    eigenvalues = torch.linalg.eigvals(closed)
    return {"closed_loop_radius": float(eigenvalues.abs().max()),
            "closed_loop_eigenvalues": [[float(v.real), float(v.imag)] for v in eigenvalues],
            "error_radius": float(spectral_radius(error)),
            "pixel_model_r2": float(1 - ((images - design @ coefficients) ** 2).sum() /
                                    max(((images - images.mean(0)) ** 2).sum(), 1e-300))}


def write_json(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float))
    return path
