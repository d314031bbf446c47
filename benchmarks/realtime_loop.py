"""The camera loop at 60 Hz and flat out: the paper-size policy with its preprocessing, per tick.

Frames: 600 raw camera frames (125 x 160) of a teacher's balance run, rendered once; a camera serves them from
memory, or OpenCV's ``VideoCapture`` decodes them from a PNG sequence (what a camera driver costs is its own). Policy:
the paper-size linear observer (20,000 pixels, 4 states, 1 input) in an ``OutputFeedbackPolicy``, as the Python
module and as its TorchScript deployment (``envs.deploy``). Preprocessing: the paper preset's (Gaussian blur
9x9, sigma 2) or the paper's hardware chain (blur 5x5 + Otsu). Each row: 600 ticks paced at 60 Hz (rate
achieved, latency percentiles, start jitter, overruns), then 600 ticks back to back (ticks a second).

Run: ``python benchmarks/realtime_loop.py``; writes its table into ``BENCHMARKS.md``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from p2t.envs.closed_loop import run_closed_loop  # noqa: E402
from p2t.envs.deploy import export_deployment, load_deployment  # noqa: E402
from p2t.envs.image_ops import hardware_preprocessing  # noqa: E402
from p2t.envs.pixel_cartpole import PixelCartPole  # noqa: E402
from p2t.envs.realtime import RealtimeLoop, VideoCamera  # noqa: E402
from p2t.envs.teachers import lqg_teacher  # noqa: E402
from p2t.experiments.balance.config import ExperimentConfig  # noqa: E402
from p2t.experiments.balance.pipeline import teacher_gain  # noqa: E402

from benchmarks.koopman_fit import cpu_facts  # noqa: E402
from benchmarks.markdown import publish  # noqa: E402
from p2t_torch import LinearObserver, OutputFeedbackPolicy  # noqa: E402

SECTION = "## The camera loop (`benchmarks/realtime_loop.py`)"
TICKS = 600


class MemoryCamera:
    """Serves recorded frames in order, from memory (no decoding)."""

    def __init__(self, frames: np.ndarray):
        self.frames, self.index = frames, 0

    def read(self):
        if self.index >= len(self.frames):
            return None
        self.index += 1
        return self.frames[self.index - 1]

    def close(self):
        pass


def paper_size_policy(env) -> OutputFeedbackPolicy:
    """A stable paper-size linear observer (``A = 0.9 I``, small dense ``L``): the work of a fitted one."""
    generator = torch.Generator().manual_seed(0)
    pixels = env.observation_shape[0] * env.observation_shape[1]
    observer = LinearObserver(state_dim=4, obs_dim=pixels, input_dim=1).double()
    with torch.no_grad():
        observer.A.copy_(0.9 * torch.eye(4, dtype=torch.float64))
        observer.L.copy_(1e-4 * torch.randn(4, pixels, generator=generator, dtype=torch.float64))
    return OutputFeedbackPolicy(observer, teacher_gain(env), limit=10.0)


def raw_frames(env) -> np.ndarray:
    """The camera's frames (before any image operation) of a teacher's 10 s balance run."""
    teacher = lqg_teacher(dt=env.dt, substeps=env.substeps)
    loop = run_closed_loop(teacher, np.array([[0.05, 0.05, 0.0, 0.0]]), [0], config=env, horizon=TICKS,
                           observe="encoders", stop_outside=False)
    frames = []
    with PixelCartPole(env) as cart:
        for state in loop.states[0]:
            cart.reset(state)
            frames.append(cart.renderer.render(cart.physics.data.ptr))
    return np.stack(frames)


def run_row(camera_factory, policy, preprocessing) -> tuple[dict, dict]:
    summaries = []
    for pace in (True, False):
        with camera_factory() as camera:
            loop = RealtimeLoop(camera, policy, lambda force: None, 60.0, preprocessing=preprocessing, pace=pace)
            summaries.append(loop.run(np.zeros(4), steps=TICKS).summary())
    return summaries[0], summaries[1]


class _Closing:
    def __init__(self, camera):
        self.camera = camera

    def __enter__(self):
        return self.camera

    def __exit__(self, *exc_info):
        self.camera.close()


def main() -> None:
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    env = ExperimentConfig.preset("paper").env_config()
    frames = raw_frames(env)
    policy = paper_size_policy(env)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        # OpenCV's video writers round a frame to an even size (125 rows come back as 124): a PNG sequence keeps it
        for index, frame in enumerate(frames):
            cv2.imwrite(str(Path(folder) / f"{index:06d}.png"), frame)
        video = Path(folder) / "%06d.png"
        deployed = load_deployment(export_deployment(policy, Path(folder) / "policy.pt", env))
        cameras = {"memory": lambda: _Closing(MemoryCamera(frames)), "PNG sequence": lambda: VideoCamera(video)}
        chains = {"blur 9x9 (paper preset)": tuple(env.image_ops), "blur 5x5 + Otsu (hardware)":
                  tuple(hardware_preprocessing())}
        cases = [("Python module", "memory", "blur 9x9 (paper preset)"),
                 ("TorchScript deployment", "memory", "blur 9x9 (paper preset)"),
                 ("TorchScript deployment", "memory", "blur 5x5 + Otsu (hardware)"),
                 ("TorchScript deployment", "PNG sequence", "blur 5x5 + Otsu (hardware)")]
        for acting, camera, chain in cases:
            chosen = policy if acting == "Python module" else deployed.policy
            paced, flat = run_row(cameras[camera], chosen, chains[chain])
            rows.append(f"| {acting} | {camera} | {chain} | {paced['achieved_hz']:.2f} | "
                        f"{paced['latency_ms_p50']:.3f} | {paced['latency_ms_p99']:.3f} | "
                        f"{paced['latency_ms_max']:.3f} | {paced['jitter_ms_p99']:.3f} | {paced['overruns']} | "
                        f"{flat['achieved_hz']:,.0f} | {flat['latency_ms_p99']:.3f} |")
            print(rows[-1], flush=True)
    lines = [f"`python benchmarks/realtime_loop.py` on {os.cpu_count()} cores ({torch.get_num_threads()} torch "
             f"threads, {cpu_facts()}): {TICKS} ticks a row, 125 x 160 camera frames, the paper-size linear "
             "observer (20,000 pixels). *Latency*: grab, preprocessing, policy step and actuator call of one tick "
             "(ms); *jitter*: how late a tick started against its schedule (ms); *flat out*: the same ticks back "
             "to back.", "",
             "| policy | camera | preprocessing | 60 Hz: achieved (Hz) | p50 (ms) | p99 (ms) | max (ms) | "
             "jitter p99 (ms) | overruns | flat out (ticks/s) | flat out p99 (ms) |",
             "|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    publish(SECTION, lines)


if __name__ == "__main__":
    main()
