"""A policy on a camera at a fixed rate: grab a frame, preprocess it, step the policy, drive the actuator.

One tick of :class:`RealtimeLoop` (``rate_hz`` ticks a second)::

    frame = camera.read()                         # uint8 (H, W) grey; None ends the stream
    y = preprocessing(frame)                      # the envs.image_ops chain the observer was fitted with
    u = policy.step(y) (or policy.step(sensors()))  # the exported policy; a teacher reads the encoders
    actuator(u)                                   # returns the force applied, or None

The first tick starts the policy (``u_0 = policy.reset(x̂_0)``) on the first frame, as the simulator's closed
loop does (:func:`~p2t.envs.closed_loop.run_closed_loop`): on the same frames the loop commands the same
torques. The loop keeps time with ``time.perf_counter``: a tick that ends after the next tick's start is an
*overrun* (counted, and the schedule restarts from there instead of bursting to catch up); start jitter,
rate and per-tick latency (grab to actuator return) are reported (:class:`LoopReport`). Ctrl-C, the end of a
video and any error stop the loop; the actuator is sent zero in every case.

Cameras: :class:`VideoCamera` (OpenCV ``VideoCapture``: a device index, a video file or an image sequence
``frames/%06d.png``; OpenCV's video writers round frames to an even size, so record odd-sized frames as an image
sequence, even-sized ones also as a lossless FFV1 video) and :class:`SimulatedCamera` (the cart-pole's renderer);
actuators: any callable ``force -> applied force or None``, and :class:`SimulatedActuator` (steps the simulated
cart-pole). A TorchScript policy profiles and optimises itself on its first calls (measured: one 34 ms tick at
60 Hz, an overrun): the loop makes ``warmup`` of them on the first frame before its clock starts, then resets it.
With ``record=True`` the report keeps every preprocessed frame: a teacher's run becomes
:class:`~p2t.envs.demonstrations.Demonstrations` (:func:`demonstrations_from`) that ``p2t fit`` reads.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
import torch
from p2t.envs.closed_loop import observation_batch, policy_dtype
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.image_ops import ImageOp, Pipeline
from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.validation import check_int, check_number

MAX_RATE_HZ = 100_000.0
SOURCE = "realtime loop"  # what a recorded run's demonstrations name as their source


class Camera(Protocol):
    """``read() -> uint8 (H, W)`` grey frame, or ``None`` once the stream has ended; ``close()``."""

    def read(self) -> np.ndarray | None: ...

    def close(self) -> None: ...


def grey(frame: np.ndarray) -> np.ndarray:
    """A camera frame as uint8 grey ``(H, W)``: OpenCV's BGR (or BGRA) through ITU-R 601 luma, grey as it is."""
    if frame.dtype != np.uint8:
        raise ShapeError(f"frame: expected uint8 pixels, found {frame.dtype}")
    if frame.ndim == 2:
        return frame
    if frame.ndim == 3 and frame.shape[2] in (3, 4):
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if frame.ndim == 3 and frame.shape[2] == 1:
        return frame[:, :, 0]
    raise ShapeError(f"frame: expected (H, W) grey or (H, W, 3) colour, found shape {frame.shape}")


class VideoCamera:
    """Frames from OpenCV's ``VideoCapture``: a device index (``0``), a video file, or an image sequence
    (``"frames/%06d.png"``, lossless). Colour frames are turned grey by :func:`grey`.

    Raises:
        OptionError: for a source that is neither an index >= 0 nor a path, or that OpenCV cannot open.
    """

    def __init__(self, source: int | str | Path):
        if isinstance(source, bool) or not isinstance(source, int | str | Path):
            raise OptionError(f"source: expected a camera index or a video path, found {source!r}")
        if isinstance(source, int):
            check_int(source, "source", low=0)
        elif "%" not in str(source) and not Path(source).is_file():
            raise OptionError(f"source: no such video file {str(source)!r}")
        self.source = source
        self.capture = cv2.VideoCapture(source if isinstance(source, int) else str(source))
        if not self.capture.isOpened():
            self.capture.release()
            what = f"camera {source}" if isinstance(source, int) else f"video {str(source)!r}"
            raise OptionError(f"source: OpenCV cannot open {what}")

    @property
    def fps(self) -> float:
        """The rate the source reports (0 where it reports none)."""
        return float(self.capture.get(cv2.CAP_PROP_FPS) or 0.0)

    def read(self) -> np.ndarray | None:
        ok, frame = self.capture.read()
        return grey(frame) if ok else None

    def close(self) -> None:
        self.capture.release()

    def __enter__(self) -> VideoCamera:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


