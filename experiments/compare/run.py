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
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from p2t.envs.closed_loop import run_closed_loops
from p2t.envs.image_ops import CameraShift, Occlusion, PixelNoise
from p2t.envs.teachers import lqg_teacher
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.pipeline import (
    collect_training_data,
    load_training_data,
    starts_and_seeds,
)
from p2t.experiments.compare.config import CompareConfig
from p2t.experiments.compare.students import COMPARE_STUDENTS, Trained, held_out_split, train_student
from tqdm import tqdm

from p2t_torch.errors import DatasetError, OptionError

OCCLUSION = "occlusion 10%"
DISTURBANCES = ((OCCLUSION, (Occlusion(0.10),)), ("pixel noise σ=10", (PixelNoise(10.0),)),
                ("camera shift 2 px", (CameraShift(0, 2),)))
EXECUTION = ("accelerator", "devices", "workers")  # settings of where a comparison runs, not of what it measures
# The pixel-RL reference (a literature figure, not run here): DrQ-v2 needs on the order of 100,000 frames
# of dm-control cart-pole interaction to balance (Yarats et al. 2021).
PIXEL_RL_FRAMES = 100_000


def closed_loops(policy, experiment: ExperimentConfig, purpose: str = "test", env=None, pool=None) -> dict:
    env = env or experiment.env_config()
    count = experiment.test if purpose == "test" else experiment.validation
    starts, seeds = starts_and_seeds(experiment, purpose, count)
    with torch.no_grad():
        loops = run_closed_loops(policy, starts, seeds, config=env, horizon=experiment.test_horizon,
                                 observe="pixels", workers=experiment.workers, pool=pool)
    return {**loops.score.summary(), "success_by_rollout": loops.score.success.astype(bool).tolist()}


