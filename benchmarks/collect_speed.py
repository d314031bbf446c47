"""Collection speed: LQG-teacher demonstrations (151 steps, 125x160 clean frames) with 1 and 2 workers.

Times :func:`~p2t.envs.collect.collect` end to end (worker start-up, rendering, teacher, atomic writes,
final file) for the same seeded initial states, and checks that both runs give identical data.

Run: ``python benchmarks/collect_speed.py [--trajectories 16]``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t.envs.collect import collect  # noqa: E402
from p2t.envs.initial_states import draw_initial_states  # noqa: E402
# isort: on

SECTION = "## Collection speed (`benchmarks/collect_speed.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trajectories", type=int, default=16)
    args = parser.parse_args()
    starts = draw_initial_states(args.trajectories, seed=0)
    rows, images = [], []
    with tempfile.TemporaryDirectory() as folder:
        for workers in (1, 2):
            started = time.perf_counter()
            demos = collect(Path(folder) / f"w{workers}.npz", starts, range(args.trajectories), workers=workers,
                            progress=False)
            seconds = time.perf_counter() - started
            images.append(demos.images)
            rows.append((workers, seconds, args.trajectories / seconds * 60, demos.images.size / seconds))
            print(rows[-1], flush=True)
    identical = all(np.array_equal(images[0], other) for other in images[1:])
    lines = [
             f"Run `python benchmarks/collect_speed.py --trajectories {args.trajectories}` on "
             f"{datetime.date.today().isoformat()}: {platform.machine()}, {os.cpu_count()} cores. 151-step LQG-teacher "
             "demonstrations at 60 Hz, 125x160 clean frames, written to one `.npz`; time from the call to the "
             f"final file, worker start-up included. Results identical across worker counts: {identical}.", "",
             "| workers | seconds | trajectories/minute | pixels/s | vs 1 worker |", "|---|---|---|---|---|"]
    for workers, seconds, per_minute, pixels in rows:
        lines.append(f"| {workers} | {seconds:.1f} | {per_minute:.0f} | {pixels:,.0f} | {rows[0][1] / seconds:.2f}x |")
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
