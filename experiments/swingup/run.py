"""The pixel swing-up experiment (``p2t swingup``): the paper's nonlinear half on dm-control's cart-pole.

Teacher: an iLQR swing-up reference planned on the nominal model, tracked by TVLQR with an EKF on the
quantised encoders, then the LQR at upright (:func:`~p2t.envs.teachers.swing_up_teacher`). Students: observers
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

import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from p2t.envs.collect import collect
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.initial_states import draw_initial_states
from p2t.envs.swing_up import SwingUpReference, swing_up_reference
from p2t.envs.teachers import LQGRecipe, SwingUpRecipe, swing_up_teacher
from p2t.experiments.balance.pipeline import FORCE_LIMIT, symmetry_copies, translations, write_json
from p2t.experiments.finished import FinishedWork, compute_now
from p2t.experiments.rows import run_rows
from p2t.experiments.swingup.config import (
    BALANCE_SEED,
    DEEP_STUDENTS,
    RELABEL_SEED,
    STUDENTS,
    SWING_UP_RANGES,
    WITH_BALANCE,
    WITH_DAGGER,
    WITH_RELABEL,
    SwingUpConfig,
    make_observer,
    observer_and_fit_options,
)
from p2t.experiments.swingup.dagger import fit_with_dagger
from p2t.experiments.swingup.deep import keypoints_koopman
from p2t.experiments.swingup.evaluation import evaluate, hanging_starts, tracking_policy
from p2t.experiments.swingup.relabel import NOISE_UNIT, relabelled_transitions
from p2t.experiments.swingup.report import swingup_plots

from p2t_torch import KoopmanObserver
from p2t_torch.errors import OptionError
from p2t_torch.observers import Observer

# -- steps ----------------------------------------------------------------------------------------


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
                   teacher=SwingUpRecipe(reference, excitation=config.hold_excitation,
                                                 swing_excitation=config.swing_excitation))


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
                 progress: bool = False, keep=compute_now) -> tuple[Observer, dict]:
    """Fit student ``name`` on the first ``size`` demonstrations (and on ``balance`` for a ``"+balance"``
    student; then on its own rollouts labelled by the teacher along ``reference`` for a ``"+dagger"`` one),
    in closed form with ridge; returns it and its cost. ``keep``: where a DAgger student's rounds are kept."""
    data = demos.select(range(size))
    moved = {"translate": config.translate} if config.translate else {}
    if name in DEEP_STUDENTS:
        if config.translate:
            raise OptionError(f"translate: the deep student {name!r} trains on its demonstrations as recorded")
        started = time.perf_counter()
        observer, deep = keypoints_koopman(data, config, progress=False)
        info = {"student": name, "size": size, "demonstrations": size, "fit_seconds": time.perf_counter() - started,
                "parameters": sum(p.numel() for p in observer.parameters()),
                "kept_pixels": observer.fit_report.kept_pixels, "samples": observer.fit_report.num_samples,
                "deep": deep}
        return observer, info
    if name.endswith(WITH_DAGGER):
        if reference is None:
            raise OptionError(f"reference: student {name!r} needs the reference it is rolled out along")
        obs_dim = int(np.prod(data.images.shape[2:]))
        started = time.perf_counter()
        observer, dagger = fit_with_dagger(functools.partial(make_observer, name, obs_dim), _moved(data, config),
                                           config, reference,
                                           functools.partial(tracking_policy, reference=reference, limit=FORCE_LIMIT),
                                           progress=progress, keep=keep, key=f"student-{name}-{size}")
        info = {"student": name, "size": size, "demonstrations": size, "fit_seconds": time.perf_counter() - started,
                "parameters": sum(p.numel() for p in observer.parameters()),
                "kept_pixels": observer.fit_report.kept_pixels, "samples": observer.fit_report.num_samples,
                "dagger": dagger, **moved}
        return observer, info
    if name.endswith(WITH_BALANCE):
        if balance is None:
            raise OptionError(f"balance: student {name!r} needs the balance demonstrations")
        data = Demonstrations.concatenate([data, balance])
    shown = len(data)  # before the moved copies
    observer, options = observer_and_fit_options(name, int(np.prod(data.images.shape[2:])), config)
    relabel = None
    if name.endswith(WITH_RELABEL):
        relabel = {"draws": config.relabel_draws, "noise": config.relabel_noise,
                   "ridge_dynamics": config.relabel_ridge_dynamics}
        options = {**options, "ridge_dynamics": config.relabel_ridge_dynamics}
    # Moved copies as maps (the closed form on their sufficient statistics, one pixel Gram of the distinct
    # frames) where the free regressors are well posed: the linear observer's, or Koopman dynamics under a
    # ridge. Free Koopman dynamics on one tube of states are near-singular (||A|| ~ 1e7, cancelling), and a
    # Gram squares that condition: those copies are written out.
    well_posed = not isinstance(observer, KoopmanObserver) or options.get("ridge_dynamics", 0) > 0
    maps = bool(config.translate) and well_posed
    copies = {"copies": symmetry_copies(data, False, config.translate)} if maps else {}
    if relabel is not None:
        if reference is None:
            raise OptionError(f"reference: student {name!r} needs the reference whose teacher relabels")
        if config.translate and not maps:
            raise OptionError("translate: a relabelled student moves its copies as maps, which needs a ridge on its "
                              "dynamics (relabel_ridge_dynamics > 0)")
        # relabelled where recorded (the teacher's filter reads the encoders of the recorded states), then moved
        states, inputs, images = relabelled_transitions(
            data, reference, draws=config.relabel_draws, noise=[config.relabel_noise * s for s in NOISE_UNIT],
            seed=1000 * config.seed + RELABEL_SEED, substeps=config.env_config().substeps)
    else:
        data = data if maps else _moved(data, config)
        states = torch.from_numpy(data.estimates)
        images = torch.from_numpy(data.observation_codes())
        inputs = torch.from_numpy(data.commanded)
    device = config.device
    observer = observer.double().to(device)
    if copies:
        copies = {"copies": [dataclasses.replace(copy, **{name: getattr(copy, name).to(device) for name in (
            "pixel_source", "state_matrix", "state_offset", "input_matrix")}) for copy in copies["copies"]]}
    started = time.perf_counter()
    observer.fit(states.to(device), inputs.to(device), images.to(device), ridge=config.ridge, **options, **copies)
    observer = observer.cpu()  # the closed loops run on the CPU's processes
    info = {"student": name, "size": size, "demonstrations": shown, "fit_seconds": time.perf_counter() - started,
            "parameters": sum(p.numel() for p in observer.parameters()), "kept_pixels": observer.fit_report.kept_pixels,
            "samples": observer.fit_report.num_samples, **moved}
    if relabel is not None:
        info["relabel"] = relabel
    return observer, info


