"""The pixels-to-torques sweep's results (success, error, certificates, wall-clock) into ``BENCHMARKS.md``.

Reads a run folder written by ``p2t sweep`` (default ``runs/paper``, the full-size sweep).

Run: ``p2t sweep --out runs/paper && python benchmarks/sweep_table.py --run runs/paper``.
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
from benchmarks.markdown import publish  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.config import augmentation_note  # noqa: E402
from p2t.experiments.sweep.run import load_metrics  # noqa: E402
# isort: on

SECTION = "## Pixels-to-torques sweep (`p2t sweep`, `benchmarks/sweep_table.py`)"
MIRRORED_SECTION = "## Pixels-to-torques sweep on mirrored demonstrations (`p2t sweep` with `mirror: true`)"


def section(config: ExperimentConfig) -> str:
    """The plain sweep, the mirrored one and a moved one each keep their own section."""
    if config.translate:
        mirrored = "mirrored and " if config.mirror else ""
        options = ("`mirror: true`, " if config.mirror else "") + f"`translate: {config.translate}`"
        return f"## Pixels-to-torques sweep on {mirrored}moved demonstrations (`p2t sweep` with {options})"
    return MIRRORED_SECTION if config.mirror else SECTION


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, default=Path("runs/paper"))
    args = parser.parse_args()
    metrics = load_metrics(args.run)
    config = ExperimentConfig.load(args.run / "config.yaml")
    lines = [
             f"Table written {datetime.date.today().isoformat()} from `{args.run}` (sizes {config.sizes}, "
             f"{config.validation} validation and {config.test} test starts, {config.form} observer, L1 from "
             f"{config.l1_grid} chosen on validation"
             + augmentation_note(config) + "). The paper's targets: ≥ 97% at 40 trajectories, 100% at 80.", "",
             "| trajectories | variant | chosen l1 | test success | error median [5%, 95%] | ρ(A-BK) | ‖A-BK‖₂ | "
             "predicted closed-loop ρ |", "|---|---|---|---|---|---|---|---|"]
    for row in metrics["sweep"]:
        test = row["test"]
        lines.append(f"| {row['size']} | {row['variant']} | {row['l1']:g} | {100 * test['success_rate']:.0f}% "
                     f"({test['successes']}/{test['rollouts']}) | {test['error_median']:.3f} "
                     f"[{test['error_p05']:.3f}, {test['error_p95']:.3f}] | {row['spectral_radius']:.3f} | "
                     f"{row['spectral_norm']:.2f} | {row['analysis']['closed_loop_radius']:.3f} |")
    if "robustness" in metrics:
        best = metrics["best"]
        lines += ["", f"Robustness of the {best['variant']} observer at {best['size']} trajectories:", "",
                  "| condition | test success | error median |", "|---|---|---|"]
        for entry in metrics["robustness"]:
            lines.append(f"| {entry['condition']} | {100 * entry['success_rate']:.0f}% "
                         f"({entry['successes']}/{entry['rollouts']}) | {entry['error_median']:.3f} |")
    lines += ["", "Wall-clock of the sweep (2 cores): " + ", ".join(
        f"{phase} {seconds / 60:.1f} min" for phase, seconds in metrics["seconds"].items()) + "."]
    publish(section(config), lines)


if __name__ == "__main__":
    main()
