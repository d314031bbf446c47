"""``p2t compare``: the closed-form linear observer against deep baselines, at equal data, on the sweep's starts.

Every student learns from the first ``size`` of the same stabilisation demonstrations (the sweep's data),
chooses its learning rate on the sweep's validation starts, and is scored on the sweep's test starts by
the sweep's scoring. Rows: success, error median, training wall-clock, parameters, the policy's latency
(one image, a batch of 1,000), the frames of data used, and (at the largest size) success under the
sweep's image disturbances.

Students: :data:`~p2t.experiments.compare.students.COMPARE_STUDENTS`, one registration each.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import yaml
from p2t.envs.closed_loop import run_closed_loops
from p2t.envs.image_ops import CameraShift, Occlusion, PixelNoise
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.pipeline import (
    collect_training_data,
    load_training_data,
    starts_and_seeds,
    teacher_gain,
)
from p2t.experiments.compare.config import CompareConfig
from p2t.experiments.compare.students import COMPARE_STUDENTS, StudentContext, Trained
from tqdm import tqdm

from p2t_torch.errors import OptionError

DISTURBANCES = (("occlusion 10%", (Occlusion(0.10),)), ("pixel noise σ=10", (PixelNoise(10.0),)),
                ("camera shift 2 px", (CameraShift(0, 2),)))
# The pixel-RL reference (a literature figure, not run here): DrQ-v2 needs on the order of 100,000 frames
# of dm-control cart-pole interaction to balance (Yarats et al. 2021).
PIXEL_RL_FRAMES = 100_000


def train_student(name: str, demos, size: int, config: CompareConfig, env, lr: float,
                  cache: dict | None = None, score=None) -> Trained:
    """Train student ``name`` (:data:`~p2t.experiments.compare.students.COMPARE_STUDENTS`) on the first ``size``
    demonstrations at learning rate ``lr``.

    ``cache`` is shared by the recipes of one run (each deep Koopman model's two controllers share a model).
    ``score(policy) -> float`` (validation success) checks the epochs when ``config.checkpoint_every > 0``."""
    student = COMPARE_STUDENTS[name]
    torch.manual_seed(config.seed)
    context = StudentContext(name=name, size=size, data=demos.select(range(size)), config=config, env=env,
                             gain=teacher_gain(env), score=score, cache={} if cache is None else cache)
    return student.recipe(context, lr)


def closed_loops(policy, experiment: ExperimentConfig, purpose: str, env=None) -> dict:
    env = env or experiment.env_config()
    count = experiment.test if purpose == "test" else experiment.validation
    starts, seeds = starts_and_seeds(experiment, purpose, count)
    with torch.no_grad():
        loops = run_closed_loops(policy, starts, seeds, config=env, horizon=experiment.test_horizon,
                                 observe="pixels", workers=experiment.workers)
    return loops.score.summary()


def latency(policy, pixels: int, batch: int, repeats: int) -> float:
    """Median seconds of one ``step`` on ``batch`` images (after a reset and a warm-up step)."""
    like = next(iter([*policy.parameters(), *policy.buffers()]))
    images = torch.rand(batch, pixels, dtype=like.dtype)
    policy.reset(torch.zeros(batch, 4, dtype=like.dtype))
    times = []
    with torch.no_grad():
        policy.step(images)
        for _ in range(repeats):
            started = time.perf_counter()
            policy.step(images)
            times.append(time.perf_counter() - started)
    return float(np.median(times))


def finished_rows(config: CompareConfig, out: Path) -> dict[tuple[int, str], dict]:
    """The rows an earlier run of the same ``config`` left in ``out/metrics.json``, by ``(size, student)``.

    Raises:
        OptionError: when ``out`` holds a comparison with other settings (the differing ones are named).
    """
    metrics, saved = out / "metrics.json", out / "compare.yaml"
    if not metrics.is_file():
        return {}
    if not saved.is_file():
        raise OptionError(f"resume: {out} has metrics.json but no compare.yaml to check its settings against")
    mine = dataclasses.asdict(config)
    theirs = yaml.safe_load(saved.read_text()) or {}
    differing = sorted(name for name in set(mine) | set(theirs) if mine.get(name) != theirs.get(name))
    if differing:
        raise OptionError(f"resume: {out} holds a comparison with other settings ({', '.join(differing)}); "
                          "give another --out, or leave out --resume to start it again")
    return {(row["size"], row["student"]): row for row in json.loads(metrics.read_text())["rows"]}


def run_compare(config: CompareConfig, out: Path, progress: bool = True, resume: bool = False) -> dict:
    """The whole comparison into ``out``; returns the metrics (also in ``out/metrics.json``, after every row).

    With ``resume``, the rows an interrupted run of the same settings left in ``out`` are kept and only the
    others are trained (:func:`finished_rows`). A deep Koopman model whose other controller's row was kept is
    trained again, from the same seed.
    """
    warnings.filterwarnings("ignore", module="pytorch_lightning")
    logging.getLogger("pytorch_lightning").setLevel(logging.WARNING)
    out.mkdir(parents=True, exist_ok=True)
    kept = finished_rows(config, out) if resume else {}
    config.save(out / "compare.yaml")
    experiment = config.experiment_config()
    env = experiment.env_config()
    path = Path("runs") / config.experiment / "data" / "train.npz"
    if path.is_file():
        demos = load_training_data(path, experiment)
        if len(demos) < max(config.sizes):
            demos = collect_training_data(experiment, out / "data" / "train.npz", progress=progress)
    else:
        demos = collect_training_data(experiment, out / "data" / "train.npz", progress=progress)
    pixels = env.observation_shape[0] * env.observation_shape[1]
    score = lambda policy: closed_loops(policy, experiment, "validation")["success_rate"]  # noqa: E731
    rows, cache = [], {}
    jobs = [(size, name) for size in config.sizes for name in config.students]
    for size, name in tqdm(jobs, desc="compare", unit="student", disable=not progress):
        if size > len(demos):
            raise OptionError(f"sizes: {size} demonstrations requested, the data hold {len(demos)}")
        if (size, name) in kept:
            rows.append(kept[size, name])
            metrics = _write(out, rows, len(jobs), config)
            continue
        candidates = [None] if COMPARE_STUDENTS[name].closed_form else list(config.lrs)
        best, best_validation, by_lr = None, -1.0, {}
        for lr in candidates:
            trained = train_student(name, demos, size, config, env, lr if lr is not None else 0.0, cache, score)
            validation = trained.validation
            if validation is None:
                validation = (closed_loops(trained.policy, experiment, "validation")["success_rate"]
                              if len(candidates) > 1 else 0.0)
            if len(candidates) > 1 or trained.validation is not None:
                by_lr[str(lr)] = validation
            if validation > best_validation:  # ties keep the first rate
                best, best_validation = trained, validation
        test = closed_loops(best.policy, experiment, "test")
        row = {"student": name, "size": size, "frames_of_data": size * int(demos.estimates.shape[1]),
               "lr": best.lr, "validation_by_lr": by_lr, "epoch": best.epoch,
               "validation_by_epoch": best.validation_by_epoch, "train_seconds": best.seconds,
               "parameters": best.parameters,
               "latency_one_ms": 1e3 * latency(best.policy, pixels, 1, 50),
               "latency_batch_ms": 1e3 * latency(best.policy, pixels, 1000, 3), "test": test}
        if config.robustness and size == max(config.sizes):
            row["robustness"] = {label: closed_loops(best.policy, experiment, "test",
                                                     env.replace(image_ops=ops + tuple(env.image_ops)))
                                 for label, ops in DISTURBANCES}
        rows.append(row)
        metrics = _write(out, rows, len(jobs), config)
    return metrics


def _write(out: Path, rows: list[dict], jobs: int, config: CompareConfig) -> dict:
    """``out/metrics.json`` and the report, after every row: a stopped run keeps them (and resumes from them)."""
    metrics = {"rows": rows, "pixel_rl_frames": PIXEL_RL_FRAMES, "test_starts": config.test,
               "experiment": config.experiment, "finished": len(rows) == jobs}
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    write_compare_report(out, metrics, config)
    return metrics


def size_axis(axis, sizes: list[int]) -> None:
    """Ticks at the demonstration ``sizes``; a log scale when they span 4× or more (10..150: doublings evenly)."""
    sizes = sorted(set(sizes))
    if sizes and sizes[-1] >= 4 * sizes[0]:
        axis.set_xscale("log")
        axis.minorticks_off()
    axis.set_xticks(sizes, [str(size) for size in sizes])


def write_compare_report(out: Path, metrics: dict, config: CompareConfig) -> Path:
    """``out/report.md``: the tables and the plots (success against demonstrations, latency against success, and
    bars of success under each disturbance when the rows were scored under them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = metrics["rows"]
    robust = [row for row in rows if "robustness" in row]
    labels = [label for label, _ in DISTURBANCES]
    (out / "plots").mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(1, 3 if robust else 2, figsize=(17 if robust else 11, 4))
    for name in dict.fromkeys(row["student"] for row in rows):
        mine = [row for row in rows if row["student"] == name]
        axes[0].plot([r["size"] for r in mine], [100 * r["test"]["success_rate"] for r in mine], "o-", label=name)
        axes[1].scatter([r["latency_one_ms"] for r in mine], [100 * r["test"]["success_rate"] for r in mine],
                        label=name)
    axes[0].set(xlabel="demonstrations", ylabel="test success (%)", title="success against data")
    size_axis(axes[0], [row["size"] for row in rows])
    axes[1].set(xlabel="policy latency, one image (ms)", ylabel="test success (%)", xscale="log",
                title="latency against success")
    axes[0].legend(fontsize=7)
    if robust:  # grouped bars: one group per student, one bar per condition
        width = 0.8 / (1 + len(labels))
        for k, condition in enumerate(["clean", *labels]):
            heights = [100 * (row["test"] if condition == "clean" else row["robustness"][condition])["success_rate"]
                       for row in robust]
            axes[2].bar(np.arange(len(robust)) + k * width, heights, width, label=condition)
        axes[2].set_xticks(np.arange(len(robust)) + 0.4 - width / 2, [row["student"] for row in robust],
                           rotation=35, ha="right", fontsize=7)
        axes[2].set(ylabel="test success (%)", ylim=(0, 105),
                    title=f"robustness at {robust[0]['size']} demonstrations")
        axes[2].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(out / "plots" / "compare.png", dpi=120)
    plt.close(figure)
    test = metrics["test_starts"]
    lines = [f"# Closed-form linear observer against deep baselines ({config.experiment} data)", "",
             f"Every student learns from the same demonstrations; learning rates chosen on {config.validation} "
             "validation starts" + (f" (and the epoch, checked every {config.checkpoint_every}; ties keep the "
                                    f"{config.epoch_ties} epoch)"
                                    if config.checkpoint_every else "") +
             f"; success over the same {test} test starts, scored as the sweep. "
             f"Pixel RL for reference (literature, not run): DrQ-v2 needs ~{metrics['pixel_rl_frames']:,} frames "
             "of interaction to balance dm-control's cart-pole.", "",
             "| student | demos | frames of data | success | error median | train (s) | parameters | "
             "latency 1 image (ms) | latency 1,000 (ms) | lr | epoch |", "|---|---|---|---|---|---|---|---|---|---|"
             "---|"]
    for row in rows:
        t = row["test"]
        lines.append(f"| {row['student']} | {row['size']} | {row['frames_of_data']:,} | "
                     f"{t['successes']}/{t['rollouts']} | {t['error_median']:.3f} | {row['train_seconds']:.1f} | "
                     f"{row['parameters']:,} | "
                     f"{row['latency_one_ms']:.3f} | {row['latency_batch_ms']:.2f} | {row['lr'] or '–'} | "
                     f"{row.get('epoch') or '–'} |")
    if robust:
        lines += ["", f"Success under image disturbances at {robust[0]['size']} demonstrations:", "",
                  "| student | clean | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
        for row in robust:
            cells = [f"{row['robustness'][label]['successes']}/{row['robustness'][label]['rollouts']}"
                     for label in labels]
            lines.append(f"| {row['student']} | {row['test']['successes']}/{row['test']['rollouts']} | "
                         + " | ".join(cells) + " |")
    lines += ["", "![success against data, latency against success" + (", robustness" if robust else "") +
              "](plots/compare.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


__all__ = ["COMPARE_STUDENTS", "CompareConfig", "DISTURBANCES", "finished_rows", "run_compare", "size_axis",
           "train_student", "write_compare_report"]