def _moved(data: Demonstrations, config: SwingUpConfig) -> Demonstrations:
    """``data`` and its copies moved along the rail by up to ``config.translate`` px either way (or ``data``)."""
    return translations(data, config.translate) if config.translate else data


def swingup_student(config: SwingUpConfig, demos: Demonstrations, balance, reference: SwingUpReference, keep,
                    progress: bool, limit: float, name: str, size: int):
    """One student of the swing-up: fitted on ``size`` demonstrations (its DAgger rounds kept through ``keep`` as
    they finish) and tested; ``(observer, info, loop)``."""
    observer, info = fit_observer(name, demos, size, config, balance, reference, progress, keep=keep)
    started = time.perf_counter()
    loop = evaluate(tracking_policy(observer, reference, limit), config, reference, observe="pixels")
    info["evaluate_seconds"] = time.perf_counter() - started
    return observer, info, loop


def run_swingup(config: SwingUpConfig, out: Path, progress: bool = True, resume: bool = False) -> dict:
    """The whole experiment into ``out``; returns the metrics (also in ``out/metrics.json``).

    The teacher's loops, each student (fit and test) and each DAgger round are kept in ``out/finished/`` as they
    finish (:class:`~p2t.experiments.finished.FinishedWork`); with ``resume`` an interrupted run's are reused. The
    students are rows (:func:`~p2t.experiments.rows.run_rows`): Ray tasks side by side with ``--executor ray``
    where the cluster has CPUs for them (their DAgger rounds then written by the task: a folder all nodes see)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir(exist_ok=True)
    config.save(out / "swingup.yaml")
    finished = FinishedWork(out, config, resume)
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
    teacher_loop = finished.run("teacher", lambda: evaluate(
        swing_up_teacher(reference, substeps=config.env_config().substeps), config, reference, observe="encoders"))
    seconds["teacher"] = time.perf_counter() - started
    rows, loops = [], {}
    students_started = time.perf_counter()
    jobs = [(name, config.size) for name in config.students]
    jobs += [(config.students[0], size) for size in config.sizes if size != config.size]

    done = run_rows(finished, swingup_student, (config, demos, balance, reference, finished.run, progress, limit),
                    {f"student-{name}-{size}": (name, size) for name, size in jobs}, workers=config.workers,
                    desc="swing-up students", unit="fit", progress=progress)
    for (name, size), (observer, info, loop) in zip(jobs, done.values(), strict=True):
        rows.append({**info, "test": loop.score.summary(), "success": loop.score.success.tolist()})
        loops[(name, size)] = (observer, loop)
    seconds["students"] = time.perf_counter() - students_started
    metrics = {"reference": {"steps": reference.horizon, "rate": reference.rate, "converged": reference.converged,
                             "planning_limit": reference.planning_limit,
                             "max_cart": float(reference.states[:, 0].abs().max())},
               "teacher": {"test": teacher_loop.score.summary(), "success": teacher_loop.score.success.tolist()},
               "students": rows, "seconds": seconds,
               "balance": None if balance is None else {"kept": len(balance), "dropped": dropped},
               "rollouts": rollout_record(config)}
    main_observer, main_loop = loops[(config.students[0], config.size)]
    metrics["plots"] = swingup_plots(out / "plots", config, reference, teacher_loop, main_loop,
                                     tracking_policy(main_observer, reference, limit), rows)
    write_json(out / "metrics.json", metrics)
    return metrics


def rollout_record(config: SwingUpConfig) -> dict:
    """Every start and seed the run used, by purpose: ``{"train": {"starts": (D, 4), "seeds": (D,)}, "test": ...}``
    (the training starts of the demonstrations; the test starts of every student's and the teacher's rollouts,
    rollout ``i`` of each row from ``starts[i]`` with the plant's seed ``seeds[i]``)."""
    record = {}
    for purpose, count in (("train", config.demonstrations), ("test", config.test)):
        starts, seeds = hanging_starts(config, purpose, count)
        record[purpose] = {"starts": starts.tolist(), "seeds": [int(seed) for seed in seeds]}
    return record


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


__all__ = ["STUDENTS", "SWING_UP_RANGES", "SwingUpConfig", "collect_demonstrations", "evaluate", "fit_observer",
           "hanging_starts", "load_or_plan_reference", "make_observer", "run_swingup", "tracking_policy"]
