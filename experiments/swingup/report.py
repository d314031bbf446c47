"""Figures and the Markdown report of a swing-up run (see :mod:`p2t.experiments.swingup.run`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from p2t.envs.closed_loop import ClosedLoop  # noqa: E402
from p2t.envs.scoring import wrapped  # noqa: E402
from p2t.experiments.swingup.config import SwingUpConfig  # noqa: E402
from p2t.experiments.swingup.evaluation import evaluate  # noqa: E402


def continuous_angle(theta: np.ndarray, start: float = math.pi) -> np.ndarray:
    """Wrapped angles ``(T,)`` unwrapped along time, on the branch whose first value is nearest ``start``."""
    unwrapped = np.unwrap(theta)
    return unwrapped + 2 * math.pi * np.round((start - unwrapped[0]) / (2 * math.pi))


def fig5_plot(path: Path, dt: float, reference: np.ndarray, reference_controls: np.ndarray,
              rollouts: list[tuple[str, ClosedLoop, int]]) -> Path:
    """The paper's Fig. 5: cart position, pole angle and force against time, the reference beside the true
    state and the estimate, one column per ``(title, closed loop, rollout index)``."""
    figure, axes = plt.subplots(3, len(rollouts), figsize=(5 * len(rollouts), 7), squeeze=False, sharex=True)
    time_ref = np.arange(reference.shape[0]) * dt
    for column, (title, loop, index) in enumerate(rollouts):
        steps = int(loop.steps[index])
        t = np.arange(steps) * dt
        truth = loop.states[index, :steps]
        estimate = loop.estimates[index, :steps]
        angle = continuous_angle(truth[:, 1], reference[0, 1])
        panels = ((0, truth[:, 0], estimate[:, 0], reference[:, 0], "x (m)"),
                  (1, angle, estimate[:, 1], reference[:, 1], "θ (rad)"))
        for row, true_values, estimated, ref, label in panels:
            axis = axes[row, column]
            axis.plot(time_ref, ref, "k--", label="reference")
            axis.plot(t, true_values, label="true state")
            axis.plot(t, estimated, alpha=0.8, label="estimate")
            # a diverged estimate (it reaches 1e300) would flatten everything else: keep the true range in view
            low, high = min(ref.min(), true_values.min()), max(ref.max(), true_values.max())
            margin = 0.25 * (high - low) + 0.1
            axis.set(ylabel=label, ylim=(low - margin, high + margin))
            axis.grid(alpha=0.3)
        axes[0, column].set_title(title)
        axes[0, column].legend(fontsize=8)
        force = axes[2, column]
        force.plot(time_ref[:-1], reference_controls[:, 0], "k--", label="reference")
        force.plot(t[:-1], loop.forces[index, :steps - 1], label="commanded")
        force.set(xlabel="time (s)", ylabel="u (N)")
        force.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return path


def filmstrip(path: Path, images: np.ndarray, estimates: np.ndarray, truth: np.ndarray, dt: float,
              frames: int = 8) -> Path:
    """Camera frames ``(T, H, W)`` of one rollout at ``frames`` times, each titled with the true and estimated
    ``(x, θ)``, and the estimated pole drawn over it as a line from the estimated pivot (a marker, not a
    camera projection: the pivot's column follows the estimated x across the image's width)."""
    steps = len(images)
    chosen = np.linspace(0, steps - 1, frames).round().astype(int)
    figure, axes = plt.subplots(1, frames, figsize=(2.2 * frames, 2.4))
    height, width = images.shape[1:]
    for axis, k in zip(axes, chosen, strict=True):
        axis.imshow(images[k], cmap="gray", vmin=0, vmax=255)
        x, theta = estimates[k, 0], estimates[k, 1]
        centre = width / 2 + x / 4.0 * width  # dm-control's fixed camera sees about ±2 m across the width
        length = 0.3 * height
        pivot = 0.55 * height
        if math.isfinite(centre) and math.isfinite(theta):
            axis.plot([centre, centre + length * math.sin(theta)], [pivot, pivot - length * math.cos(theta)],
                      color="tab:red", linewidth=1.5)
        axis.set(xlim=(-0.5, width - 0.5), ylim=(height - 0.5, -0.5))  # a diverged estimate stays off the frame
        shown = (math.degrees(truth[k, 1]), math.degrees(wrapped(theta)))
        axis.set_title(f"t={k * dt:.1f}s\nθ {shown[0]:.0f}° / {shown[1]:.0f}°", fontsize=7)
        axis.axis("off")
    figure.suptitle("camera frames; true θ / estimated θ (red: estimated pole)", fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return path


def success_plot(path: Path, rows: list[dict], student: str, teacher_rate: float) -> Path:
    """Test success against the number of demonstrations for ``student``, the teacher's rate beside it."""
    mine = sorted((row for row in rows if row["student"] == student), key=lambda row: row["size"])
    figure, axis = plt.subplots(figsize=(5, 3.4))
    axis.plot([row["size"] for row in mine], [100 * row["test"]["success_rate"] for row in mine], "o-", label=student)
    axis.axhline(100 * teacher_rate, color="k", linestyle="--", label="teacher (encoders)")
    axis.set(xlabel="demonstrations", ylabel="test success (%)", ylim=(-5, 105), title="swing-up from pixels")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=80)
    plt.close(figure)
    return path


