"""The test suite's wall-clock against an earlier revision's, side by side in one run on this machine.

Each revision is checked out into a temporary git worktree and its whole suite run there with this checkout's
virtual environment (the worktree's own packages come first on ``sys.path``), the two alternating ``--repeats``
times so that both see the same machine state. Writes its table into BENCHMARKS.md.

    python benchmarks/suite_time.py --base 996ea50 [--head HEAD] [--repeats 1]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.markdown import publish  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def worktree(revision: str, folder: Path) -> str:
    """Check ``revision`` out into ``folder``; returns its short hash."""
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(folder), revision], check=True,
                   capture_output=True)
    return subprocess.run(["git", "-C", str(folder), "rev-parse", "--short", "HEAD"], check=True, capture_output=True,
                          text=True).stdout.strip()


def run_suite(folder: Path) -> tuple[float, str]:
    """Wall-clock seconds of the whole suite in ``folder`` and pytest's summary line."""
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("PYTHONPATH", None)
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-v"], cwd=folder, env=env,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - started
    lines = [line for line in done.stdout.splitlines() if re.search(r"\d+ (passed|failed)", line)]
    return seconds, (lines[-1].strip("= ") if lines else f"exit status {done.returncode}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, help="the earlier revision")
    parser.add_argument("--head", default="HEAD", help="the revision to compare (default: HEAD)")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    scratch = Path(tempfile.mkdtemp(prefix="p2t-suite-"))
    folders = {"base": scratch / "base", "head": scratch / "head"}
    try:
        names = {key: worktree(getattr(args, key), folder) for key, folder in folders.items()}
        times: dict[str, list[float]] = {"base": [], "head": []}
        summaries: dict[str, str] = {}
        for _ in range(args.repeats):
            for key in ("base", "head"):
                seconds, summaries[key] = run_suite(folders[key])
                times[key].append(seconds)
                print(f"{key} {names[key]}: {seconds:.0f} s ({summaries[key]})", flush=True)
    finally:
        for folder in folders.values():
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(folder)], capture_output=True)
        shutil.rmtree(scratch, ignore_errors=True)
    base, head = min(times["base"]), min(times["head"])
    lines = [f"Measured {datetime.date.today().isoformat()} on {cpu_model()}, {os.cpu_count()} cores, Python "
             f"{platform.python_version()}, `python benchmarks/suite_time.py --base {args.base} --repeats "
             f"{args.repeats}` (the fastest of the repeats, the two suites alternating):", "",
             "| revision | suite wall-clock | vs base | pytest |", "|---|---|---|---|",
             f"| {names['base']} (base) | {base:.0f} s | 1.00 | {summaries['base']} |",
             f"| {names['head']} | {head:.0f} s | {head / base:.2f} | {summaries['head']} |"]
    publish("## Test suite wall-clock against an earlier revision (`benchmarks/suite_time.py`)", lines)


if __name__ == "__main__":
    main()
