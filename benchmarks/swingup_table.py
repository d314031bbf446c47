"""The pixel swing-up experiment's results (success, tracking, fit cost, against demonstrations) into ``BENCHMARKS.md``.

Reads a run folder written by ``p2t swingup`` (default ``runs/swingup-paper``, the full-size run).

Run: ``p2t swingup --out runs/swingup-paper && python benchmarks/swingup_table.py --run runs/swingup-paper``.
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
from p2t.experiments.swingup.run import SwingUpConfig  # noqa: E402
from p2t.experiments.swingup.report import demos_cell  # noqa: E402
# isort: on

SECTION = "## Pixel swing-up (`p2t swingup`, `benchmarks/swingup_table.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, default=Path("runs/swingup-paper"))
    args = parser.parse_args()
    metrics = json.loads((args.run / "metrics.json").read_text())
    config = SwingUpConfig.load(args.run / "swingup.yaml")
    start = "exactly hanging at rest" if config.start_noise == 0 else f"the hanging box ×{config.start_noise}"
    lines = [f"Table written {datetime.date.today().isoformat()} from `{args.run}`: {config.test} test rollouts from "
             f"{start} (process noise and +5% masses), {config.seconds:g} s reference + {config.test_hold} steps "
             f"held; students fitted in closed form (ridge {config.ridge} on `L`) on demonstrations of the "
             f"reference + {config.demo_hold} samples. Target: ≥ 90/100 from 20 demonstrations.", "",
             "| policy | demos | success | reached upright | tracking error median | time to upright median (s) | "
             "fit (s) | evaluate (s) | parameters |", "|---|---|---|---|---|---|---|---|---|"]
    teacher = metrics["teacher"]["test"]
    lines.append(f"| teacher (EKF on encoders) | – | {100 * teacher['success_rate']:.0f}% ({teacher['successes']}/"
                 f"{teacher['rollouts']}) | {teacher['reached_upright']} | {teacher['tracking_error_median']:.3f} | "
                 f"{teacher['time_to_upright_median']:.2f} | – | – | – |")
    for row in metrics["students"]:
        test = row["test"]
        lines.append(f"| {row['student']} | {demos_cell(row)} | {100 * test['success_rate']:.0f}% ({test['successes']}/"
                     f"{test['rollouts']}) | {test['reached_upright']} | {test['tracking_error_median']:.3f} | "
                     f"{test['time_to_upright_median']:.2f} | {row['fit_seconds']:.2f} | "
                     f"{row['evaluate_seconds']:.0f} | {row['parameters']:,} |")
    lines += ["", "Wall-clock (2 cores; a phase near 0 s reused the plan or the data of an earlier run of the same "
              "settings): " + ", ".join(f"{phase} {seconds:.0f} s" for phase, seconds in metrics["seconds"].items())
              + "."]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
