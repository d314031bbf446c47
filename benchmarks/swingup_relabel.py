"""Swing-up from demonstrations alone: plain, relabelled and moved, propagated in the lifted space, and the deep
row, exactly hanging and from the box, two seeds.

Reads the run folders that ``p2t swingup`` wrote for ``koopman-authors`` and ``koopman-authors+relabel`` on 20
demonstrations (``--runs``, default :data:`RUNS`, copied from ``runs/`` without their data) and writes one
table into ``BENCHMARKS.md``. The runs (``--swing_excitation 1 --hold_excitation 1`` for the excited ones, the
``excited`` preset; ``--translate k`` for the moved ones)::

    p2t swingup --preset paper --students '[koopman-authors, koopman-authors+relabel]' --sizes '[20]' \\
        --seed 0|1 --start_noise 0|1 [--swing_excitation 1 --hold_excitation 1] [--relabel_draws 6] \\
        [--translate 2|4|6|8] [--size 10 --sizes '[10]'] --out runs/...
    p2t swingup --preset paper --students '[koopman-lifted, koopman-authors]' --seed 0|1 ...
    p2t swingup --preset paper --students '[koopman-lifted+relabel]' --translate 6 ...
    p2t swingup --preset paper --students '[keypoints-koopman]' --seed 0|1 --start_noise 0|1 ...
    python benchmarks/swingup_relabel.py
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
from benchmarks.markdown import publish  # noqa: E402
from p2t.experiments.swingup.run import SwingUpConfig  # noqa: E402
from p2t.experiments.swingup.report import demos_cell  # noqa: E402
# isort: on

SECTION = "## Swing-up from demonstrations alone, relabelled and moved (`benchmarks/swingup_relabel.py`)"
RUNS = ["results/swingup-paper-relabel", "results/swingup-paper-relabel-seed1", "results/swingup-excited-relabel",
        "results/swingup-excited-relabel-seed1", "results/swingup-excited-relabel6",
        "results/swingup-excited-relabel6-seed1", "results/swingup-excited-box-relabel",
        "results/swingup-excited-box-relabel-seed1",
        *(f"results/swingup-moved/{kind}-seed{seed}-{starts}" for starts in ("hanging", "box") for seed in (0, 1)
          for kind in ("plain", "moved4")),
        *(f"results/swingup-paper-relabel-moved{k}-seed{seed}{box}" for k in (2, 4, 6, 8) for box in ("", "-box")
          for seed in (0, 1)),
        *(f"results/swingup-excited-moved2-seed{seed}{box}" for box in ("", "-box") for seed in (0, 1)),
        *(f"results/swingup-paper-relabel-moved6-size10-seed{seed}" for seed in (0, 1)),
        "results/swingup-paper-relabel-moved6-converged-seed0",
        *(f"results/swingup-paper-lifted-seed{seed}" for seed in (0, 1)),
        *(f"results/swingup-paper-lifted-relabel-moved6-seed{seed}{box}" for box in ("", "-box") for seed in (0, 1)),
        *(f"results/swingup-paper-deep-seed{seed}{box}" for box in ("", "-box") for seed in (0, 1))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=Path, nargs="+", default=[Path(run) for run in RUNS])
    args = parser.parse_args()
    lines = ["`python benchmarks/swingup_relabel.py` on 2 cores (AMD EPYC, AVX2): the `paper` preset's settings, 20 "
             "demonstrations, no student rollouts in any fit; each run's own 100 test rollouts (the teacher's on "
             "the same starts). *relabelled*: the demonstrations plus copies of every transition from a perturbed "
             "estimate, labelled by the teacher's filter (`experiments/swingup/relabel.py`). *moved*: the "
             "demonstrations (and the relabelled copies) also moved along the rail by each whole number of pixels up "
             "to k either way (`translate: k`: frames shifted over the black background, `x` by the camera's metres "
             "per pixel). *excitation*: the teacher's white command noise (N) along the reference and in the hold "
             "while it demonstrates.", "",
             "| starts | excitation | seed | policy | demos | success | reached upright | tracking error median | "
             "fit (s) | parameters | run |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for run in args.runs:
        metrics = json.loads((run / "metrics.json").read_text())
        config = SwingUpConfig.load(run / "swingup.yaml")
        starts = "exactly hanging" if config.start_noise == 0 else f"hanging box ×{config.start_noise:g}"
        teacher = metrics["teacher"]["test"]
        excitation = f"{config.swing_excitation:g} / {config.hold_excitation:g}"
        setting = f"| {starts} | {excitation} | {config.seed} |"
        lines.append(f"{setting} teacher (EKF on encoders) | – | {teacher['successes']}/{teacher['rollouts']} |"
                     f" {teacher['reached_upright']} | {teacher['tracking_error_median']:.3f} "
                     f"| – | – | `{run}` |")
        for row in metrics["students"]:
            test = row["test"]
            success = f"**{test['successes']}/{test['rollouts']}**"
            lines.append(f"{setting} {row['student']} | {demos_cell(row)} | {success} |"
                         f" {test['reached_upright']} | {test['tracking_error_median']:.3f} | "
                         f"{row['fit_seconds']:.1f} | {row['parameters']:,} | `{run}` |")
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
