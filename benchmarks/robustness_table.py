"""The robust-fitting experiment's results (plain against robust, along the disturbance curves) into ``BENCHMARKS.md``.

Reads a run folder written by ``p2t robustness`` (default ``results/robustness-main``, the committed run).

Run: ``p2t robustness --preset main && python benchmarks/robustness_table.py --run runs/robustness-main``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
from benchmarks.markdown import publish  # noqa: E402
from p2t.experiments.robustness.run import RobustnessConfig  # noqa: E402
# isort: on

SECTION = "## Robust fitting under disturbances (`p2t robustness`, `benchmarks/robustness_table.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, default=Path("results/robustness-main"))
    args = parser.parse_args()
    metrics = json.loads((args.run / "metrics.json").read_text())
    config = RobustnessConfig.load(args.run / "config.yaml")
    chosen = metrics["chosen"]
    lines = [f"Table written {datetime.date.today().isoformat()} from `{args.run}` ({config.experiment} experiment): "
             f"{metrics['size']} demonstrations, {config.test} test starts scored as the sweep. Plain: the ridge "
             f"closed form. Robust: the closed form of the expected loss (`p2t_torch.robust`), chosen on "
             f"{config.validation} validation starts: occlusion area {chosen['area']:g} in a "
             f"{chosen['probability']:g} fraction of frames, noise σ {chosen['std']:g}.", "",
             "| condition | plain | robust |", "|---|---|---|"]
    for row in metrics["curves"]:
        plain, robust = row["plain"], row["robust"]
        lines.append(f"| {row['condition']} | {plain['successes']}/{plain['rollouts']} | "
                     f"{robust['successes']}/{robust['rollouts']} |")
    lines += ["", "Validation candidates (success rate on the validation starts: clean / occluded / noisy):", "",
              "| occlusion area | fraction of frames | noise σ | clean | occluded | noisy |",
              "|---|---|---|---|---|---|"]
    entries = [{"area": 0.0, "probability": 0.0, "std": 0.0, "validation": metrics["plain"]["validation"]},
               *metrics["candidates"]]
    for entry in entries:
        scores = [value for key, value in entry["validation"].items() if key != "mean_success"]
        lines.append(f"| {entry['area']:g} | {entry['probability']:g} | {entry['std']:g} | "
                     + " | ".join(f"{value:.2f}" for value in scores) + " |")
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
