"""Policy latency on the CPU: the student (125x160 image in, torque out) against the LQG teacher's step.

One call of ``step`` for a batch of 1 and of 1,000 closed loops, for the student module, its exported
TorchScript file, and the teacher (Kalman update + LQR on two encoder readings). Median of repeated calls.

Run: ``python benchmarks/policy_latency.py``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch  # noqa: E402

from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import KoopmanObserver, LinearObserver, OutputFeedbackPolicy, TrackingPolicy  # noqa: E402
from p2t_torch.lifting import authors_lifting  # noqa: E402

SECTION = "## Policy latency (`benchmarks/policy_latency.py`)"
PIXELS = 125 * 160


def median_seconds(step, argument: torch.Tensor, repeats: int) -> float:
    for _ in range(min(repeats, 20)):
        step(argument)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        step(argument)
        times.append(time.perf_counter() - started)
    return sorted(times)[len(times) // 2]


def student(dtype: torch.dtype) -> OutputFeedbackPolicy:
    observer = LinearObserver(state_dim=4, obs_dim=PIXELS, input_dim=1).to(dtype)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for parameter in observer.parameters():
            parameter.copy_(0.01 * torch.randn(parameter.shape, generator=generator, dtype=dtype))
    gain = torch.tensor([[-1.0, 20.0, -2.0, 4.0]], dtype=dtype)
    return OutputFeedbackPolicy(observer, gain, limit=10.0)


def koopman_tracker(dtype: torch.dtype) -> TrackingPolicy:
    """The swing-up student: the authors' 48-dim Koopman observer on 20,000 pixels with a 75-step TVLQR
    reference, random parameters of realistic size (latency does not depend on the values)."""
    observer = KoopmanObserver(lifting=authors_lifting(), obs_dim=PIXELS, input_dim=1).to(dtype)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for parameter in observer.parameters():
            parameter.copy_(0.01 * torch.randn(parameter.shape, generator=generator, dtype=dtype))
    horizon = 75
    return TrackingPolicy(observer, states=torch.zeros(horizon + 1, 4, dtype=dtype),
                          controls=torch.zeros(horizon, 1, dtype=dtype), gains=torch.ones(horizon, 1, 4, dtype=dtype),
                          final_gain=torch.ones(1, 4, dtype=dtype), limit=10.0)


def main() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from p2t.envs.teachers import lqg_teacher

    rows = []
    for batch in (1, 1000):
        repeats = 2000 if batch == 1 else 100
        for dtype in (torch.float32, torch.float64):
            policy = student(dtype)
            images = torch.rand(batch, PIXELS, dtype=dtype)
            policy.reset(torch.zeros(batch, 4, dtype=dtype))
            with torch.no_grad():
                rows.append((f"student module ({str(dtype)[6:]})", batch, median_seconds(policy.step, images, repeats)))
            with tempfile.TemporaryDirectory() as folder:
                exported = torch.jit.load(str(policy.export(Path(folder) / "policy.pt")))
            exported.reset(torch.zeros(batch, 4, dtype=dtype))
            with torch.no_grad():
                rows.append((f"student exported TorchScript ({str(dtype)[6:]})", batch,
                             median_seconds(exported.step, images, repeats)))
        tracker = koopman_tracker(torch.float32)
        images = torch.rand(batch, PIXELS, dtype=torch.float32)
        tracker.reset(torch.zeros(batch, 4))
        with torch.no_grad():
            rows.append(("Koopman tracking student module (float32, 48 lifted)", batch,
                         median_seconds(tracker.step, images, repeats)))
        with tempfile.TemporaryDirectory() as folder:
            exported = torch.jit.load(str(tracker.export(Path(folder) / "tracking.pt")))
        exported.reset(torch.zeros(batch, 4))
        with torch.no_grad():
            rows.append(("Koopman tracking exported TorchScript (float32)", batch,
                         median_seconds(exported.step, images, repeats)))
        teacher = lqg_teacher()
        teacher.reset(torch.zeros(batch, 4, dtype=torch.float64))
        readings = torch.zeros(batch, 2, dtype=torch.float64)
        with torch.no_grad():
            rows.append(("teacher LQG (float64, 2 encoders)", batch, median_seconds(teacher.step, readings, repeats)))
    lines = [
             f"Run `python benchmarks/policy_latency.py` on {datetime.date.today().isoformat()}: {platform.machine()}, "
             f"{os.cpu_count()} cores, torch {torch.__version__} with {torch.get_num_threads()} threads. Student: "
             "unfolded `OutputFeedbackPolicy` (125x160 = 20,000 pixels, clipped torque); the swing-up student: "
             "`TrackingPolicy` on a `KoopmanObserver` with the authors' 48-dim lifting (a 75-step reference; the "
             "clock does not change the cost). One `step` call for the whole batch; median of repeated calls.", "",
             "| policy | batch | µs per call | µs per closed loop | time vs teacher (same batch) |",
             "|---|---|---|---|---|"]
    teacher_time = {batch: seconds for name, batch, seconds in rows if name.startswith("teacher")}
    for name, batch, seconds in rows:
        lines.append(f"| {name} | {batch} | {seconds * 1e6:,.1f} | {seconds * 1e6 / batch:,.2f} | "
                     f"{seconds / teacher_time[batch]:.2f}x |")
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
