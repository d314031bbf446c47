"""The data-efficiency sweep, the closed-loop analysis, heat maps and the robustness table of one run folder.

Layout of a run folder::

    config.yaml                 every setting
    data/train.npz              teacher demonstrations (resumable collection)
    observers/<variant>_<size>.pt   the selected observer of each cell
    metrics.json                sweep, validation, analysis, robustness, timings
    plots/*.png                 sweep, heat maps, beliefs
    report.md                   the short report (see :mod:`p2t.experiments.sweep.report`)
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path

import numpy as np
from p2t.envs.image_ops import CameraShift, Occlusion, PixelNoise
from p2t.envs.pixel_cartpole import PixelCartPole
from p2t.envs.scoring import outside_limits
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.gain_reading import ROLES, gain_shares, pixel_roles
from p2t.experiments.balance.pipeline import (
    collect_training_data,
    evaluate_student,
    evaluate_teacher,
    fit_student,
    linear_analysis,
    load_training_data,
    teacher_gain,
    write_json,
)
from p2t.experiments.balance.plots import belief_frames, gain_heatmaps, sweep_plot
from p2t.experiments.finished import FinishedWork, compute_now
from p2t.experiments.rows import run_rows
from tqdm import tqdm

from p2t_torch.errors import OptionError
from p2t_torch.saving import SavedObserver

ROBUSTNESS = (("occlusion 5%", (Occlusion(0.05),)), ("occlusion 10%", (Occlusion(0.10),)),
              ("occlusion 20%", (Occlusion(0.20),)), ("pixel noise σ=10", (PixelNoise(10.0),)),
              ("camera shift 1 px", (CameraShift(0, 1),)), ("camera shift 2 px", (CameraShift(0, 2),)))


class Timer:
    """Wall-clock seconds per phase."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def add(self, phase: str, started: float) -> None:
        self.seconds[phase] = self.seconds.get(phase, 0.0) + time.perf_counter() - started


