"""``p2t run``: a deployment on a camera or a video through :class:`~p2t.envs.realtime.RealtimeLoop`.

Run folder::

    camera.yaml     the settings
    run.json        rate achieved, latency and jitter percentiles, overruns, why it stopped
    ticks.csv       per tick: start (s), latency (ms), torque and applied force (N)
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
from p2t.envs.deploy import load_deployment
from p2t.envs.image_ops import Resize
from p2t.envs.realtime import RealtimeLoop, VideoCamera
from p2t.experiments.camera.config import CameraRunConfig

from p2t_torch.errors import OptionError


def import_actuator(spec: str) -> Callable[[float], float | None]:
    """The callable ``module:function`` names (imported now, so a typo fails before the camera opens)."""
    module_name, _, name = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise OptionError(f"actuator: cannot import module {module_name!r} ({error})") from None
    actuator = getattr(module, name, None)
    if not callable(actuator):
        raise OptionError(f"actuator: module {module_name!r} has no callable {name!r}")
    return actuator


def run_camera(config: CameraRunConfig, out: Path) -> dict:
    """Run the deployment ``config.policy`` on the camera or video; writes the run folder; returns the summary."""
    if not config.policy:
        raise OptionError("policy: give the deployment file to run (--policy FILE; `p2t fit` writes "
                          "observers/<variant>_<size>.deploy.pt)")
    deployment = load_deployment(config.policy)
    state_dim = len(deployment.initial_estimate)
    start = deployment.initial_estimate if config.initial_estimate is None else np.asarray(config.initial_estimate)
    if start.shape != (state_dim,):
        raise OptionError(f"initial_estimate: expected {state_dim} numbers, found {config.initial_estimate!r}")
    actuator = import_actuator(config.actuator) if config.actuator else (lambda force: None)
    preprocessing = list(deployment.preprocessing)
    if config.resize:
        preprocessing.insert(0, Resize(*deployment.camera_shape))
    out.mkdir(parents=True, exist_ok=True)
    config.save(out / "camera.yaml")
    source = config.video if config.video is not None else config.camera
    with VideoCamera(source) as camera:
        loop = RealtimeLoop(camera, deployment.policy, actuator, config.rate_hz or deployment.rate_hz,
                            preprocessing=preprocessing, pace=config.pace)
        report = loop.run(start, steps=config.steps, duration=config.seconds)
    summary = {"policy": str(config.policy), "source": str(source), **report.summary()}
    (out / "run.json").write_text(json.dumps(summary, indent=2))
    rows = ["tick,start_s,latency_ms,torque_N,applied_N"]
    rows += [f"{k},{s:.6f},{1e3 * latency:.4f},{u:.9g},{a:.9g}" for k, (s, latency, u, a) in
             enumerate(zip(report.starts, report.latencies, report.torques, report.applied, strict=True))]
    (out / "ticks.csv").write_text("\n".join(rows) + "\n")
    return summary


__all__ = ["import_actuator", "run_camera"]