def swingup_plots(plots: Path, config, reference, teacher_loop: ClosedLoop, main_loop: ClosedLoop, policy,
                  rows: list[dict]) -> dict:
    """Fig. 5 for the main student's best and worst test rollouts (and the teacher's on the first start), its
    filmstrip (re-run with frames recorded: a rollout depends only on its start and seed), and the success
    plot. Returns the plot paths relative to the run folder."""

    dt = 1.0 / reference.rate
    score = main_loop.score
    order = np.lexsort((score.error, ~score.success))  # successes first, then by error
    best, worst = int(order[0]), int(order[-1])
    states, controls = reference.states.numpy(), reference.controls.numpy()
    student = config.students[0]
    fig5_plot(plots / "fig5.png", dt, states, controls,
              [(f"{student}: best test rollout (#{best})", main_loop, best),
               (f"{student}: worst test rollout (#{worst})", main_loop, worst),
               ("teacher (EKF on encoders), rollout #0", teacher_loop, 0)])
    recorded = evaluate(policy, config, reference, observe="pixels", indices=[worst], record_images=True)
    filmstrip(plots / "filmstrip.png", recorded.images[0, :int(recorded.steps[0])], recorded.estimates[0],
              recorded.states[0], dt)
    success_plot(plots / "success.png", rows, student, teacher_loop.score.success_rate)
    return {"fig5": "plots/fig5.png", "filmstrip": "plots/filmstrip.png", "success": "plots/success.png",
            "best": best, "worst": worst}


def demos_cell(row: dict) -> str:
    """A row's demonstrations: the swing-ups, the balance ones a ``+balance`` student adds, the student's
    own rollouts labelled by the teacher that a ``+dagger`` one adds, and the relabelled copies of a
    ``+relabel`` one (from the same demonstrations); then the copies moved along the rail, if any."""
    moved = f" (+ moved ±{row['translate']} px)" if row.get("translate") else ""
    return _demos(row) + moved


def _demos(row: dict) -> str:
    if row.get("relabel"):
        draws = row["relabel"]["draws"]
        return f"{row['size']} (+ {draws} relabelled cop{'y' if draws == 1 else 'ies'})"
    if row.get("dagger"):
        return f"{row['size']} + {row['dagger']['rollouts']} own rollouts ({row['dagger']['rounds']} rounds)"
    extra = row.get("demonstrations", row["size"]) - row["size"]
    return f"{row['size']}" + (f" + {extra} balance" if extra else "")


def _percent(summary: dict) -> str:
    return f"{100 * summary['success_rate']:.0f}% ({summary['successes']}/{summary['rollouts']})"


def swingup_headline(metrics: dict) -> list[str]:
    lines = [f"teacher (EKF on encoders): success {_percent(metrics['teacher']['test'])}"]
    for row in metrics["students"]:
        lines.append(f"{row['student']:<22} {row['size']:>3} demos: success {_percent(row['test'])}, "
                     f"tracking error median {row['test']['tracking_error_median']:.2f}")
    return lines