def prepare_run(config: ExperimentConfig, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir(exist_ok=True)
    config.save(out / "config.yaml")
    return out


def pick_candidate(candidates: list[dict], selection: str = "best", margin: float = 0.0) -> int:
    """The index of the chosen candidate, each ``{"success_rate", "error_median", "nonzeros"}`` on validation.

    ``"best"``: the highest success; ties go to the smaller ``l1`` (the fit nearest the plain least squares).
    ``"sparsest"``: the fewest non-zero gains among those whose success is at least the best's minus ``margin``,
    then as ``"best"``. Ties do not go to the lower median error: a ridge moved by one part in a million moves a
    candidate's validation median by up to 18%, more than the candidates differ, and flipped the choice at 40 and
    80 demonstrations; the smaller ``l1`` chose the same weight in every bootstrap draw of the validation starts
    (``benchmarks/selection_stability.py``).
    """
    def merit(i: int) -> tuple[float, float]:
        return candidates[i]["success_rate"], -candidates[i]["l1"]

    indices = range(len(candidates))
    if selection == "best":
        return max(indices, key=merit)
    best = max(c["success_rate"] for c in candidates)
    within = [i for i in indices if candidates[i]["success_rate"] >= best - margin - 1e-12]
    fewest = min(candidates[i]["nonzeros"] for i in within)
    return max((i for i in within if candidates[i]["nonzeros"] == fewest), key=merit)


def choose_and_test(config: ExperimentConfig, demos, size: int, variant: str, gain, timer: Timer,
                    reuse: dict | None = None) -> tuple[SavedObserver, dict, dict[str, SavedObserver]]:
    """Pick ``l1`` on the validation starts (``config.selection``, see :func:`pick_candidate`), then score on the
    test starts; returns the chosen student, its row, and the ``"best"`` and the ``"sparsest"`` candidates
    (one of them the chosen one) for the heat maps."""
    candidates, students = [], []
    for l1 in config.l1_grid:
        started = time.perf_counter()
        student = fit_student(demos, size=size, variant=variant, l1=l1, ridge=config.ridge, form=config.form, gain=gain,
                              disturbances=config.disturbances(), mirror=config.mirror,
                              translate=config.translate, device=config.device)
        timer.add("fitting", started)
        key = (l1, tuple(np.asarray(student.observer.A.detach()).ravel()))
        started = time.perf_counter()
        if reuse is not None and key in reuse:  # the same fit as another variant's (certified a posteriori)
            validation = reuse[key]
        else:
            validation = evaluate_student(student, config, purpose="validation").score.summary()
            if reuse is not None:
                reuse[key] = validation
        timer.add("evaluation", started)
        candidates.append({"l1": l1, "nonzeros": student.info["nonzero_L"], **validation})
        students.append(student)
    chosen = pick_candidate(candidates, config.selection, config.sparsity_margin)
    best = pick_candidate(candidates, "best")
    sparsest = pick_candidate(candidates, "sparsest", config.sparsity_margin)
    student, validation = students[chosen], {k: v for k, v in candidates[chosen].items() if k not in ("l1", "nonzeros")}
    started = time.perf_counter()
    test = evaluate_student(student, config, purpose="test")
    timer.add("evaluation", started)
    row = {**student.info, "validation": validation, "test": test.score.summary(), "candidates": candidates,
           "sparsest": {"l1": candidates[sparsest]["l1"], "nonzeros": candidates[sparsest]["nonzeros"],
                        "success_rate": candidates[sparsest]["success_rate"]}}
    return student, row, {"best": students[best], "sparsest": students[sparsest]}


def sweep_cell(config: ExperimentConfig, demos, gain, reuse: dict, size: int, variant: str):
    """One cell of the sweep: its student, row and heat-map candidates (:func:`choose_and_test`), the row's
    closed-loop analysis, and the seconds of its phases. ``reuse`` is shared by the cells run in one process."""
    timer = Timer()
    student, row, alternatives = choose_and_test(config, demos, size, variant, gain, timer, reuse)
    row["analysis"] = linear_analysis(student, demos, config.env_config())
    return student, row, alternatives, timer.seconds


def run_sweep(config: ExperimentConfig, out: Path, progress: bool = True, resume: bool = False) -> dict:
    """Collect (or reuse) the data, run every (size, variant) cell, the analysis, plots and robustness.

    Each cell, the teacher's loops and each robustness case are kept in ``out/finished/`` as they finish
    (:class:`~p2t.experiments.finished.FinishedWork`); with ``resume`` an interrupted run's are reused. The cells
    are rows (:func:`~p2t.experiments.rows.run_rows`): side by side as Ray tasks with ``--executor ray`` where the
    cluster has CPUs for more than one row's loops."""
    prepare_run(config, out)
    finished = FinishedWork(out, config, resume)
    timer = Timer()
    started = time.perf_counter()
    demos = collect_training_data(config, out / "data" / "train.npz", progress=progress)
    timer.add("collection", started)
    demos = load_training_data(out / "data" / "train.npz", config)
    env = config.env_config()
    gain = teacher_gain(env)
    rows, students = [], {}
    cells = {f"cell-{variant}-{size}": (size, variant) for size in config.sizes for variant in config.variants}
    done = run_rows(finished, sweep_cell, (config, demos, gain, {}), cells, workers=config.workers, desc="sweep",
                    unit="cell", progress=progress)
    candidates: dict = {}
    for key, (size, variant) in cells.items():
        student, row, alternatives, phases = done[key]
        for phase, seconds in phases.items():
            timer.seconds[phase] = timer.seconds.get(phase, 0.0) + seconds
        student.save(out / "observers" / f"{variant}_{size}.pt")
        rows.append(row)
        students[(size, variant)] = student
        candidates[(size, variant)] = alternatives
    started = time.perf_counter()
    teacher = finished.run("teacher", functools.partial(evaluate_teacher, config))
    timer.add("evaluation", started)
    outside = ~demos_within_limits(demos)
    metrics = {"sweep": rows, "prediction": prediction_agreement(rows), "teacher": teacher.score.summary(),
               "teacher_left_limits": int(outside.sum())}
    sweep_plot(rows, out / "plots" / "sweep.png")
    largest = max(config.sizes)
    # the observer shown and stress-tested: the largest size's best variant on the validation starts
    validation = {(r["size"], r["variant"]): r["validation"]["success_rate"] for r in rows}
    best_variant = max(config.variants, key=lambda v: validation[(largest, v)])
    best = students[(largest, best_variant)]
    figures(best, demos, config, out, f"{best_variant}, {largest} trajectories")
    metrics["gain_reading"] = gain_reading_figures(candidates[(largest, best_variant)], demos, config, out,
                                                   f"{best_variant}, {largest} trajectories")
    if config.robustness:
        started = time.perf_counter()
        tested = next(r["test"] for r in rows if (r["size"], r["variant"]) == (largest, best_variant))
        metrics["robustness"] = robustness(best, config, out, best_variant, progress, tested=tested,
                                           finished=finished)
        timer.add("robustness", started)
    metrics["seconds"] = timer.seconds
    metrics["best"] = {"size": largest, "variant": best_variant}
    write_json(out / "metrics.json", metrics)
    return metrics


def demos_within_limits(demos) -> np.ndarray:
    """``(B,)`` whether each demonstration stays within the paper's limits (:func:`~p2t.envs.scoring.outside_limits`).

    Those that leave them are kept for the fit: the teacher's estimates stay correct labels for an
    observer where its control fails; the run records how many there were."""
    return ~outside_limits(demos.true_states).any(axis=1)


def prediction_agreement(rows: list[dict]) -> dict:
    """How often ``closed-loop radius < 1`` of the linear analysis agrees with a test success rate >= 50%."""
    agree = [(row["analysis"]["closed_loop_radius"] < 1.0) == (row["test"]["success_rate"] >= 0.5) for row in rows]
    return {"cells": len(rows), "agree": int(sum(agree))}


def figures(student: SavedObserver, demos, config: ExperimentConfig, out: Path, title: str) -> None:
    """Heat maps of ``L`` over the cart-pole at rest, and one test rollout's camera vs belief frames."""
    env = config.env_config()
    with PixelCartPole(env, seed=0) as cart:
        outline = cart.reset(np.zeros(4))
        gain_heatmaps(student.observer.L.detach().numpy(), student.image_shape, outline,
                      out / "plots" / "heatmaps.png", f"L of the {title} observer (outline: cart-pole at rest)")
        loop = evaluate_student(student, dataclasses.replace(config, test=1, workers=1), record_images=True)
        steps = int(loop.steps[0])
        indices = np.linspace(0, min(steps, 120) - 1, 6).astype(int)
        believed = np.stack([cart.reset(loop.estimates[0, k]) for k in indices])
    belief_frames(loop.images[0, indices], believed, indices * env.dt, out / "plots" / "beliefs.png")


def gain_reading_figures(alternatives: dict[str, SavedObserver], demos, config: ExperimentConfig, out: Path,
                         title: str) -> dict:
    """Heat maps of the best candidate on validation (``plots/heatmaps_dense.png``) and of the sparsest within
    the margin (``plots/heatmaps_sparse.png``), and for both the share of ``|L|`` on pole, cart and static
    pixels (:mod:`p2t.experiments.balance.gain_reading`)."""
    best, sparse = alternatives["best"], alternatives["sparsest"]
    data = demos.select(range(best.info["size"]))
    with PixelCartPole(config.env_config(), seed=0) as cart:
        outline = cart.reset(np.zeros(4))
        roles = pixel_roles(cart.reset, data.true_states)
    reading = {"pixels": {role: int((roles == i).sum()) for i, role in enumerate(ROLES)}}
    for name, student, file, label in (
            ("best", best, "heatmaps_dense.png", "best on validation"),
            ("sparsest", sparse, "heatmaps_sparse.png", f"sparsest within {config.sparsity_margin:.0%} of the best")):
        gain = student.observer.L.detach().numpy()
        gain_heatmaps(gain, student.image_shape, outline, out / "plots" / file,
                      f"L of the {title} observer {label} (l1 {student.info['l1']:g}, "
                      f"{student.info['nonzero_L']} non-zero gains)")
        reading[name] = {"l1": student.info["l1"], "nonzeros": student.info["nonzero_L"],
                         "shares": gain_shares(gain, roles)}
    return reading


def robustness(student: SavedObserver, config: ExperimentConfig, out: Path, variant: str, progress: bool,
               tested: dict | None = None, finished: FinishedWork | None = None) -> list[dict]:
    """Test success under image disturbances (the student unchanged), and with dm-control's default look
    (data collected, fitted and tested in that look, since a clean-look observer cannot read it). ``tested``: the
    student's undisturbed test summary when the sweep has it already (the same starts and seeds: not rerun);
    ``finished``: where each case is kept as it finishes."""
    run = finished.run if finished is not None else compute_now
    env = config.env_config()
    results = []
    base = tested if tested is not None else evaluate_student(student, config, purpose="test").score.summary()
    results.append({"condition": "none (clean look)", **base})

    def disturbed_summary(ops: tuple) -> dict:
        disturbed = env.replace(image_ops=ops + tuple(env.image_ops))  # on the camera's image, then preprocessing
        return evaluate_student(student, config, env=disturbed).score.summary()

    for index, (name, ops) in enumerate(tqdm(ROBUSTNESS, desc="robustness", unit="case", disable=not progress)):
        summary = run(f"robustness-{index}", functools.partial(disturbed_summary, ops))
        results.append({"condition": name, **summary})
    default_env = env.replace(look="default")
    # The default look's floor and rails stay put when the cart moves: no translations there.
    default_config = dataclasses.replace(config, env=default_env.to_dict(), translate=0)

    def default_look() -> dict:
        demos = collect_training_data(default_config, out / "data" / "train_default_look.npz", progress=progress)
        refit = fit_student(demos, size=student.info["size"], variant=variant, l1=student.info["l1"],
                            ridge=config.ridge, form=config.form, gain=student.gain,
                            disturbances=config.disturbances(), mirror=config.mirror, device=config.device)
        return evaluate_student(refit, default_config).score.summary()

    summary = run("robustness-default_look", default_look)
    condition = "default dm-control look (refitted" + (", without translations)" if config.translate else ")")
    results.append({"condition": condition, **summary})
    return results


def load_metrics(out: Path) -> dict:
    path = out / "metrics.json"
    if not path.is_file():
        raise OptionError(f"run: no metrics.json in {str(out)!r}; run `p2t sweep --out {out}` first")
    return json.loads(path.read_text())