class SimulatedCamera:
    """The simulated cart-pole's camera: its renderer's raw frame of the current state (before any image op)."""

    def __init__(self, env: PixelCartPole):
        if not isinstance(env, PixelCartPole):
            raise OptionError(f"env: expected a PixelCartPole, found {type(env).__name__}")
        self.env = env

    def read(self) -> np.ndarray:
        return self.env.renderer.render(self.env.physics.data.ptr)

    def close(self) -> None:
        pass


class SimulatedActuator:
    """Drives the simulated cart-pole: holds the force for one control period (``env.step``); returns what was
    applied (the motor's limit and the process noise included)."""

    def __init__(self, env: PixelCartPole):
        if not isinstance(env, PixelCartPole):
            raise OptionError(f"env: expected a PixelCartPole, found {type(env).__name__}")
        self.env = env
        self.started = False

    def __call__(self, force: float) -> float:
        if not self.started and self.env.episodes == 0:
            raise OptionError("env: reset the cart-pole to its start before the loop drives it")
        self.started = True
        self.env.step(force, render=False)
        return self.env.applied_force


@dataclass
class LoopReport:
    """What a run of :class:`RealtimeLoop` did, ``T`` ticks.

    ``torques (T,)`` commanded (``u_0`` from the reset on the first frame, then one per tick), ``applied (T,)``
    what the actuator reported (the command where it reports nothing), ``estimates (T, n)`` the policy's
    (NaN where it keeps none), ``frames (T, H, W)`` the preprocessed frames (with ``record``), ``starts (T,)``
    each tick's start and ``latencies (T,)`` its grab-to-actuator time (s), ``scheduled (T,)`` when it was
    due, ``overruns`` the ticks that ended after the next tick was due, ``stopped``: ``"steps"``,
    ``"duration"``, ``"end of stream"`` or ``"interrupted"``.
    """

    torques: np.ndarray
    applied: np.ndarray
    estimates: np.ndarray
    starts: np.ndarray
    scheduled: np.ndarray
    latencies: np.ndarray
    overruns: np.ndarray
    rate_hz: float
    stopped: str
    frames: np.ndarray | None = None
    paced: bool = True

    def __len__(self) -> int:
        return len(self.torques)

    def summary(self) -> dict:
        """Rate achieved, latency and start-jitter percentiles (ms), overruns: plain numbers for a report."""
        ticks = len(self)
        span = float(self.starts[-1] - self.starts[0]) if ticks > 1 else 0.0
        jitter = np.abs(self.starts - self.scheduled) * 1e3
        on_time = np.ones(ticks, dtype=bool)
        on_time[np.minimum(self.overruns + 1, ticks - 1)] = ticks <= 1  # a tick after an overrun starts late
        latency = self.latencies * 1e3
        return {"ticks": ticks, "rate_hz": self.rate_hz, "achieved_hz": (ticks - 1) / span if span > 0 else 0.0,
                "latency_ms_p50": float(np.percentile(latency, 50)) if ticks else math.nan,
                "latency_ms_p99": float(np.percentile(latency, 99)) if ticks else math.nan,
                "latency_ms_max": float(latency.max()) if ticks else math.nan,
                "jitter_ms_p99": float(np.percentile(jitter[on_time], 99)) if on_time.any() else math.nan,
                "overruns": int(len(self.overruns)), "stopped": self.stopped, "paced": self.paced}


