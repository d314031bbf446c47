"""Render speed: our ``mujoco.Renderer`` path against dm-control's ``physics.render``, 125x160, one core.

Run: ``python benchmarks/render_speed.py``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "1")  # Mesa's llvmpipe: one rasteriser thread
os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # and one core for the whole process
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# isort: off
import numpy as np  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t.envs.rendering import CartPoleRenderer  # noqa: E402
from dm_control import suite  # noqa: E402
# isort: on

SECTION = "## Render speed (`benchmarks/render_speed.py`)"


def frames_per_second(render, physics, frames: int) -> float:
    rng = np.random.default_rng(0)
    states = rng.uniform([-1.0, -0.5], [1.0, 0.5], size=(frames, 2))
    render()  # warm up
    start = time.perf_counter()
    for position, angle in states:
        physics.named.data.qpos["slider"] = position
        physics.named.data.qpos["hinge_1"] = angle
        physics.forward()
        render()
    return frames / (time.perf_counter() - start)


def main() -> None:
    physics = suite.load("cartpole", "balance").physics
    height, width = 125, 160
    rows = []
    for look in ("clean", "default"):
        renderer = CartPoleRenderer(physics.model.ptr, height=height, width=width, look=look)
        ours = frames_per_second(lambda r=renderer: r.render(physics.data.ptr), physics, 2000)
        rows.append((f"ours (`mujoco.Renderer`, {look} look, greyscale uint8)", ours))
    theirs = frames_per_second(lambda: physics.render(height, width, camera_id="fixed"), physics, 200)
    rows.append(("dm-control `physics.render` (RGB)", theirs))
    lines = [
             f"Run `python benchmarks/render_speed.py` on {datetime.date.today().isoformat()}: {platform.machine()}, "
             f"pinned to one core, Mesa llvmpipe with one thread (`MUJOCO_GL=egl`), {height}x{width} frames from "
             "the fixed camera, random states (each set, `forward`, rendered).", "",
             "| renderer | frames/s | ms/frame | vs dm-control |", "|---|---|---|---|"]
    for label, rate in rows:
        lines.append(f"| {label} | {rate:,.0f} | {1e3 / rate:.2f} | {rate / theirs:.1f}x |")
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
