"""A comparison's trainings one after the other on all threads, against side by side in one-thread workers.

`p2t compare --preset main` restricted to a few learned students (default: behaviour cloning at seeds 0 and 1:
a five-rate search and one more seed, then the closed loops), run twice in one go on the same demonstrations:
``workers: 1`` (every training in this process on every thread, the closed loops in freshly spawned
processes) and ``workers: 2`` (the run's two one-thread worker processes, reused for every training and
closed loop). Wall-clock of each and their ratio; the rows' non-timing values must agree (to float
tolerance: the thread counts differ).

Run: ``python benchmarks/compare_workers.py``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import yaml  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402

SECTION = "## A comparison's trainings side by side (`benchmarks/compare_workers.py`)"


def run(students: list[str], seeds: list[int], workers: int, folder: Path) -> tuple[float, list[dict]]:
    """Seconds of ``p2t compare --preset main`` with these students, seeds and workers, and its rows."""
    settings = folder / f"settings-{workers}.yaml"
    settings.write_text(yaml.safe_dump({"students": students, "seeds": seeds, "workers": workers}))
    out = folder / f"run-{workers}"
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "p2t.experiments.cli", "compare", "--preset", "main", "--config",
                    str(settings), "--out", str(out), "--quiet"], check=True)
    return time.perf_counter() - started, json.loads((out / "metrics.json").read_text())["rows"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--students", nargs="+", default=["cloned-cnn"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        serial, one = run(args.students, args.seeds, 1, Path(folder))
        parallel, two = run(args.students, args.seeds, 2, Path(folder))
    agree = all(a["lr"] == b["lr"] and a["test"]["successes"] == b["test"]["successes"]
                and abs(a["held_out_error"] - b["held_out_error"]) <= 1e-3 * abs(a["held_out_error"])
                for a, b in zip(one, two, strict=True))
    searched = {row["student"]: row["search_seconds"] for row in one if row["seed"] == args.seeds[0]}
    searched_two = {row["student"]: row["search_seconds"] for row in two if row["seed"] == args.seeds[0]}
    lines = [f"Run {datetime.date.today()} on {platform.processor() or platform.machine()}, CPU, "
             f"`p2t compare --preset main` with `students: {args.students}`, `seeds: {args.seeds}` "
             "(a five-rate search and the other seeds per student, 30 closed-loop test starts a row), the same "
             "demonstrations, one run after the other.", "",
             "| | workers: 1 (one process, every thread) | workers: 2 (two one-thread processes) | ratio |",
             "|---|---|---|---|",
             f"| whole run (s) | {serial:.0f} | {parallel:.0f} | {parallel / serial:.2f} |"]
    for name in searched:
        lines.append(f"| {name}: rate search (s) | {searched[name]:.0f} | {searched_two[name]:.0f} | "
                     f"{searched_two[name] / searched[name]:.2f} |")
    lines += ["", f"Rows agree (rate, successes, held-out error to 0.1%): {'yes' if agree else 'NO'}."]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