@dataclass
class RealtimeLoop:
    """``camera -> preprocessing -> policy -> actuator`` at ``rate_hz`` (see the module).

    Args:
        camera: a :class:`Camera`.
        policy: ``reset(x0 (1, n)) -> u (1, m)``, ``step(observation (1, ·)) -> u (1, m)``: an
            :class:`~p2t_torch.OutputFeedbackPolicy`, its TorchScript export, or a teacher (with ``sensors``).
        actuator: ``actuator(force) -> applied force or None``.
        rate_hz: ticks per second.
        preprocessing: the image operations the observer was fitted with (:mod:`p2t.envs.image_ops`), applied to
            every frame before the policy sees it (flattened row-major, as intensities in ``[0, 1]``).
        sensors: ``sensors() -> (k,)`` numbers the policy reads instead of the frame (a teacher on its encoders);
            the frames are still grabbed, preprocessed and, with ``record``, kept.
        record: keep every preprocessed frame in the report.
        pace: keep the rate (sleep to each tick); ``False`` runs ticks back to back (a replay, a benchmark).
        image_seed: seeds any random image operation (an episode of the :class:`~p2t.envs.image_ops.Pipeline`).
        warmup: steps a TorchScript policy makes on the first frame before the clock starts (then it is reset).
    """

    camera: Camera
    policy: object
    actuator: Callable[[float], float | None]
    rate_hz: float
    preprocessing: Sequence[ImageOp] = ()
    sensors: Callable[[], np.ndarray] | None = None
    record: bool = False
    pace: bool = True
    image_seed: int = 0
    warmup: int = 3
    clock: Callable[[], float] = field(default=time.perf_counter, repr=False)
    sleep: Callable[[float], None] = field(default=time.sleep, repr=False)

    def __post_init__(self):
        if not callable(getattr(self.camera, "read", None)):
            raise OptionError(f"camera: expected an object with read() -> frame, found {type(self.camera).__name__}")
        if not (callable(getattr(self.policy, "reset", None)) and callable(getattr(self.policy, "step", None))):
            raise OptionError(f"policy: expected an object with reset(x0) and step(observation), found "
                              f"{type(self.policy).__name__}")
        if not callable(self.actuator):
            raise OptionError(f"actuator: expected a callable force -> applied force, found "
                              f"{type(self.actuator).__name__}")
        if self.sensors is not None and not callable(self.sensors):
            raise OptionError(f"sensors: expected a callable returning the readings, found "
                              f"{type(self.sensors).__name__}")
        self.rate_hz = check_number(self.rate_hz, "rate_hz", low=0.0, strict=True)
        if self.rate_hz > MAX_RATE_HZ:
            raise OptionError(f"rate_hz: expected at most {MAX_RATE_HZ:g} ticks a second, found {self.rate_hz:g}")
        check_int(self.warmup, "warmup", low=0)
        self.pipeline = Pipeline(list(self.preprocessing), seed=self.image_seed)
        self.dtype = policy_dtype(self.policy)

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def _observe(self, frame: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
        seen = self.pipeline(frame)
        if self.sensors is not None:
            readings = np.asarray(self.sensors(), dtype=np.float64).reshape(1, -1)
            return torch.from_numpy(readings).to(self.dtype), seen
        return observation_batch([seen], "pixels", self.dtype), seen

    def _warm_up(self, x0: torch.Tensor, frame: np.ndarray) -> None:
        """``warmup`` steps of a TorchScript policy on the first frame (its profiling runs); the tick resets it."""
        if isinstance(self.policy, torch.jit.ScriptModule) and self.warmup:
            seen = copy.deepcopy(self.pipeline)(frame)  # a copy: random image operations draw as if it never ran
            observation = observation_batch([seen], "pixels", self.dtype) if self.sensors is None else (
                torch.from_numpy(np.asarray(self.sensors(), dtype=np.float64).reshape(1, -1)).to(self.dtype))
            self.policy.reset(x0.to(self.dtype))
            for _ in range(self.warmup):
                self.policy.step(observation)

    def _check_first(self, frame: np.ndarray | None) -> np.ndarray:
        if frame is None:
            raise OptionError("camera: gave no frame at all (an empty video, or a camera that is not streaming)")
        frame = grey(np.asarray(frame))
        self.pipeline.reset(0, frame.shape)
        expected = getattr(self.policy, "frame_dim", None)
        shape = self.pipeline.output_shape(frame.shape)
        if self.sensors is None and expected is not None and shape[0] * shape[1] != int(expected):
            raise ShapeError(f"camera: its {frame.shape[0]}x{frame.shape[1]} frames give {shape[0]}x{shape[1]} = "
                             f"{shape[0] * shape[1]} pixels after preprocessing; the policy reads {int(expected)} "
                             "(add a Crop or Resize to the preprocessing)")
        return frame

    def run(self, initial_estimate, steps: int | None = None, duration: float | None = None) -> LoopReport:
        """Run from ``x̂_0 = initial_estimate`` (``(n,)``) for ``steps`` ticks and/or ``duration`` seconds (the
        first reached; neither: until the stream ends or Ctrl-C). Returns the :class:`LoopReport`."""
        x0 = torch.as_tensor(np.asarray(initial_estimate, dtype=np.float64)).reshape(1, -1)
        if not bool(torch.isfinite(x0).all()):
            raise OptionError(f"initial_estimate: expected finite numbers, found {x0.flatten().tolist()}")
        if steps is not None:
            check_int(steps, "steps", low=1)
        if duration is not None:
            check_number(duration, "duration", low=0.0, strict=True)
        torques, applied, estimates, starts, scheduled, latencies, overruns, frames = [], [], [], [], [], [], [], []
        stopped = "steps"
        clock, period = self.clock, self.period
        anchor = began = tick = 0
        try:
            first = self._check_first(self.camera.read())  # grabbed, checked and warmed up on before the clock starts
            self._warm_up(x0, first)
            anchor = began = clock()
            while True:
                due = anchor + tick * period
                if self.pace:
                    wait = due - clock()
                    if wait > 0:
                        self.sleep(wait)
                started = clock()
                frame = first if tick == 0 else self.camera.read()
                if frame is None:
                    stopped = "end of stream"
                    break
                else:
                    frame = grey(np.asarray(frame))
                observation, seen = self._observe(frame)
                if tick == 0:
                    command = self.policy.reset(x0.to(self.dtype))
                else:
                    command = self.policy.step(observation)
                force = float(command.detach().reshape(-1)[0])
                if not math.isfinite(force):
                    raise OptionError(f"policy: commanded {force} at tick {tick} (a diverged estimate); the "
                                      "actuator was sent zero")
                reported = self.actuator(force)
                ended = clock()
                torques.append(force)
                applied.append(force if reported is None else float(reported))
                estimate = getattr(self.policy, "estimate", None)
                estimates.append(estimate.detach().to(torch.float64).reshape(-1).numpy().copy()
                                 if isinstance(estimate, torch.Tensor) else np.full(x0.shape[1], np.nan))
                starts.append(started - began)
                scheduled.append(due - began)
                latencies.append(ended - started)
                if self.record:
                    frames.append(seen.copy())
                tick += 1
                if self.pace and ended > anchor + tick * period:  # ran into the next tick: restart the schedule
                    overruns.append(tick - 1)
                    anchor = ended - tick * period
                if steps is not None and tick >= steps:
                    break
                if duration is not None and ended - began >= duration:
                    stopped = "duration"
                    break
        except KeyboardInterrupt:
            stopped = "interrupted"
        finally:
            self.actuator(0.0)
        return LoopReport(torques=np.array(torques), applied=np.array(applied),
                          estimates=np.array(estimates).reshape(len(torques), x0.shape[1]),
                          starts=np.array(starts), scheduled=np.array(scheduled), latencies=np.array(latencies),
                          overruns=np.array(overruns, dtype=int), rate_hz=self.rate_hz, stopped=stopped,
                          frames=np.stack(frames) if self.record and frames else None, paced=self.pace)


def demonstrations_from(reports: Sequence[LoopReport], config: PixelCartPoleConfig, teacher: str,
                        force_limit: float = 10.0) -> Demonstrations:
    """Recorded teacher runs (``record=True``, the policy a teacher on ``sensors``) as demonstrations that
    ``p2t fit`` reads: ``T`` the shortest run's ticks, the teacher's estimates (also as ``true_states``: a
    hardware log has no ground truth), the commands between frames, the forces the actuator reported.

    Args:
        config: the camera settings the frames match (their size after preprocessing is checked).
        teacher: what demonstrated (:attr:`~p2t.envs.teachers.LQGRecipe.identity`), checked by ``p2t fit``.
    """
    if not reports or any(not isinstance(r, LoopReport) or r.frames is None for r in reports):
        raise OptionError("reports: expected recorded loop reports (RealtimeLoop(..., record=True).run(...))")
    horizon = min(len(r) for r in reports)
    if horizon < 2:
        raise OptionError(f"reports: the shortest run has {horizon} tick(s); a demonstration needs at least 2")
    if any(np.isnan(r.estimates).any() for r in reports):
        raise OptionError("reports: a run without the policy's estimates (record a teacher that keeps one)")
    shape = tuple(reports[0].frames.shape[1:])
    if shape != tuple(config.observation_shape):
        raise ShapeError(f"reports: frames of {shape[0]}x{shape[1]}; the camera settings give "
                         f"{config.observation_shape[0]}x{config.observation_shape[1]}")
    commanded = np.stack([r.torques[:horizon - 1] for r in reports])[:, :, None]
    estimates = np.stack([r.estimates[:horizon] for r in reports])
    return Demonstrations(estimates=estimates, true_states=estimates.copy(), commanded=commanded,
                          applied=np.stack([r.applied[:horizon - 1] for r in reports])[:, :, None],
                          saturated=np.abs(commanded[:, :, 0]) > force_limit,
                          images=np.stack([r.frames[:horizon] for r in reports]),
                          seeds=np.arange(len(reports)),
                          config={"env": config.to_dict(), "teacher": teacher, "source": SOURCE,
                                  "rate_hz": reports[0].rate_hz})


__all__ = ["SOURCE", "Camera", "LoopReport", "RealtimeLoop", "SimulatedActuator", "SimulatedCamera", "VideoCamera",
           "demonstrations_from", "grey"]
