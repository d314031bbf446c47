"""The short Markdown report of a run folder, and its headline numbers."""

from __future__ import annotations

from pathlib import Path

from p2t.experiments.balance.config import ExperimentConfig, augmentation_note
from p2t.experiments.sweep.run import load_metrics


def _percent(summary: dict) -> str:
    return f"{100 * summary['success_rate']:.0f}% ({summary['successes']}/{summary['rollouts']})"


def headline(metrics: dict) -> list[str]:
    """One line per (size, variant): test success and median error."""
    lines = []
    for row in metrics["sweep"]:
        test = row["test"]
        lines.append(f"{row['size']:>4} trajectories, {row['variant']:<8}: success {_percent(test)}, "
                     f"error median {test['error_median']:.3f}")
    return lines


def gain_reading_section(reading: dict, margin: float) -> list[str]:
    """Heat maps of the best and the sparsest candidates and where their gains sit (the paper's Fig. 4 reading)."""
    pixels = reading["pixels"]
    lines = [f"### Where the gains sit: the best candidate on validation and the sparsest within {margin:.0%} of it",
             "", f"Best: l1 {reading['best']['l1']:g}, {reading['best']['nonzeros']:,} non-zero gains; sparsest: "
             f"l1 {reading['sparsest']['l1']:g}, {reading['sparsest']['nonzeros']:,}.", "",
             "![dense heat maps](plots/heatmaps_dense.png)", "", "![sparse heat maps](plots/heatmaps_sparse.png)", "",
             f"Share of `Σ|L|` per row on the pixels the pole moves ({pixels['pole']:,}), those the cart moves "
             f"({pixels['cart']:,}) and the static ones ({pixels['static']:,}), from frames rendered across the "
             "demonstrations' range of `x` and `θ` (`p2t.experiments.balance.gain_reading`):", "",
             "| observer | row | pole | cart | static |", "|---|---|---|---|---|"]
    for name in ("best", "sparsest"):
        for row, shares in reading[name]["shares"].items():
            lines.append(f"| {name} (l1 {reading[name]['l1']:g}) | {row} | {shares['pole']:.0%} | {shares['cart']:.0%} "
                         f"| {shares['static']:.0%} |")
    return lines + [""]


def write_report(out: Path) -> Path:
    """``report.md`` from ``metrics.json`` and the plots of ``out``."""
    metrics = load_metrics(out)
    config = ExperimentConfig.load(out / "config.yaml")
    env = config.env_config()
    lines = ["# Pixels to torques on dm-control's cart-pole", "",
             f"Teacher: LQG on the nominal model (quantised encoders); plant: masses x{env.mass_scale}, force noise "
             f"{env.force_noise}; camera `{env.camera}`, {env.look} look, {env.height}x{env.width}; "
             f"{config.horizon}-sample demonstrations at {env.control_rate:g} Hz; student: `LinearObserver` "
             f"({config.form} form) on pixels alone, `u = -K x̂` clipped at ±10 N. Scoring as the paper: "
             f"{(config.test_horizon - 1) / env.control_rate:g} s rollouts stopped beyond |x| > 0.5 m or |θ| > 30°; "
             "success when the last 30 states average within l/2 and 2°. L1 weight chosen per cell on "
             f"{config.validation} validation starts (closed-loop success, then median error), from "
             f"{config.l1_grid}; scored on {config.test} other test starts; ridge {config.ridge} on `L`"
             + augmentation_note(config) + ".", "",
             "## Data efficiency", "", "![sweep](plots/sweep.png)", "",
             "| trajectories | variant | chosen l1 | validation | test success | error median [5%, 95%] | "
             "ρ(A-BK) | ‖A-BK‖₂ | predicted closed-loop ρ | ρ((I-LC)A) | non-zero L |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in metrics["sweep"]:
        test, analysis = row["test"], row["analysis"]
        band = f"{test['error_median']:.3f} [{test['error_p05']:.3f}, {test['error_p95']:.3f}]"
        lines.append(f"| {row['size']} | {row['variant']} | {row['l1']:g} | {_percent(row['validation'])} | "
                     f"{_percent(test)} | {band} | "
                     f"{row['spectral_radius']:.3f} | {row['spectral_norm']:.2f} | "
                     f"{analysis['closed_loop_radius']:.3f} | {analysis['error_radius']:.3f} | {row['nonzero_L']} |")
    if "teacher" in metrics:
        lines += ["", f"The teacher (LQG on the encoders) from the same test starts: {_percent(metrics['teacher'])}. "
                  f"{metrics['teacher_left_limits']} of the demonstrations left the paper's limits "
                  "(|x| > 0.5 m or |θ| > 30°); they are kept for the fit, since the teacher's estimates stay correct "
                  "labels where its control fails."]
    agreement = metrics["prediction"]
    lines += ["", f"Linear analysis (pixel model `y ≈ C x + c` fitted on the training images): the predicted "
              f"closed-loop radius < 1 agreed with a test success rate ≥ 50% in {agreement['agree']} of "
              f"{agreement['cells']} cells.", ""]
    best = metrics["best"]
    lines += [f"## The {best['variant']} observer at {best['size']} trajectories", "",
              "Rows of `L` as images (the cart-pole at rest outlined):", "", "![heat maps](plots/heatmaps.png)", "",
              "One test rollout: the camera's frame and the cart-pole drawn at the observer's estimate:", "",
              "![beliefs](plots/beliefs.png)", ""]
    if "gain_reading" in metrics:
        lines += gain_reading_section(metrics["gain_reading"], config.sparsity_margin)
    if "robustness" in metrics:
        lines += ["## Robustness", "", "| condition | test success | error median |", "|---|---|---|"]
        for entry in metrics["robustness"]:
            lines.append(f"| {entry['condition']} | {_percent(entry)} | {entry['error_median']:.3f} |")
        lines.append("")
    lines += ["## Wall-clock", "", "| phase | seconds |", "|---|---|"]
    for phase, seconds in metrics["seconds"].items():
        lines.append(f"| {phase} | {seconds:.0f} |")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
