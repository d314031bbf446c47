"""What the symmetry copies cost a fit: the plain closed form against the same fit with mirrors, and with mirrors
and moves along the rail, side by side on the paper sweep's data.

Each case runs in its own subprocess (so the peak memory is the case's own), ``--repeats`` times; the table
gives the median wall-clock of ``fit_student`` (building the copies and the fit), the fit alone as the
observer reports it, the peak resident memory, and the ratios to the plain fit.

    python benchmarks/symmetry_fit_cost.py
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import torch  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import collect_training_data, fit_student, load_training_data, teacher_gain  # noqa: E402
# isort: on

SECTION = "## What the symmetry copies cost a fit (`benchmarks/symmetry_fit_cost.py`)"
CASES = ((False, 0), (True, 0), (False, 2), (True, 2))  # (mirror, translate)


def run_case(data: Path, size: int, mirror: bool, translate: int, repeats: int) -> dict:
    """In this process: ``repeats`` fits of one case; wall-clock, the observer's own fit seconds, peak memory."""
    config = ExperimentConfig.preset("paper")
    demos = load_training_data(data, config)
    gain = teacher_gain(config.env_config())
    walls, fits = [], []
    for _ in range(repeats):
        started = time.perf_counter()
        student = fit_student(demos, size=size, variant="none", l1=0.0, ridge=config.ridge, form=config.form,
                              gain=gain, mirror=mirror, translate=translate)
        walls.append(time.perf_counter() - started)
        fits.append(student.info["seconds"])
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"wall": statistics.median(walls), "fit": statistics.median(fits), "peak_gb": peak_kb / 2**20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", type=Path, default=Path("runs/paper/data/train.npz"))
    parser.add_argument("--case", help=argparse.SUPPRESS)  # "mirror,translate": run one case, print JSON
    args = parser.parse_args()
    if args.case:
        mirror, translate = args.case.split(",")
        print(json.dumps(run_case(args.data, args.size, mirror == "1", int(translate), args.repeats)))
        return
    collect_training_data(ExperimentConfig.preset("paper"), args.data)
    results = []
    for mirror, translate in CASES:
        command = [sys.executable, __file__, "--case", f"{int(mirror)},{translate}", "--size", str(args.size),
                   "--repeats", str(args.repeats), "--data", str(args.data)]
        output = subprocess.run(command, check=True, capture_output=True, text=True, env=os.environ).stdout
        results.append(((mirror, translate), json.loads(output.strip().splitlines()[-1])))
        print(results[-1], flush=True)
    plain = results[0][1]
    rows = []
    for (mirror, translate), result in results:
        copies = (2 if mirror else 1) * (2 * translate + 1)
        fitted_on = " + ".join(["demonstrations"] + (["mirrors"] if mirror else [])
                               + ([f"moves ±{translate} px"] if translate else []))
        rows.append(f"| {fitted_on} | {copies}× | {result['wall']:.1f} | {result['wall'] / plain['wall']:.1f}× | "
                    f"{result['fit']:.1f} | {result['fit'] / plain['fit']:.1f}× | {result['peak_gb']:.1f} |")
    lines = [f"Run `python benchmarks/symmetry_fit_cost.py` on {time.strftime('%Y-%m-%d')}: {platform.machine()}, "
             f"{os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads, CPU "
             f"capability {torch.backends.cpu.get_cpu_capability()}. The paper sweep's closed form (l1 0, ridge "
             f"1e-2) of its first {args.size} demonstrations; each case in its own process, the median of "
             f"{args.repeats} fits. *wall*: `fit_student`, building the copies and the fit; *fit*: the observer's "
             "own fit seconds; *peak*: the process's peak resident memory (the data loaded included).", "",
             "| fitted on | samples | wall (s) | vs plain | fit (s) | vs plain | peak (GB) |",
             "|---|---|---|---|---|---|---|", *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
