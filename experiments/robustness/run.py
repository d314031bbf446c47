"""The robust-fitting experiment: the plain observer against the marginalised robust one under disturbances.

``p2t robustness --preset main|paper|tiny``: on the sweep's demonstrations and starts, fit the plain
closed form (ridge, ``l1 = 0``) and robust closed forms of the expected loss under an occlusion model
and pixel noise (:mod:`p2t_torch.robust`) over a grid of strengths; choose the strength on the validation
starts (mean success over the clean, occluded and noisy validation loops, then the lower strength); score
both on the test starts, clean and along disturbance curves (occlusion fraction, noise σ, camera shift).

Run folder::

    config.yaml          the settings
    data/train.npz       teacher demonstrations (the sweep's, resumable)
    metrics.json         fits, validation candidates, curves, timings (written after every phase)
    plots/robustness.png success against each disturbance, plain and robust
    report.md            the table and the plot
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

from p2t.envs.image_ops import CameraShift, Occlusion, PixelNoise
from p2t.experiments.balance.config import augmentation_note
from p2t.experiments.balance.pipeline import (
    collect_training_data,
    evaluate_student,
    fit_student,
    load_training_data,
    teacher_gain,
)
from p2t.experiments.finished import FinishedWork
from p2t.experiments.robustness.config import RobustnessConfig
from p2t.experiments.rows import run_rows

from p2t_torch.robust import NoiseModel, OcclusionModel


def disturbance_models(area: float, std: float, shape: tuple[int, int], probability: float = 1.0) -> list:
    """The robust fit's models: ``area`` occluded in a ``probability`` fraction of the ``shape`` frames, and
    noise ``std`` (zeros dropped)."""
    models = [OcclusionModel(area, *shape, probability=probability)] if area > 0 else []
    return models + ([NoiseModel(std)] if std > 0 else [])


def conditions(config: RobustnessConfig) -> list[tuple[str, str, float, tuple]]:
    """``(curve, label, strength, image ops)`` of every test condition, the clean one first."""
    rows = [("clean", "clean", 0.0, ())]
    rows += [("occlusion", f"occlusion {a:.0%}", a, (Occlusion(a),)) for a in config.occlusions]
    rows += [("noise", f"noise σ={s:g}", s, (PixelNoise(s),)) for s in config.noises]
    rows += [("shift", f"shift {d} px", d, (CameraShift(0, d),)) for d in config.shifts]
    return rows


def _write(out: Path, metrics: dict) -> None:
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))


def validate(student, experiment, validation_envs: list) -> dict:
    """The student's validation success on each ``(label, camera)`` of ``validation_envs``, and their mean."""
    scores = {label: evaluate_student(student, experiment, purpose="validation", env=disturbed).score.summary()
              for label, disturbed in validation_envs}
    return {"mean_success": sum(s["success_rate"] for s in scores.values()) / len(scores),
            **{label: s["success_rate"] for label, s in scores.items()}}


def plain_fit(demos, fit: dict, experiment, validation_envs: list):
    """The plain observer and its validation."""
    plain = fit_student(demos, **fit)
    return plain, validate(plain, experiment, validation_envs)


def robust_candidate(demos, fit: dict, experiment, validation_envs: list, shape: tuple, area: float,
                     probability: float, std: float) -> dict:
    """One candidate of the grid: the observer fitted under its disturbance models, and its validation."""
    student = fit_student(demos, **fit, disturbances=disturbance_models(area, std, shape, probability))
    return {"area": area, "probability": probability, "std": std, "fit_seconds": student.info["seconds"],
            "validation": validate(student, experiment, validation_envs), "student": student}


def test_condition(experiment, env, plain, robust, curve: str, label: str, strength: float, ops: tuple) -> dict:
    """The plain and the robust observer's test closed loops under one disturbance of the camera."""
    disturbed = env.replace(image_ops=(*ops, *env.image_ops))
    row = {"curve": curve, "condition": label, "strength": strength}
    for name, student in (("plain", plain), ("robust", robust)):
        row[name] = evaluate_student(student, experiment, purpose="test", env=disturbed).score.summary()
    return row