def occlusion_visibility(experiment: ExperimentConfig, env) -> list[float]:
    """The fraction of the pole each test rollout's first frame shows under :data:`DISTURBANCES`' occlusion
    (:func:`~p2t.envs.visibility.visible_pole_fractions`)."""
    from p2t.envs.visibility import visible_pole_fractions

    ops = dict(DISTURBANCES)[OCCLUSION]
    starts, seeds = starts_and_seeds(experiment, "test", experiment.test)
    return visible_pole_fractions(env.replace(image_ops=ops + tuple(env.image_ops)), starts, seeds).tolist()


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
    """The rows an earlier run of the same ``config`` left in ``out/metrics.json``, by ``(size, student, seed)``.
    Where it ran (:data:`EXECUTION`: a GPU, more workers) may differ: that changes no result beyond float noise.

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
    differing = sorted(name for name in (set(mine) | set(theirs)) - set(EXECUTION)
                       if mine.get(name) != theirs.get(name))
    if differing:
        raise OptionError(f"resume: {out} holds a comparison with other settings ({', '.join(differing)}); "
                          "give another --out, or leave out --resume to start it again")
    return {(row["size"], row["student"], row.get("seed", 0)): row for row in json.loads(metrics.read_text())["rows"]}


def run_compare(config: CompareConfig, out: Path, progress: bool = True, resume: bool = False) -> dict:
    """The whole comparison into ``out``; returns the metrics (also in ``out/metrics.json``, after every row).

    Rows are ``(size, student, seed)``: a closed form once per size, a learned student once per seed, its
    learning rate searched at the first seed (the lowest held-out error) and reused at the others. The rates of
    a search, and then the other seeds, train side by side in the run's worker processes
    (:class:`~p2t.experiments.compare.workers.CompareWorkers`). With ``resume``, the rows an interrupted run of
    the same settings left in ``out`` are kept and only the others are trained (:func:`finished_rows`); a deep
    Koopman model whose other controller's row was kept is trained again, from the same seed.
    """
    from p2t.experiments.compare.workers import CompareWorkers, quiet_lightning

    quiet_lightning()
    out.mkdir(parents=True, exist_ok=True)
    kept = finished_rows(config, out) if resume else {}
    config.save(out / "compare.yaml")
    experiment = config.experiment_config()
    env = experiment.env_config()
    path = Path("runs") / config.experiment / "data" / "train.npz"
    try:  # the sweep's demonstrations, when the same camera and teacher made enough of them
        demos = load_training_data(path, experiment) if path.is_file() else None
    except DatasetError:
        demos = None
    if demos is None or len(demos) < max(config.sizes):
        path = out / "data" / "train.npz"
        demos = collect_training_data(experiment, path, progress=progress)
    if max(config.sizes) > len(demos):
        raise OptionError(f"sizes: {max(config.sizes)} demonstrations requested, the data hold {len(demos)}")
    pixels = env.observation_shape[0] * env.observation_shape[1]
    seeds_of = {name: config.seeds[:1] if COMPARE_STUDENTS[name].closed_form else config.seeds
                for name in config.students}
    total = sum(len(seeds_of[name]) for name in config.students) * len(config.sizes)
    rows, cache, measured = [], {}, {}
    visibility = occlusion_visibility(experiment, env) if config.robustness else None
    workers = CompareWorkers(config, path, demos, env, experiment.workers if config.workers is None else config.workers)
    bar = tqdm(total=total, desc="compare", unit="row", disable=not progress)
    with workers, bar:
        for size in config.sizes:
            for name in config.students:
                closed = COMPARE_STUDENTS[name].closed_form
                done = {seed: kept[size, name, seed] for seed in seeds_of[name] if (size, name, seed) in kept}
                todo = [seed for seed in seeds_of[name] if seed not in done]
                results = {}
                if todo:
                    results = train_rows(workers, name, size, todo, config, cache,
                                         done[config.seed]["lr"] if config.seed in done else None)
                for seed in seeds_of[name]:
                    if seed in done:
                        rows.append(done[seed])
                    else:
                        best, by_lr, seconds = results[seed]
                        rows.append(student_row(best, by_lr, seconds, name, size, seed, closed, config, experiment, env,
                                                demos, pixels, workers, measured))
                    bar.update()
                    metrics = _write(out, rows, total, config, visibility)
    return metrics


def train_rows(workers, name: str, size: int, seeds: list[int], config: CompareConfig, cache: dict,
               lr: float | None) -> dict:
    """``{seed: (best Trained, held-out error by rate, seconds)}`` for student ``name`` at ``size``: a closed form
    once; a learned student at each of ``config.lrs`` for the first seed (unless ``lr`` was chosen already), then
    at the chosen rate for the others, every batch side by side in ``workers``."""
    from p2t.experiments.compare.workers import TrainingJob

    def run(jobs):
        jobs = [TrainingJob(name, size, seed, rate, {k: v for k, v in cache.items() if k[1:] == (size, seed, rate)})
                for seed, rate in jobs]
        started = time.perf_counter()
        outcomes = workers.train(jobs)
        for _, added in outcomes:
            cache.update(added)
        return [trained for trained, _ in outcomes], (time.perf_counter() - started) / max(len(jobs), 1)

    if COMPARE_STUDENTS[name].closed_form:
        (trained,), seconds = run([(seeds[0], 0.0)])
        return {seeds[0]: (trained, {}, seconds)}
    results, rest = {}, list(seeds)
    if lr is None:
        first = rest.pop(0)
        searched, seconds = run([(first, rate) for rate in config.lrs])
        best = min(searched, key=lambda trained: trained.error)  # ties keep the first rate
        results[first] = best, {str(t.lr): t.error for t in searched}, seconds * len(searched)
        lr = best.lr
    if rest:
        trained, seconds = run([(seed, lr) for seed in rest])
        results.update({seed: (t, {str(lr): t.error}, seconds) for seed, t in zip(rest, trained, strict=True)})
    return results


def student_row(best: Trained, by_lr: dict, seconds: float, name: str, size: int, seed: int, closed: bool,
                config: CompareConfig, experiment: ExperimentConfig, env, demos, pixels: int, workers,
                measured: dict) -> dict:
    """One row of the metrics: the trained student's held-out errors, curve, costs and closed-loop scores (its
    latency measured once per (size, student), at the first seed trained)."""
    if (size, name) not in measured:
        measured[size, name] = {"latency_one_ms": 1e3 * latency(best.policy, pixels, 1, 50),
                                "latency_batch_ms": 1e3 * latency(best.policy, pixels, 1000, 3)}
    row = {"student": name, "size": size, "seed": seed, "frames_of_data": size * int(demos.estimates.shape[1]),
           "closed_form": closed, "lr": best.lr, "error_by_lr": by_lr, "steps": None if closed else config.steps,
           "batch_size": None if closed else config.batch_size, "step": best.step,
           "held_out_error": best.error, "state_rmse": best.state_rmse, "command_rmse": best.command_rmse,
           "curve": best.curve, "train_seconds": best.seconds, "search_seconds": seconds,
           "parameters": best.parameters, **best.facts, **measured[size, name],
           "device": workers.describe(), "test": closed_loops(best.policy, experiment, pool=workers.pool)}
    if config.robustness and size == max(config.sizes) and seed == config.seed:
        row["robustness"] = {label: closed_loops(best.policy, experiment, "test",
                                                 env.replace(image_ops=ops + tuple(env.image_ops)), pool=workers.pool)
                             for label, ops in DISTURBANCES}
    return row


def experiment_env(config: CompareConfig):
    return config.experiment_config().env_config()


def _write(out: Path, rows: list[dict], jobs: int, config: CompareConfig,
           visibility: list[float] | None = None) -> dict:
    """``out/metrics.json`` and the report, after every row: a stopped run keeps them (and resumes from them).
    ``visibility``: the pole's visible fraction in each occluded test rollout's first frame."""
    metrics = {"rows": rows, "pixel_rl_frames": PIXEL_RL_FRAMES, "test_starts": config.test,
               "experiment": config.experiment, "finished": len(rows) == jobs, "pole_visible": visibility}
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


def _spread(values: list[float], scale: float = 100.0, digits: int = 0) -> str:
    """``mean`` of one value, ``mean ± std (min-max)`` of several (population std)."""
    values = [scale * v for v in values]
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return (f"{np.mean(values):.{digits}f} ± {np.std(values):.{digits}f} "
            f"({min(values):.{digits}f}–{max(values):.{digits}f})")


def _rmse_cells(row: dict) -> str:
    """Held-out teacher-forced RMSE: ``x`` mm, ``θ`` degrees, ``ẋ`` m/s, ``θ̇`` rad/s (or the command's, N)."""
    if row.get("state_rmse"):
        x, theta, rate, spin = row["state_rmse"]
        return f"{1e3 * x:.2f} mm, {np.degrees(theta):.3f}°, {rate:.3f}, {spin:.3f}"
    if row.get("command_rmse") is not None:
        return f"command {row['command_rmse']:.3f} N"
    return "–"


def write_compare_report(out: Path, metrics: dict, config: CompareConfig) -> Path:
    """``out/report.md``: a table per (size, student) over seeds, the held-out training curves, robustness, and
    the plots (success against demonstrations, training curves, success under each disturbance)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = metrics["rows"]
    robust = [row for row in rows if "robustness" in row]
    labels = [label for label, _ in DISTURBANCES]
    groups: dict[tuple[int, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["size"], row["student"]), []).append(row)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(1, 3 if robust else 2, figsize=(17 if robust else 11, 4))
    for name in dict.fromkeys(row["student"] for row in rows):
        mine = sorted((size, [r["test"]["success_rate"] for r in group]) for (size, student), group in groups.items()
                      if student == name)
        means = [100 * np.mean(rates) for _, rates in mine]
        axes[0].plot([size for size, _ in mine], means, "o-", label=name)
        curves = [r for r in rows if r["student"] == name and r["curve"] and r["seed"] == config.seed]
        if curves:
            last = max(curves, key=lambda r: r["size"])
            steps, errors = zip(*last["curve"], strict=True)
            axes[1].plot(steps, errors, "o-", label=f"{name} ({last['size']} demos, lr {last['lr']:g})")
    axes[0].set(xlabel="demonstrations", ylabel="test success (%, mean over seeds)", title="success against data")
    size_axis(axes[0], [row["size"] for row in rows])
    axes[0].legend(fontsize=7)
    axes[1].set(xlabel="optimizer step", ylabel="held-out error (Σ state MSE; cloning: command MSE)", yscale="log",
                title="training curves of the chosen rate")
    if axes[1].lines:
        axes[1].legend(fontsize=6)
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
    device = next((row.get("device") for row in rows if row.get("device")), "?")
    lines = [f"# Closed-form observers against deep baselines ({config.experiment} data)", "",
             f"Every student learns from the same demonstrations; {config.held_out:.0%} of them are held out. "
             f"Learned rows: {config.steps} AdamW steps of {config.batch_size} windows (weight decay "
             f"{config.weight_decay:g}, cosine decay), held-out state error checked every {config.check_every} "
             f"steps and the best step kept, the rate chosen among {', '.join(f'{lr:g}' for lr in config.lrs)} by "
             f"held-out error at seed {config.seed}, seeds {', '.join(map(str, config.seeds))}; device: {device}. "
             f"Closed forms fit every demonstration (their held-out error: a fit without the held-out ones). "
             f"Success over the same {test} test starts, scored as the sweep: one figure per seed, or mean ± std "
             f"(range) over seeds. Pixel RL for reference (literature, not run): DrQ-v2 needs "
             f"~{metrics['pixel_rl_frames']:,} frames of interaction to balance dm-control's cart-pole.", "",
             "| student | demos | success (%) | seeds | held-out RMSE (x, θ, ẋ, θ̇), first seed | error median | "
             "budget | lr | "
             "kept step | train (s) | parameters | latency 1 image (ms) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (size, name), group in groups.items():
        first = group[0]
        budget = "closed form" if first["closed_form"] else f"{first['steps']} × {first['batch_size']}"
        lr = "–" if first["lr"] is None else f"{first['lr']:g} of {len(first['error_by_lr']) or 1}"
        lines.append(f"| {name} | {size} | {_spread([r['test']['success_rate'] for r in group])} | {len(group)} | "
                     f"{_rmse_cells(first)} | {np.median([r['test']['error_median'] for r in group]):.3f} | "
                     f"{budget} | {lr} | {first['step'] if first['step'] is not None else '–'} | "
                     f"{np.mean([r['train_seconds'] for r in group]):.1f} | {first['parameters']:,} | "
                     f"{first['latency_one_ms']:.3f} |")
    koopman = [row for row in rows if "latent_eigenvalue_moduli" in row and row["seed"] == config.seed]
    if koopman:
        plant = torch.linalg.eigvals(lqg_teacher(dt=experiment_env(config).dt,
                                                 substeps=experiment_env(config).substeps).filter.A).abs()
        lines += ["", "Largest moduli of the deep Koopman models' latent eigenvalues, against the nominal plant "
                  f"linearised at upright ({', '.join(f'{v:.4f}' for v in plant.sort(descending=True).values)} a "
                  "step: one unstable mode and the cart's integrator):", ""]
        lines += [f"- {row['student']} at {row['size']}: "
                  + ", ".join(f"{v:.3f}" for v in row["latent_eigenvalue_moduli"]) for row in koopman]
    if robust:
        lines += ["", f"Success under image disturbances at {robust[0]['size']} demonstrations (seed {config.seed}):",
                  "", "| student | clean | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
        for row in robust:
            cells = [f"{row['robustness'][label]['successes']}/{row['robustness'][label]['rollouts']}"
                     for label in labels]
            lines.append(f"| {row['student']} | {row['test']['successes']}/{row['test']['rollouts']} | "
                         + " | ".join(cells) + " |")
    lines += occlusion_lines(robust, metrics.get("pole_visible"))
    lines += ["", "![success against data, training curves" + (", robustness" if robust else "") +
              "](plots/compare.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def occlusion_lines(robust: list[dict], visible: list[float] | None) -> list[str]:
    """The occluded rollouts' success split by how much of the pole their first frame shows (all, at least half,
    less): a hidden pole leaves nothing to read, so the groups say where an observer fails for lack of pixels."""
    from p2t.envs.visibility import VISIBILITY_GROUPS, visibility_groups

    scored = [row for row in robust if "success_by_rollout" in row["robustness"].get(OCCLUSION, {})]
    if not scored or visible is None:
        return []
    groups = visibility_groups(np.asarray(visible))
    lines = ["", f"Success under {OCCLUSION} by how much of the pole the first frame shows (rollouts per group):",
             "", "| student | " + " | ".join(f"{name} ({len(groups[name])})" for name in VISIBILITY_GROUPS) + " |",
             "|---|" + "---|" * len(VISIBILITY_GROUPS)]
    for row in scored:
        success = np.asarray(row["robustness"][OCCLUSION]["success_by_rollout"], dtype=bool)
        cells = [f"{int(success[groups[name]].sum())}/{len(groups[name])}" if len(groups[name]) else "–"
                 for name in VISIBILITY_GROUPS]
        lines.append(f"| {row['student']} | " + " | ".join(cells) + " |")
    return lines


__all__ = ["COMPARE_STUDENTS", "DISTURBANCES", "OCCLUSION", "CompareConfig", "finished_rows", "held_out_split",
           "occlusion_lines", "occlusion_visibility", "run_compare", "size_axis", "train_student",
           "write_compare_report"]
