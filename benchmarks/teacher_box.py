"""Which balance box does dm-control's LQG teacher hold under the paper's test?

For each scale of the paper's box (scaled to the 1 m pole), the teacher (LQG on the nominal model,
quantised encoders) runs 10 s rollouts on the true plant (+5% masses, force noise) from the box's 16
corners and from random draws, scored as the paper (stop beyond |x| > 0.5 m or |θ| > 30°; success when
the last 30 states average within l/2 and 2°). The largest scale passed everywhere is the default
(:data:`~p2t.envs.initial_states.BALANCE_SCALE`).

Run: ``python benchmarks/teacher_box.py [--draws 200]``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t.envs.closed_loop import run_closed_loop  # noqa: E402
from p2t.envs.initial_states import BALANCE_SCALE, balance_box, box_corners, draw_initial_states  # noqa: E402
from p2t.envs.pixel_cartpole import PixelCartPoleConfig  # noqa: E402
from p2t.envs.teachers import lqg_teacher  # noqa: E402
# isort: on

SECTION = "## Teacher initial box (`benchmarks/teacher_box.py`)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--draws", type=int, default=200)
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.75, 0.6, 0.5, 0.4])
    args = parser.parse_args()
    config = PixelCartPoleConfig()
    rows = []
    for scale in args.scales:
        started = time.perf_counter()
        starts = np.concatenate([box_corners(balance_box(scale)), draw_initial_states(args.draws, 0, scale=scale)])
        teacher = lqg_teacher(dt=config.dt, substeps=config.substeps)
        result = run_closed_loop(teacher, starts, range(len(starts)), config=config, observe="encoders")
        corners, draws = result.score.success[:16], result.score.success[16:]
        peak_x = float(np.abs(result.states[:, :, 0]).max())
        rows.append((scale, int(corners.sum()), int(draws.sum()), peak_x, time.perf_counter() - started))
        print(rows[-1], flush=True)
    half = balance_box(1.0)
    lines = [
             f"Run `python benchmarks/teacher_box.py --draws {args.draws}` on {datetime.date.today().isoformat()}. "
             "Paper's box at scale 1 for l = 1 m: "
             f"x ±{half[0]:.3f} m, θ ±{np.degrees(half[1]):.0f}°, ẋ ±{half[2]:.2f} m/s, "
             f"θ̇ ±{np.degrees(half[3]):.0f}°/s. "
             "Teacher: LQG on the nominal model from quantised encoders; plant +5% masses with force noise; "
             "10 s at 60 Hz, the paper's early stop and success test.", "",
             "| box scale | corners held (of 16) | random draws held | peak abs(x) (m) | seconds |",
             "|---|---|---|---|---|"]
    for scale, corners, draws, peak, seconds in rows:
        lines.append(f"| {scale:g} | {corners} | {draws} of {args.draws} | {peak:.2f} | {seconds:.0f} |")
    lines += ["", f"Default in `envs/initial_states.py`: `BALANCE_SCALE = {BALANCE_SCALE}`."]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