def rollouts_paragraph(metrics: dict) -> list[str]:
    """Where every rollout's start and seed are, which test rollouts each student lost, and how to rerun one."""
    if "rollouts" not in metrics:  # a run written before the starts were recorded
        return []
    lines = ["## Rollouts", "", "Every start and seed is in `metrics.json` (`rollouts`: the demonstrations' "
             "`train` starts and the `test` starts that every row shares; rollout `i` starts at `starts[i]` with "
             "the plant's seed `seeds[i]`). Test rollouts lost, by row:", ""]
    for row in metrics["students"]:
        lost = [i for i, ok in enumerate(row["success"]) if not ok]
        shown = ", ".join(map(str, lost[:30])) + (f", … ({len(lost)} in all)" if len(lost) > 30 else "")
        lines.append(f"- {row['student']} ({demos_cell(row)}): {shown or 'none'}")
    lines += ["", "One rollout alone, for a fitted `observer`: `evaluate(tracking_policy(observer, reference, "
              "FORCE_LIMIT), config, reference, observe=\"pixels\", indices=[i])` "
              "(`p2t.experiments.swingup.evaluation`)."]
    return lines


def write_swingup_report(out: Path) -> Path:
    """``report.md`` of a swing-up run from its ``metrics.json`` and ``swingup.yaml``."""

    metrics = json.loads((out / "metrics.json").read_text())
    config = SwingUpConfig.load(out / "swingup.yaml")
    env = config.env_config()
    reference = metrics["reference"]
    start = "exactly hanging at rest" if config.start_noise == 0 else f"hanging, perturbed ×{config.start_noise}"
    lines = ["# Pixel swing-up on dm-control's cart-pole", "",
             f"Teacher: iLQR reference from hanging to upright on the nominal model ({reference['steps']} steps at "
             f"{reference['rate']:g} Hz, |ū| ≤ {reference['planning_limit']:g} N, iLQR converged: "
             f"{reference['converged']}, cart within ±{reference['max_cart']:.2f} m), TVLQR along it and the LQR at "
             "upright, an EKF on the quantised encoders; plant: masses "
             f"×{env.mass_scale}, force noise {env.force_noise}; camera `{env.camera}` {env.height}x{env.width}. "
             f"Demonstrations: reference + {config.demo_hold} samples; students fitted in closed form (ridge "
             f"{config.ridge} on `L`, {config.ridge_dynamics} on the dynamics) and run with `TrackingPolicy` from "
             f"pixels alone. {config.test} test rollouts, {start}, of {reference['steps']} + {config.test_hold} "
             "steps; success: the last 30 states average within 2° of upright and l/2 of the centre, all within "
             "30°, and the cart never reached the rail's end (±1.8 m).", "",
             "| policy | demos | success | reached upright | tracking error median | time to upright median (s) | "
             "fit (s) | parameters |", "|---|---|---|---|---|---|---|---|"]
    teacher = metrics["teacher"]["test"]
    lines.append(f"| teacher (EKF on encoders) | – | {_percent(teacher)} | {teacher['reached_upright']} | "
                 f"{teacher['tracking_error_median']:.3f} | {teacher['time_to_upright_median']:.2f} | – | – |")
    for row in metrics["students"]:
        test = row["test"]
        lines.append(f"| {row['student']} | {demos_cell(row)} | {_percent(test)} | {test['reached_upright']} | "
                     f"{test['tracking_error_median']:.3f} | {test['time_to_upright_median']:.2f} | "
                     f"{row['fit_seconds']:.2f} | {row['parameters']:,} |")
    plots = metrics["plots"]
    lines += ["", "Reached upright: rollouts ever within 10° of upright (those that fail after it lost the pole "
              "while holding it). Tracking error: RMS of (x − x̄, θ − θ̄) along the reference; time to upright: "
              "first time within 10° after which the pole stays within 30° (median over the rollouts that get "
              "there).", "",
              "## Fig. 5: best and worst test rollouts of the first student, and the teacher", "",
              f"![fig5]({plots['fig5']})", "", "## Camera frames of the worst rollout", "",
              f"![filmstrip]({plots['filmstrip']})", "", "## Success against demonstrations", "",
              f"![success]({plots['success']})", "", *rollouts_paragraph(metrics), "",
              "Wall-clock: " + ", ".join(f"{k} {v:.0f} s" for k, v in metrics["seconds"].items()), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
