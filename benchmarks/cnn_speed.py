"""The deep baselines' CNN on the CPU: the plain NCHW layout against channels-last, side by side.

`SmallCNN` (the encoder of every deep baseline in `p2t compare`) on 125x160 frames: one Adam training step on
a batch of 128 (1 frame: `cnn-linear`; 2 stacked frames: the others) and a forward pass on 1 and on 1,000
images, median of repeats, for both layouts with the same weights. The whole table is measured twice: on this
CPU as it is, and in a subprocess with oneDNN and MKL capped to AVX2 (what an AMD EPYC user has).

Run: ``python benchmarks/cnn_speed.py``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402

SECTION = "## The deep baselines' CNN: plain against channels-last (`benchmarks/cnn_speed.py`)"
HEIGHT, WIDTH = 125, 160
AVX2 = {"ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}


def median_seconds(call, repeats: int) -> float:
    call()
    call()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return sorted(times)[len(times) // 2]


def measure() -> list[dict]:
    """Every case on both layouts in this process: ``[{case, plain_ms, channels_last_ms}]``."""
    from p2t.models import SmallCNN

    rows = []
    for frames, label in ((1, "training step, batch 128, 1 frame"), (2, "training step, batch 128, 2 frames")):
        times = {}
        for channels_last in (False, True):
            torch.manual_seed(0)
            cnn = SmallCNN(height=HEIGHT, width=WIDTH, frames=frames, channels_last=channels_last)
            optimiser = torch.optim.Adam(cnn.parameters(), lr=1e-3)
            images = torch.rand(128, frames, HEIGHT, WIDTH)

            def step(cnn=cnn, optimiser=optimiser, images=images):
                optimiser.zero_grad()
                cnn(images).square().mean().backward()
                optimiser.step()
            times[channels_last] = median_seconds(step, 15)
        rows.append({"case": label, "plain_ms": 1e3 * times[False], "channels_last_ms": 1e3 * times[True]})
    for batch, repeats in ((1, 300), (1000, 7)):
        times = {}
        for channels_last in (False, True):
            torch.manual_seed(0)
            cnn = SmallCNN(height=HEIGHT, width=WIDTH, frames=2, channels_last=channels_last)
            images = torch.rand(batch, 2, HEIGHT, WIDTH)
            with torch.no_grad():
                times[channels_last] = median_seconds(lambda cnn=cnn, images=images: cnn(images), repeats)
        rows.append({"case": f"forward, {batch:,} image{'s' if batch > 1 else ''}, 2 frames",
                     "plain_ms": 1e3 * times[False], "channels_last_ms": 1e3 * times[True]})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--measure", action="store_true", help="print this process's measurements as JSON")
    arguments = parser.parse_args()
    if arguments.measure:
        print(json.dumps(measure()))
        return
    native = measure()
    capped = subprocess.run([sys.executable, __file__, "--measure"], env={**os.environ, **AVX2}, check=True,
                            capture_output=True, text=True).stdout
    capped = json.loads(capped.strip().splitlines()[-1])
    lines = [f"Run `python benchmarks/cnn_speed.py` on {datetime.date.today().isoformat()}: {platform.machine()}, "
             f"{os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads, CPU "
             f"capability {torch.backends.cpu.get_cpu_capability()}. `SmallCNN` (16-32-64 channels, 32 features) "
             f"on {HEIGHT}x{WIDTH} float32 frames, the same weights in both layouts; median ms per call. *AVX2*: the "
             "same cases in a subprocess with `ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2`.", "",
             "| case | CPU | plain NCHW (ms) | channels-last (ms) | speed-up |", "|---|---|---|---|---|"]
    for cpu, rows in (("as is", native), ("AVX2", capped)):
        for row in rows:
            lines.append(f"| {row['case']} | {cpu} | {row['plain_ms']:.2f} | {row['channels_last_ms']:.2f} | "
                         f"{row['plain_ms'] / row['channels_last_ms']:.2f}x |")
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