def run_robustness(config: RobustnessConfig, out: Path, progress: bool = True, resume: bool = False) -> dict:
    """Fit, choose and score the plain and the robust observer; writes ``metrics.json`` after every phase.

    The plain fit, each candidate and each test condition are kept in ``out/finished/`` as they finish
    (:class:`~p2t.experiments.finished.FinishedWork`); with ``resume`` an interrupted run's are reused. The
    candidates and the test conditions are rows (:func:`~p2t.experiments.rows.run_rows`): side by side as Ray
    tasks with ``--executor ray`` where the cluster has CPUs for more than one row's loops."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "plots").mkdir(exist_ok=True)
    config.save(out / "config.yaml")
    finished = FinishedWork(out, config, resume)
    experiment = config.experiment_config()
    seconds: dict[str, float] = {}
    started = time.perf_counter()
    collect_training_data(experiment, out / "data" / "train.npz", progress=progress)
    demos = load_training_data(out / "data" / "train.npz", experiment)
    seconds["collection"] = time.perf_counter() - started
    env = experiment.env_config()
    gain, size, shape = teacher_gain(env), config.fitted_size, tuple(env.observation_shape)
    fit = dict(size=size, variant="none", l1=0.0, ridge=config.ridge, form=experiment.form, gain=gain,
               mirror=experiment.mirror, translate=experiment.translate, device=experiment.device)
    validation_envs = [("clean", env), (f"occlusion {config.validation_area:.0%}",
                                        env.replace(image_ops=(Occlusion(config.validation_area), *env.image_ops))),
                       (f"noise σ={config.validation_std:g}",
                        env.replace(image_ops=(PixelNoise(config.validation_std), *env.image_ops)))]

    started = time.perf_counter()
    plain, plain_validation = finished.run("plain", functools.partial(plain_fit, demos, fit, experiment,
                                                                      validation_envs))
    seconds["plain fit"] = plain.info["seconds"]
    grid = {f"candidate-{index}": point for index, point in enumerate(
        (area, probability, std) for area in config.areas for probability in config.probabilities
        for std in config.stds)}
    candidates = list(run_rows(finished, robust_candidate, (demos, fit, experiment, validation_envs, shape), grid,
                               workers=experiment.workers, desc="robust candidates", unit="fit",
                               progress=progress).values())
    seconds["candidates"] = time.perf_counter() - started
    # the best mean validation success; ties go to the weakest disturbance model
    chosen = max(candidates, key=lambda c: (c["validation"]["mean_success"], -c["area"] * c["probability"],
                                            -c["std"]))
    metrics = {"size": size, "frames_of_data": size * int(demos.estimates.shape[1]),
               "plain": {"fit_seconds": plain.info["seconds"], "validation": plain_validation},
               "candidates": [{k: v for k, v in c.items() if k != "student"} for c in candidates],
               "chosen": {key: chosen[key] for key in ("area", "probability", "std")}, "curves": [],
               "seconds": seconds,
               "finished": False}
    _write(out, metrics)
    started = time.perf_counter()

    def written(done: dict) -> None:
        metrics["curves"] = list(done.values())
        _write(out, metrics)

    tests = {f"condition-{index}": condition for index, condition in enumerate(conditions(config))}
    metrics["curves"] = list(run_rows(finished, test_condition, (experiment, env, plain, chosen["student"]), tests,
                                      workers=experiment.workers, desc="test conditions", unit="condition",
                                      progress=progress, each=written).values())
    seconds["test"] = time.perf_counter() - started
    metrics["finished"] = True
    _write(out, metrics)
    write_robustness_report(out, metrics, config)
    return metrics


def write_robustness_report(out: Path, metrics: dict, config: RobustnessConfig) -> Path:
    """``out/report.md`` with the table and ``plots/robustness.png``."""
    from p2t.experiments.balance.plots import robustness_curves

    rows = metrics["curves"]
    chosen = metrics["chosen"]
    robustness_curves(rows, out / "plots" / "robustness.png")
    ratio = [c["fit_seconds"] / metrics["plain"]["fit_seconds"] for c in metrics["candidates"]]
    lines = [f"# Robust fitting ({config.experiment} experiment, {metrics['size']} demonstrations)", "",
             f"Plain: the ridge closed form (ridge {config.ridge:g}, l1 0). Robust: the closed form of the expected "
             f"loss under one uniformly placed occlusion rectangle and pixel noise (`p2t_torch.robust`), the "
             f"strength chosen on {config.validation} validation starts (mean success clean, occluded "
             f"{config.validation_area:.0%} and noisy σ={config.validation_std:g}): **occlusion area "
             f"{chosen['area']:g} in a {chosen['probability']:g} fraction of frames, noise σ={chosen['std']:g}**. "
             f"Test: {config.test} starts, scored as the sweep"
             + augmentation_note(config.experiment_config(), fits="both fits") + ".", "",
             "| condition | plain | robust | plain error median | robust error median |", "|---|---|---|---|---|"]
    for row in rows:
        plain, robust = row["plain"], row["robust"]
        lines.append(f"| {row['condition']} | {plain['successes']}/{plain['rollouts']} | "
                     f"{robust['successes']}/{robust['rollouts']} | {plain['error_median']:.3f} | "
                     f"{robust['error_median']:.3f} |")
    lines += ["", "Validation candidates (mean success over clean, occluded and noisy validation loops):", "",
              "| area | fraction of frames | σ | fit (s) | mean | " + " | ".join(
                  k for k in metrics["plain"]["validation"] if k != "mean_success") + " |",
              "|---|---|---|---|---|" + "---|" * (len(metrics["plain"]["validation"]) - 1)]
    for entry in [{"area": 0.0, "probability": 0.0, "std": 0.0, "fit_seconds": metrics["plain"]["fit_seconds"],
                   "validation": metrics["plain"]["validation"]}, *metrics["candidates"]]:
        validation = entry["validation"]
        lines.append(f"| {entry['area']:g} | {entry['probability']:g} | {entry['std']:g} | "
                     f"{entry['fit_seconds']:.2f} | "
                     f"{validation['mean_success']:.2f} | "
                     + " | ".join(f"{v:.2f}" for k, v in validation.items() if k != "mean_success") + " |")
    lines += ["", f"Robust fit time against the plain fit's: {min(ratio):.1f}–{max(ratio):.1f}×.", "",
              "![robustness](plots/robustness.png)", "",
              "Wall-clock: " + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["seconds"].items()) + "."]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def robustness_headline(metrics: dict) -> list[str]:
    lines = []
    for row in metrics["curves"]:
        plain, robust = row["plain"], row["robust"]
        lines.append(f"{row['condition']}: plain {plain['successes']}/{plain['rollouts']}, robust "
                     f"{robust['successes']}/{robust['rollouts']}")
    return lines


__all__ = ["RobustnessConfig", "conditions", "disturbance_models", "robustness_headline", "run_robustness",
           "write_robustness_report"]
