"""One table of public entry points x bad-input kinds (in the style of PyTorch's OpInfo tests).

Every row must raise a :class:`~p2t_torch.errors.P2TError` subclass whose message names the argument
at fault. It is the guard that keeps bad input from reaching a raw traceback as the library grows: a
new public entry point gets its rows here, at least five kinds each (``test_every_entry_point_...``).
"""

from __future__ import annotations

import copy
import math
import re
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from p2t.envs.authors_logs import import_authors_log
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t.envs.closed_loop import run_closed_loop
from p2t.envs.collect import collect
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.deploy import export_deployment, load_deployment
from p2t.envs.image_ops import CameraShift, GaussianBlur, Occlusion, OtsuThreshold, Pipeline, PixelNoise, Resize
from p2t.envs.initial_states import draw_initial_states
from p2t.envs.pixel_cartpole import PixelCartPole, PixelCartPoleConfig
from p2t.envs.ray_executor import RayExecutor
from p2t.envs.ray_rows import row_window, rows_as_tasks
from p2t.envs.realtime import (
    LoopReport,
    RealtimeLoop,
    SimulatedActuator,
    SimulatedCamera,
    VideoCamera,
    demonstrations_from,
)
from p2t.envs.worker_pool import use_executor
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.finished import FinishedWork
from p2t.experiments.rows import run_rows

from p2t_torch import LinearObserver, OutputFeedbackPolicy, certify, certify_dynamics
from p2t_torch.control import KalmanFilter, LQGPolicy, dlqe, dlqr, ilqr, linearize, rk4, solve_dare, tvlqr
from p2t_torch.errors import P2TError

f64 = dict(dtype=torch.float64)
NAN = float("nan")


@dataclass(frozen=True)
class Case:
    entry: str  # the public entry point
    kind: str  # the bad-input kind
    call: Callable[[object], object]  # takes the fixtures' namespace
    argument: str  # the name the message must carry


def _with(tensor, index, value):
    out = tensor.clone()
    out[index] = value
    return out


class Fixtures:
    """Small good inputs that each case spoils one way."""

    def __init__(self, tmp):
        generator = torch.Generator().manual_seed(0)
        self.tmp = tmp
        self.states = torch.rand(3, 6, 4, generator=generator, **f64)
        self.inputs = torch.rand(3, 5, 1, generator=generator, **f64)
        self.images = torch.rand(3, 6, 30, generator=generator, **f64)
        self.observer = LinearObserver(state_dim=4, obs_dim=30, input_dim=1).double()
        self.observer.fit(self.states, self.inputs, self.images, ridge=0.1)
        self.gain = torch.ones(1, 4, **f64)
        self.policy = OutputFeedbackPolicy(self.observer, self.gain)
        self.a, self.b = torch.eye(2, **f64) * 0.9, torch.ones(2, 1, **f64)
        self.c = torch.tensor([[1.0, 0.0]], **f64)
        self.q, self.r = torch.eye(2, **f64), torch.eye(1, **f64)
        self.kalman = KalmanFilter(self.a, self.b, self.c, self.q, self.r)
        self.step_fn = discrete_cartpole(CartPoleParameters.dm_control(), 1 / 60, 2)
        self.corrupt = tmp / "corrupt.npz"
        self.corrupt.write_bytes(b"not a zip file at all")


def _diverged(observer):
    broken = copy.deepcopy(observer)
    with torch.no_grad():
        broken.A[0, 0] = NAN
    return broken


def _step_before_reset():
    with PixelCartPole(PixelCartPoleConfig(height=8, width=10), seed=0) as env:
        return env.step(0.0)


def _ilqr(f, *, dynamics=None, x0=None, U0=None, x_ref=None):  # noqa: N803
    """A good swing-up-sized iLQR call with one argument spoilt."""
    return ilqr(dynamics or f.step_fn, torch.zeros(4, **f64) if x0 is None else x0,
                torch.zeros(5, 1, **f64) if U0 is None else U0, torch.eye(4, **f64), 0.1, torch.eye(4, **f64),
                torch.zeros(4, **f64) if x_ref is None else x_ref, max_iter=2)


def running_policy(f):
    f.policy.reset(torch.zeros(2, 4, **f64))
    return f.policy


def running_kalman(f):
    f.kalman.reset(torch.zeros(2, 2, **f64))
    return f.kalman


CASES = [
    # LinearObserver(...)
    Case("LinearObserver", "zero size", lambda f: LinearObserver(state_dim=0, obs_dim=3), "state_dim"),
    Case("LinearObserver", "negative size", lambda f: LinearObserver(state_dim=4, obs_dim=-1), "obs_dim"),
    Case("LinearObserver", "wrong type", lambda f: LinearObserver(state_dim=4.0, obs_dim=3), "state_dim"),
    Case("LinearObserver", "wrong type (bool)", lambda f: LinearObserver(state_dim=4, obs_dim=3, input_dim=True),
         "input_dim"),
    Case("LinearObserver", "wrong type (str)", lambda f: LinearObserver(state_dim="4", obs_dim=3), "state_dim"),
    Case("LinearObserver", "too large to allocate", lambda f: LinearObserver(state_dim=4, obs_dim=10**13), "obs_dim"),
    # LinearObserver.fit
    Case("fit", "NaN", lambda f: f.observer.fit(_with(f.states, (0, 1, 2), NAN), f.inputs, f.images), "states"),
    Case("fit", "Inf", lambda f: f.observer.fit(f.states, f.inputs, _with(f.images, (1, 2, 3), math.inf)),
         "observations"),
    Case("fit", "8-bit frames as floats", lambda f: f.observer.fit(f.states, f.inputs, (f.images * 255).round()),
         "observations"),
    Case("fit", "wrong shape", lambda f: f.observer.fit(f.states[:, :5], f.inputs, f.images), "states"),
    Case("fit", "wrong dtype", lambda f: f.observer.fit(f.states, f.inputs, f.images.to(torch.int32)), "observations"),
    Case("fit", "empty", lambda f: f.observer.fit(f.states[:, :1], f.inputs[:, :0], f.images[:, :1]), "observations"),
    Case("fit", "negative weight", lambda f: f.observer.fit(f.states, f.inputs, f.images, l1=-1.0), "l1"),
    Case("rollout", "NaN start", lambda f: f.observer.rollout(_with(f.states[:, 0], (0, 1), NAN), f.inputs, f.images),
         "x0"),
    Case("fit", "no trajectory", lambda f: f.observer.fit(f.states[:0], f.inputs[:0], f.images[:0]), "observations"),
    Case("fit", "wrong type", lambda f: f.observer.fit(f.states, [[0.0]], f.images), "inputs"),
    Case("fit", "negative option", lambda f: f.observer.fit(f.states, f.inputs, f.images, l1=1e-3, max_iter=-5),
         "max_iter"),
    Case("fit", "negative tolerance", lambda f: f.observer.fit(f.states, f.inputs, f.images, l1=1e-3, tol=-1),
         "tol"),
    Case("fit", "NaN gain", lambda f: f.observer.fit(f.states, f.inputs, f.images, max_norm=1.0,
                                                      gain=_with(f.gain, (0, 0), NAN)), "gain"),
    # LinearObserver.forward / rollout
    Case("forward", "wrong shape", lambda f: f.observer(torch.zeros(2, 3, **f64), torch.zeros(2, 1, **f64),
                                                         torch.zeros(2, 30, **f64)), "x"),
    Case("forward", "wrong type", lambda f: f.observer([0.0] * 4, torch.zeros(1, 1), torch.zeros(1, 30)), "x"),
    Case("forward", "missing input", lambda f: f.observer(torch.zeros(2, 4, **f64), None, torch.zeros(2, 30, **f64)),
         "u"),
    Case("forward", "wrong shape (image)", lambda f: f.observer(torch.zeros(2, 4, **f64), torch.zeros(2, 1, **f64),
                                                                 torch.zeros(2, 31, **f64)), "y_next"),
    Case("forward", "wrong dtype", lambda f: f.observer(torch.zeros(2, 4, **f64), torch.zeros(2, 1, **f64),
                                                         torch.zeros(2, 30, dtype=torch.int16)), "y_next"),
    Case("rollout", "8-bit frames as floats", lambda f: f.observer.rollout(f.states[:, 0], f.inputs,
                                                                           (f.images * 255).round()), "observations"),
    Case("rollout", "wrong shape", lambda f: f.observer.rollout(f.states[:2, 0], f.inputs, f.images), "x0"),
    Case("rollout", "empty", lambda f: f.observer.rollout(f.states[:, 0], f.inputs[:, :0], f.images[:, :1]),
         "observations"),
    Case("rollout", "wrong dtype", lambda f: f.observer.rollout(f.states[:, 0], f.inputs.long(), f.images), "inputs"),
    Case("rollout", "wrong type", lambda f: f.observer.rollout(f.states[:, 0], f.inputs, "images"), "observations"),
    Case("rollout", "wrong shape (inputs)", lambda f: f.observer.rollout(f.states[:, 0], f.inputs[:, :3], f.images),
         "inputs"),
    # project_ / internal_dynamics / certify
    Case("project_", "zero size", lambda f: f.observer.project_(0.0, f.gain), "max_norm"),
    Case("project_", "NaN", lambda f: f.observer.project_(1.0, _with(f.gain, (0, 1), NAN)), "gain"),
    Case("project_", "wrong shape", lambda f: f.observer.project_(1.0, torch.ones(2, 4, **f64)), "gain"),
    Case("project_", "missing gain", lambda f: f.observer.project_(1.0), "gain"),
    Case("project_", "asymmetric weight", lambda f: f.observer.project_(1.0, f.gain, torch.triu(torch.ones(4, 4))),
         "weight"),
    Case("project_", "wrong type", lambda f: f.observer.project_("1", f.gain), "max_norm"),
    Case("certify", "wrong shape", lambda f: certify(f.observer, torch.ones(1, 3, **f64)), "gain"),
    Case("certify", "wrong type", lambda f: certify(f.observer, "K"), "gain"),
    Case("certify", "unfitted", lambda f: certify(LinearObserver(state_dim=4, obs_dim=3)), "observer"),
    Case("certify", "NaN parameters", lambda f: certify(_diverged(f.observer), f.gain), "observer"),
    Case("certify", "NaN", lambda f: certify(f.observer, _with(f.gain, (0, 0), NAN)), "gain"),
    Case("certify", "wrong dtype", lambda f: certify(f.observer, torch.ones(1, 4, dtype=torch.bool)), "gain"),
    Case("certify_dynamics", "NaN", lambda f: certify_dynamics(_with(torch.eye(2), (0, 0), NAN)), "dynamics"),
    Case("certify_dynamics", "wrong shape", lambda f: certify_dynamics(torch.ones(2, 3)), "dynamics"),
    Case("certify_dynamics", "empty", lambda f: certify_dynamics(torch.ones(0, 0)), "dynamics"),
    Case("certify_dynamics", "wrong type", lambda f: certify_dynamics("M"), "dynamics"),
    Case("certify_dynamics", "wrong dtype", lambda f: certify_dynamics(torch.eye(2, dtype=torch.int64) > 0),
         "dynamics"),
    # OutputFeedbackPolicy
    Case("OutputFeedbackPolicy", "wrong type", lambda f: OutputFeedbackPolicy(object(), f.gain), "observer"),
    Case("OutputFeedbackPolicy", "wrong shape", lambda f: OutputFeedbackPolicy(f.observer, torch.ones(4)), "gain"),
    Case("OutputFeedbackPolicy", "NaN", lambda f: OutputFeedbackPolicy(f.observer, _with(f.gain, (0, 0), NAN)),
         "gain"),
    Case("OutputFeedbackPolicy", "zero limit", lambda f: OutputFeedbackPolicy(f.observer, f.gain, limit=0), "limit"),
    Case("OutputFeedbackPolicy", "wrong dtype", lambda f: OutputFeedbackPolicy(f.observer, f.gain > 0), "gain"),
    Case("policy.reset", "NaN", lambda f: f.policy.reset(torch.full((2, 4), NAN)), "initial_estimate"),
    Case("policy.reset", "wrong shape", lambda f: f.policy.reset(torch.zeros(2, 5)), "initial_estimate"),
    Case("policy.reset", "wrong type", lambda f: f.policy.reset(None), "initial_estimate"),
    Case("policy.reset", "empty", lambda f: f.policy.reset(torch.zeros(0, 4)), "initial_estimate"),
    Case("policy.reset", "wrong dtype", lambda f: f.policy.reset(torch.zeros(2, 4, dtype=torch.bool)),
         "initial_estimate"),
    Case("policy.step", "before reset", lambda f: OutputFeedbackPolicy(f.observer, f.gain).step(torch.zeros(1, 30)),
         "reset"),
    Case("policy.step", "NaN", lambda f: running_policy(f).step(torch.full((2, 30), NAN)), "image"),
    Case("policy.step", "Inf", lambda f: running_policy(f).step(torch.full((2, 30), math.inf)), "image"),
    Case("policy.step", "8-bit frames as floats", lambda f: running_policy(f).step(torch.full((2, 30), 200.0)),
         "image"),
    Case("policy.step", "wrong shape", lambda f: running_policy(f).step(torch.zeros(3, 30)), "image"),
    Case("policy.step", "wrong dtype", lambda f: running_policy(f).step(torch.zeros(2, 30, dtype=torch.int32)),
         "image"),
    Case("policy.export", "directory", lambda f: f.policy.export(f.tmp), "path"),
    Case("policy.export", "missing folder", lambda f: f.policy.export(f.tmp / "no" / "policy.pt"), "path"),
    Case("policy.export", "unwritable place (a file as folder)", lambda f: f.policy.export(f.corrupt / "policy.pt"),
         "path"),
    Case("policy.export", "wrong type", lambda f: f.policy.export(3), "path"),
    Case("policy.export", "a place the system refuses", lambda f: f.policy.export("/proc/policy.pt"), "path"),
    Case("policy.export", "empty", lambda f: f.policy.export(""), "path"),
    # control toolkit
    Case("dlqr", "NaN", lambda f: dlqr(_with(f.a, (0, 0), NAN), f.b, f.q, f.r), "A"),
    Case("dlqr", "wrong shape", lambda f: dlqr(f.a, torch.ones(3, 1, **f64), f.q, f.r), "B"),
    Case("dlqr", "not definite", lambda f: dlqr(f.a, f.b, f.q, 0.0), "R"),
    Case("dlqr", "wrong type", lambda f: dlqr(f.a, f.b, "Q", f.r), "Q"),
    Case("dlqr", "empty", lambda f: dlqr(torch.ones(0, 0, **f64), torch.ones(0, 1, **f64), torch.ones(0, 0, **f64),
                                         f.r), "A"),
    Case("dlqr", "1-D", lambda f: dlqr(f.a, np.ones(2), f.q, f.r), "B"),
    Case("dlqe", "NaN", lambda f: dlqe(f.a, _with(f.c, (0, 1), NAN), f.q, f.r), "C"),
    Case("dlqe", "not definite", lambda f: dlqe(f.a, f.c, f.q, 0.0), "V"),
    Case("dlqe", "not definite (python-control form)", lambda f: dlqe(f.a, f.b, f.c, 1.0, 0.0), "RN"),
    Case("dlqe", "wrong shape", lambda f: dlqe(f.a, torch.ones(1, 3, **f64), f.q, f.r), "C"),
    Case("dlqe", "wrong type", lambda f: dlqe(f.a, f.c, None, f.r), "W"),
    Case("dlqe", "wrong count", lambda f: dlqe(f.a, f.c), "dlqe"),
    Case("solve_dare", "negative option", lambda f: solve_dare(f.a, f.b, f.q, f.r, max_iter=-5), "max_iter"),
    Case("solve_dare", "negative tolerance", lambda f: solve_dare(f.a, f.b, f.q, f.r, tol=-1.0), "tol"),
    Case("solve_dare", "Inf", lambda f: solve_dare(f.a, f.b, _with(f.q, (0, 0), math.inf), f.r), "Q"),
    Case("solve_dare", "asymmetric", lambda f: solve_dare(f.a, f.b, torch.triu(torch.ones(2, 2, **f64)), f.r), "Q"),
    Case("solve_dare", "wrong shape", lambda f: solve_dare(f.a, f.b, f.q, torch.eye(2, **f64)), "R"),
    Case("KalmanFilter", "V does not match C", lambda f: KalmanFilter(f.a, f.b, f.c, f.q, torch.eye(2, **f64)),
         "measurement_cov"),
    Case("KalmanFilter", "NaN", lambda f: KalmanFilter(f.a, f.b, f.c, _with(f.q, (1, 1), NAN), f.r), "process_cov"),
    Case("KalmanFilter", "wrong shape", lambda f: KalmanFilter(f.a, f.b, torch.ones(1, 3, **f64), f.q, f.r), "C"),
    Case("KalmanFilter", "wrong type", lambda f: KalmanFilter(f.a, "B", f.c, f.q, f.r), "B"),
    Case("KalmanFilter", "not definite", lambda f: KalmanFilter(f.a, f.b, f.c, f.q, -f.r), "measurement_cov"),
    Case("KalmanFilter.step", "before reset", lambda f: KalmanFilter(f.a, f.b, f.c, f.q, f.r).step(
        torch.zeros(1, 1, **f64), torch.zeros(1, 1, **f64)), "reset"),
    Case("KalmanFilter.step", "wrong shape", lambda f: running_kalman(f).step(torch.zeros(2, 1, **f64),
                                                                               torch.zeros(2, 2, **f64)), "y"),
    Case("KalmanFilter.step", "NaN", lambda f: running_kalman(f).step(torch.zeros(2, 1, **f64),
                                                                       torch.full((2, 1), NAN, **f64)), "y"),
    Case("KalmanFilter.step", "wrong shape (u)", lambda f: running_kalman(f).step(torch.zeros(3, 1, **f64),
                                                                                   torch.zeros(2, 1, **f64)), "u"),
    Case("KalmanFilter.step", "wrong type", lambda f: running_kalman(f).step(torch.zeros(2, 1, **f64), "y"), "y"),
    Case("KalmanFilter.reset", "NaN", lambda f: f.kalman.reset(torch.full((2, 2), NAN, **f64)), "mean"),
    Case("KalmanFilter.reset", "wrong shape", lambda f: f.kalman.reset(torch.zeros(2, 3, **f64)), "mean"),
    Case("KalmanFilter.reset", "wrong type", lambda f: f.kalman.reset([0.0, 0.0]), "mean"),
    Case("KalmanFilter.reset", "wrong shape (cov)", lambda f: f.kalman.reset(torch.zeros(2, 2, **f64),
                                                                              torch.eye(3, **f64)), "cov"),
    Case("KalmanFilter.reset", "not definite (cov)", lambda f: f.kalman.reset(torch.zeros(2, 2, **f64),
                                                                               -torch.eye(2, **f64)), "cov"),
    Case("LQGPolicy", "wrong shape", lambda f: LQGPolicy(f.kalman, torch.ones(1, 3, **f64)), "gain"),
    Case("LQGPolicy", "NaN", lambda f: LQGPolicy(f.kalman, torch.full((1, 2), NAN, **f64)), "gain"),
    Case("LQGPolicy", "zero limit", lambda f: LQGPolicy(f.kalman, torch.ones(1, 2, **f64), limit=0.0), "limit"),
    Case("LQGPolicy", "wrong type", lambda f: LQGPolicy(f.kalman, "K"), "gain"),
    Case("LQGPolicy", "wrong type (filter)", lambda f: LQGPolicy(object(), torch.ones(1, 2, **f64)), "filter"),
    Case("ilqr", "NaN", lambda f: ilqr(f.step_fn, torch.full((4,), NAN, **f64), torch.zeros(5, 1, **f64),
                                       torch.eye(4, **f64), 0.1, torch.eye(4, **f64), torch.zeros(4, **f64)), "x0"),
    Case("ilqr", "wrong shape", lambda f: ilqr(f.step_fn, torch.zeros(4, **f64), torch.zeros(5, **f64),
                                               torch.eye(4, **f64), 0.1, torch.eye(4, **f64), torch.zeros(4, **f64)),
         "U0"),
    Case("ilqr", "negative option", lambda f: ilqr(f.step_fn, torch.zeros(4, **f64), torch.zeros(5, 1, **f64),
                                                   torch.eye(4, **f64), 0.1, torch.eye(4, **f64),
                                                   torch.zeros(4, **f64), max_iter=-5), "max_iter"),
    Case("ilqr", "not definite", lambda f: ilqr(f.step_fn, torch.zeros(4, **f64), torch.zeros(5, 1, **f64),
                                                torch.eye(4, **f64), 0.0, torch.eye(4, **f64), torch.zeros(4, **f64)),
         "R"),
    Case("ilqr", "no steps", lambda f: _ilqr(f, U0=torch.zeros(0, 1, **f64)), "U0"),
    Case("ilqr", "wrong shape (goal)", lambda f: _ilqr(f, x_ref=torch.zeros(3, **f64)), "x_ref"),
    Case("ilqr", "dynamics of the wrong shape", lambda f: _ilqr(f, dynamics=lambda x, u: x[:3]), "dynamics"),
    Case("ilqr", "float32 start, float64 dynamics", lambda f: _ilqr(f, x0=torch.zeros(4), dynamics=lambda x, u:
                                                                      f.step_fn(x.double(), u.double())), "dynamics"),
    Case("ilqr", "zero limit", lambda f: ilqr(f.step_fn, torch.zeros(4, **f64), torch.zeros(5, 1, **f64),
                                              torch.eye(4, **f64), 0.1, torch.eye(4, **f64), torch.zeros(4, **f64),
                                              control_limit=0.0), "control_limit"),
    Case("ilqr", "wrong shape (reference)", lambda f: ilqr(f.step_fn, torch.zeros(4, **f64), torch.zeros(5, 1, **f64),
                                                           torch.eye(4, **f64), 0.1, torch.eye(4, **f64),
                                                           torch.zeros(3, 4, **f64)), "x_ref"),
    Case("tvlqr", "wrong shape", lambda f: tvlqr(f.a, f.b, f.q, f.r, f.q), "A"),
    Case("tvlqr", "NaN", lambda f: tvlqr(_with(f.a.expand(3, 2, 2), (0, 0, 0), NAN), f.b.expand(3, 2, 1), f.q, f.r,
                                         f.q), "A"),
    Case("tvlqr", "not definite", lambda f: tvlqr(f.a.expand(3, 2, 2), f.b.expand(3, 2, 1), f.q, 0.0, f.q), "R"),
    Case("tvlqr", "wrong type", lambda f: tvlqr(f.a.expand(3, 2, 2), f.b.expand(3, 2, 1), f.q, f.r, "Qf"), "Qf"),
    Case("tvlqr", "wrong shape (B)", lambda f: tvlqr(f.a.expand(3, 2, 2), torch.ones(3, 3, 1, **f64), f.q, f.r, f.q),
         "B"),
    Case("linearize", "NaN", lambda f: linearize(f.step_fn, torch.full((4,), NAN, **f64), torch.zeros(1, **f64)),
         "x"),
    Case("linearize", "wrong shape", lambda f: linearize(f.step_fn, torch.zeros(2, 3, 4, **f64),
                                                         torch.zeros(1, **f64)), "x"),
    Case("linearize", "wrong type", lambda f: linearize(f.step_fn, torch.zeros(4, **f64), "u"), "u"),
    Case("linearize", "wrong dtype", lambda f: linearize(f.step_fn, torch.zeros(4, dtype=torch.int64),
                                                         torch.zeros(1, **f64)), "x"),
    Case("linearize", "batch mismatch", lambda f: linearize(f.step_fn, torch.zeros(3, 4, **f64),
                                                            torch.zeros(2, 1, **f64)), "u"),
    Case("linearize", "not callable", lambda f: linearize(None, torch.zeros(4, **f64), torch.zeros(1, **f64)),
         "dynamics"),
    Case("rk4", "zero size", lambda f: rk4(lambda x, u: x, 0.0), "dt"),
    Case("rk4", "NaN", lambda f: rk4(lambda x, u: x, NAN), "dt"),
    Case("rk4", "negative size", lambda f: rk4(lambda x, u: x, 0.1, substeps=-1), "substeps"),
    Case("rk4", "wrong type", lambda f: rk4(lambda x, u: x, 0.1, substeps=1.5), "substeps"),
    Case("rk4", "not callable", lambda f: rk4("f", 0.1), "continuous"),
    # envs
    Case("PixelCartPoleConfig", "zero size", lambda f: PixelCartPoleConfig(height=0), "height"),
    Case("PixelCartPoleConfig", "wrong type", lambda f: PixelCartPoleConfig(width="160"), "width"),
    Case("PixelCartPoleConfig", "zero rate", lambda f: PixelCartPoleConfig(control_rate=0), "control_rate"),
    Case("PixelCartPoleConfig", "zero counts", lambda f: PixelCartPoleConfig(encoder_counts=0), "encoder_counts"),
    Case("PixelCartPoleConfig", "NaN", lambda f: PixelCartPoleConfig(mass_scale=NAN), "mass_scale"),
    Case("PixelCartPoleConfig", "unknown look", lambda f: PixelCartPoleConfig(look="shiny"), "look"),
    Case("PixelCartPoleConfig", "unknown task", lambda f: PixelCartPoleConfig(task="spin"), "task"),
    Case("PixelCartPoleConfig", "one op, not a sequence", lambda f: PixelCartPoleConfig(image_ops=GaussianBlur(5)),
         "image_ops"),
    Case("PixelCartPole", "unknown camera", lambda f: PixelCartPole(PixelCartPoleConfig(camera="side")), "camera"),
    Case("PixelCartPole", "tracking camera", lambda f: PixelCartPole(PixelCartPoleConfig(camera="lookatcart")),
         "camera"),
    Case("PixelCartPole", "wrong type", lambda f: PixelCartPole({"height": 8}), "config"),
    Case("PixelCartPole", "float seed", lambda f: PixelCartPole(PixelCartPoleConfig(height=8, width=10), seed=0.5),
         "seed"),
    Case("PixelCartPole", "negative seed", lambda f: PixelCartPole(PixelCartPoleConfig(height=8, width=10), seed=-1),
         "seed"),
    Case("PixelCartPole.reset", "NaN", lambda f: f.env.reset(np.array([0.0, NAN, 0.0, 0.0])), "state"),
    Case("PixelCartPole.reset", "wrong shape", lambda f: f.env.reset(np.zeros(3)), "state"),
    Case("PixelCartPole.reset", "wrong type", lambda f: f.env.reset("upright"), "state"),
    Case("PixelCartPole.reset", "empty", lambda f: f.env.reset(np.zeros(0)), "state"),
    Case("PixelCartPole.reset", "Inf", lambda f: f.env.reset(np.array([math.inf, 0.0, 0.0, 0.0])), "state"),
    Case("PixelCartPole.step", "NaN", lambda f: f.env.step(NAN), "force"),
    Case("PixelCartPole.step", "before reset", lambda f: _step_before_reset(), "reset"),
    Case("PixelCartPole.step", "Inf", lambda f: f.env.step(math.inf), "force"),
    Case("PixelCartPole.step", "wrong type", lambda f: f.env.step("1 N"), "force"),
    Case("PixelCartPole.step", "wrong shape", lambda f: f.env.step(np.ones(3)), "force"),
    Case("PixelCartPole.step", "empty", lambda f: f.env.step(np.ones(0)), "force"),
    Case("collect", "too few seeds", lambda f: collect(f.tmp / "c.npz", np.zeros((2, 4)), [0], horizon=5), "seeds"),
    Case("collect", "zero horizon", lambda f: collect(f.tmp / "c.npz", np.zeros((1, 4)), [0], horizon=0), "horizon"),
    Case("collect", "a folder as the file", lambda f: collect(f.tmp, np.zeros((1, 4)), [0], horizon=5), "path"),
    Case("collect", "a mapping as the config", lambda f: collect(f.tmp / "c.npz", np.zeros((1, 4)), [0], horizon=5,
                                                                 config={"height": 10}), "config"),
    Case("collect", "NaN", lambda f: collect(f.tmp / "c.npz", np.full((1, 4), NAN), [0], horizon=5),
         "initial_states"),
    Case("collect", "wrong shape", lambda f: collect(f.tmp / "c.npz", np.zeros((1, 3)), [0], horizon=5),
         "initial_states"),
    Case("collect", "float seed", lambda f: collect(f.tmp / "c.npz", np.zeros((1, 4)), [0.7], horizon=5), "seeds"),
    Case("collect", "zero workers", lambda f: collect(f.tmp / "c.npz", np.zeros((1, 4)), [0], horizon=5, workers=0),
         "workers"),
    Case("collect", "unwritable place (a file as folder)", lambda f: collect(f.corrupt / "c.npz", np.zeros((1, 4)),
                                                                             [0], horizon=5), "path"),
    Case("run_closed_loop", "too few seeds", lambda f: run_closed_loop(f.policy, np.zeros((2, 4)), [0], horizon=5),
         "initial_states"),
    Case("run_closed_loop", "NaN", lambda f: run_closed_loop(f.policy, np.full((1, 4), NAN), [0], horizon=5),
         "initial_states"),
    Case("run_closed_loop", "zero horizon", lambda f: run_closed_loop(f.policy, np.zeros((1, 4)), [0], horizon=0),
         "horizon"),
    Case("run_closed_loop", "wrong type", lambda f: run_closed_loop("policy", np.zeros((1, 4)), [0], horizon=5),
         "policy"),
    Case("run_closed_loop", "unknown option", lambda f: run_closed_loop(f.policy, np.zeros((1, 4)), [0], horizon=5,
                                                                        observe="lidar"), "observe"),
    Case("Demonstrations.load", "missing file", lambda f: Demonstrations.load(f.tmp / "nothing.npz"), "nothing.npz"),
    Case("Demonstrations.load", "corrupt file", lambda f: Demonstrations.load(f.corrupt), "corrupt.npz"),
    Case("Demonstrations.load", "directory", lambda f: Demonstrations.load(f.tmp), "path"),
    Case("Demonstrations.load", "wrong type", lambda f: Demonstrations.load(3), "path"),
    Case("Demonstrations.load", "empty", lambda f: Demonstrations.load(""), "path"),
    Case("draw_initial_states", "negative size", lambda f: draw_initial_states(-1, seed=0), "count"),
    Case("draw_initial_states", "wrong type", lambda f: draw_initial_states(2.5, seed=0), "count"),
    Case("draw_initial_states", "float seed", lambda f: draw_initial_states(2, seed=0.7), "seed"),
    Case("draw_initial_states", "unknown task", lambda f: draw_initial_states(2, seed=0, task="spin"), "task"),
    Case("draw_initial_states", "NaN", lambda f: draw_initial_states(2, seed=0, scale=NAN), "scale"),
    Case("image ops", "even kernel", lambda f: GaussianBlur(4), "kernel"),
    Case("image ops", "negative area", lambda f: Occlusion(area=-0.1), "area"),
    Case("image ops", "NaN", lambda f: PixelNoise(NAN), "std"),
    Case("image ops", "wrong type", lambda f: CameraShift(0.5, 1), "rows"),
    Case("image ops", "zero count", lambda f: Occlusion(count=0), "count"),
    Case("image ops", "a shift larger than any frame", lambda f: CameraShift(0, 10**6), "columns"),
    Case("image ops", "a frame larger than any camera", lambda f: Resize(10**5, 10**5), "height"),
    Case("image ops", "a grey above 255", lambda f: OtsuThreshold(high=300), "high"),
    Case("image ops", "a seed that is not a number", lambda f: Pipeline([GaussianBlur(3)], seed="x"), "seed"),
    # train
    Case("ExperimentConfig", "negative weight", lambda f: ExperimentConfig(ridge=-5.0), "ridge"),
    Case("ExperimentConfig", "wrong type", lambda f: ExperimentConfig(seed="x"), "seed"),
    Case("ExperimentConfig", "empty", lambda f: ExperimentConfig(l1_grid=[]), "l1_grid"),
    Case("ExperimentConfig", "zero horizon", lambda f: ExperimentConfig(horizon=0), "horizon"),
    Case("ExperimentConfig", "wrong type (env)", lambda f: ExperimentConfig(env=5), "env"),
    Case("ExperimentConfig.load", "missing file", lambda f: ExperimentConfig.load(f.tmp / "none.yaml"), "none.yaml"),
    Case("ExperimentConfig.load", "corrupt file", lambda f: ExperimentConfig.load(f.corrupt), "corrupt.npz"),
    Case("ExperimentConfig.load", "unknown key", lambda f: ExperimentConfig.load(_yaml(f, "ridges: 1\n")), "ridges"),
    Case("ExperimentConfig.load", "wrong type", lambda f: ExperimentConfig.load(_yaml(f, "- 1\n- 2\n")), "config"),
    Case("ExperimentConfig.load", "bad value", lambda f: ExperimentConfig.load(_yaml(f, "ridge: big\n")), "ridge"),
    Case("RealtimeLoop", "a camera without read", lambda f: RealtimeLoop(object(), f.policy, print, 60.0), "camera"),
    Case("RealtimeLoop", "a policy without step", lambda f: RealtimeLoop(_Frames(), object(), print, 60.0), "policy"),
    Case("RealtimeLoop", "an actuator that is no callable", lambda f: RealtimeLoop(_Frames(), f.policy, 3.0, 60.0),
         "actuator"),
    Case("RealtimeLoop", "zero rate", lambda f: RealtimeLoop(_Frames(), f.policy, print, 0.0), "rate_hz"),
    Case("RealtimeLoop", "a rate beyond any clock", lambda f: RealtimeLoop(_Frames(), f.policy, print, 1e9), "rate_hz"),
    Case("RealtimeLoop", "sensors that are no callable",
         lambda f: RealtimeLoop(_Frames(), f.policy, print, 60.0, sensors=[0.0, 0.0]), "sensors"),
    Case("RealtimeLoop.run", "frames of another size than the policy reads",
         lambda f: _loop(f, _Frames((8, 10))).run(np.zeros(4), steps=2), "camera"),
    Case("RealtimeLoop.run", "no frame at all", lambda f: _loop(f, _Frames(count=0)).run(np.zeros(4)), "camera"),
    Case("RealtimeLoop.run", "NaN start", lambda f: _loop(f, _Frames()).run(np.full(4, NAN)), "initial_estimate"),
    Case("RealtimeLoop.run", "zero steps", lambda f: _loop(f, _Frames()).run(np.zeros(4), steps=0), "steps"),
    Case("RealtimeLoop.run", "negative duration", lambda f: _loop(f, _Frames()).run(np.zeros(4), duration=-1.0),
         "duration"),
    Case("VideoCamera", "a bool as the index", lambda f: VideoCamera(True), "source"),
    Case("VideoCamera", "a negative index", lambda f: VideoCamera(-1), "source"),
    Case("VideoCamera", "a float", lambda f: VideoCamera(0.5), "source"),
    Case("VideoCamera", "a missing file", lambda f: VideoCamera(f.tmp / "no.mkv"), "source"),
    Case("VideoCamera", "a file that is no video", lambda f: VideoCamera(f.corrupt), "source"),
    Case("SimulatedCamera", "no cart-pole", lambda f: SimulatedCamera(None), "env"),
    Case("SimulatedCamera", "its settings instead", lambda f: SimulatedCamera(f.env.config), "env"),
    Case("SimulatedCamera", "its renderer instead", lambda f: SimulatedCamera(f.env.renderer), "env"),
    Case("SimulatedCamera", "a mapping", lambda f: SimulatedCamera({"height": 8}), "env"),
    Case("SimulatedCamera", "a camera", lambda f: SimulatedCamera(_Frames()), "env"),
    Case("SimulatedActuator", "no cart-pole", lambda f: SimulatedActuator(None), "env"),
    Case("SimulatedActuator", "its settings instead", lambda f: SimulatedActuator(f.env.config), "env"),
    Case("SimulatedActuator", "a callable", lambda f: SimulatedActuator(print), "env"),
    Case("SimulatedActuator", "a mapping", lambda f: SimulatedActuator({"force": 1.0}), "env"),
    Case("SimulatedActuator", "a cart-pole never reset", lambda f: _unreset_actuator(), "env"),
    Case("export_deployment", "an observer instead of its policy",
         lambda f: export_deployment(f.observer, f.tmp / "d.pt", _five_by_six()), "policy"),
    Case("export_deployment", "a mapping as the camera",
         lambda f: export_deployment(f.policy, f.tmp / "d.pt", {"height": 5, "width": 6}), "config"),
    Case("export_deployment", "a camera of another size",
         lambda f: export_deployment(f.policy, f.tmp / "d.pt", PixelCartPoleConfig(height=8, width=10)), "config"),
    Case("export_deployment", "zero rate",
         lambda f: export_deployment(f.policy, f.tmp / "d.pt", _five_by_six(), rate_hz=0.0), "rate_hz"),
    Case("export_deployment", "a short start",
         lambda f: export_deployment(f.policy, f.tmp / "d.pt", _five_by_six(), initial_estimate=[0.0]),
         "initial_estimate"),
    Case("export_deployment", "a NaN start",
         lambda f: export_deployment(f.policy, f.tmp / "d.pt", _five_by_six(), initial_estimate=[NAN] * 4),
         "initial_estimate"),
    Case("load_deployment", "a missing file", lambda f: load_deployment(f.tmp / "none.pt"), "path"),
    Case("load_deployment", "a folder", lambda f: load_deployment(f.tmp), "path"),
    Case("load_deployment", "a file that is no TorchScript", lambda f: load_deployment(f.corrupt), "path"),
    Case("load_deployment", "a policy exported without metadata",
         lambda f: load_deployment(f.policy.export(f.tmp / "plain.pt")), "path"),
    Case("load_deployment", "a number as the path", lambda f: load_deployment(3), "path"),
    Case("use_executor", "an unknown kind", lambda f: use_executor("dask"), "executor"),
    Case("use_executor", "no kind", lambda f: use_executor(None), "executor"),
    Case("use_executor", "a number", lambda f: use_executor(2), "executor"),
    Case("use_executor", "a capitalised kind", lambda f: use_executor("Ray"), "executor"),
    Case("use_executor", "a list of kinds", lambda f: use_executor(["local"]), "executor"),
    Case("RayExecutor", "no workers", lambda f: RayExecutor(0), "workers"),
    Case("RayExecutor", "a fraction of a worker", lambda f: RayExecutor(1.5), "workers"),
    Case("RayExecutor", "workers as text", lambda f: RayExecutor("2"), "workers"),
    Case("RayExecutor", "an initializer that is no callable", lambda f: RayExecutor(2, initializer=3), "initializer"),
    Case("RayExecutor", "initializer arguments as a mapping", lambda f: RayExecutor(2, print, {"a": 1}), "initargs"),
    Case("FinishedWork", "settings that are no dataclass", lambda f: FinishedWork(f.tmp / "w", {"ridge": 1}),
         "settings"),
    Case("FinishedWork", "a settings class, not settings", lambda f: FinishedWork(f.tmp / "w", ExperimentConfig),
         "settings"),
    Case("FinishedWork", "resume as text", lambda f: FinishedWork(f.tmp / "w", ExperimentConfig(), "yes"), "resume"),
    Case("FinishedWork.run", "a key with a folder", lambda f: _finished(f).run("a/b", dict), "key"),
    Case("FinishedWork.run", "an empty key", lambda f: _finished(f).run("", dict), "key"),
    Case("FinishedWork.run", "a hidden key", lambda f: _finished(f).run(".tmp", dict), "key"),
    Case("FinishedWork.run", "a number as the key", lambda f: _finished(f).run(3, dict), "key"),
    Case("FinishedWork.run", "a value instead of its computation", lambda f: _finished(f).run("unit", 3), "compute"),
    Case("FinishedWork", "a resume with other settings", lambda f: _other_settings(f), "resume"),
    Case("FinishedWork.save", "a key with a folder", lambda f: _finished(f).save("a/b", 1), "key"),
    Case("FinishedWork.save", "an empty key", lambda f: _finished(f).save("", 1), "key"),
    Case("FinishedWork.save", "a hidden key", lambda f: _finished(f).save(".tmp", 1), "key"),
    Case("FinishedWork.save", "a number as the key", lambda f: _finished(f).save(3, 1), "key"),
    Case("FinishedWork.save", "no key", lambda f: _finished(f).save(None, 1), "key"),
    Case("FinishedWork.load", "a unit not finished", lambda f: _finished(f).load("never"), "key"),
    Case("FinishedWork.load", "a key with a folder", lambda f: _finished(f).load("a/b"), "key"),
    Case("FinishedWork.load", "an empty key", lambda f: _finished(f).load(""), "key"),
    Case("FinishedWork.load", "a hidden key", lambda f: _finished(f).load(".tmp"), "key"),
    Case("FinishedWork.load", "a number as the key", lambda f: _finished(f).load(3), "key"),
    Case("FinishedWork.has", "a key with a folder", lambda f: _finished(f).has("a/b"), "key"),
    Case("FinishedWork.has", "an empty key", lambda f: _finished(f).has(""), "key"),
    Case("FinishedWork.has", "a hidden key", lambda f: _finished(f).has(".tmp"), "key"),
    Case("FinishedWork.has", "a number as the key", lambda f: _finished(f).has(3), "key"),
    Case("FinishedWork.has", "no key", lambda f: _finished(f).has(None), "key"),
    Case("run_rows", "no function", lambda f: run_rows(_finished(f), None, (), {"a": ()}), "function"),
    Case("run_rows", "shared inputs as one value", lambda f: run_rows(_finished(f), pow, 2, {"a": (3,)}), "shared"),
    Case("run_rows", "rows as a list", lambda f: run_rows(_finished(f), pow, (2,), [(3,)]), "rows"),
    Case("run_rows", "a row's arguments as one value", lambda f: run_rows(_finished(f), pow, (2,), {"a": 3}), "rows"),
    Case("run_rows", "a row key with a folder", lambda f: run_rows(_finished(f), pow, (2,), {"a/b": (3,)}), "key"),
    Case("run_rows", "no workers", lambda f: run_rows(_finished(f), pow, (2,), {"a": (3,)}, workers=0), "workers"),
    Case("rows_as_tasks", "no function", lambda f: rows_as_tasks("pow", (), [()], 2, 1), "function"),
    Case("rows_as_tasks", "shared inputs as one value", lambda f: rows_as_tasks(pow, 2, [(3,)], 2, 1), "shared"),
    Case("rows_as_tasks", "rows as a mapping", lambda f: rows_as_tasks(pow, (2,), {"a": (3,)}, 2, 1), "rows"),
    Case("rows_as_tasks", "a row's arguments as one value", lambda f: rows_as_tasks(pow, (2,), [3], 2, 1), "rows"),
    Case("rows_as_tasks", "no workers", lambda f: rows_as_tasks(pow, (2,), [(3,)], 0, 1), "workers"),
    Case("rows_as_tasks", "workers as text", lambda f: rows_as_tasks(pow, (2,), [(3,)], "2", 1), "workers"),
    Case("rows_as_tasks", "no window", lambda f: rows_as_tasks(pow, (2,), [(3,)], 2, 0), "window"),
    Case("row_window", "no workers", lambda f: row_window(0), "workers"),
    Case("row_window", "negative workers", lambda f: row_window(-2), "workers"),
    Case("row_window", "a fraction of a worker", lambda f: row_window(1.5), "workers"),
    Case("row_window", "workers as text", lambda f: row_window("2"), "workers"),
    Case("row_window", "no number at all", lambda f: row_window(None), "workers"),
    Case("FinishedWork", "no settings", lambda f: FinishedWork(f.tmp / "w", None), "settings"),
    Case("demonstrations_from", "no run", lambda f: demonstrations_from([], _five_by_six(), "t"), "reports"),
    Case("demonstrations_from", "a run not recorded",
         lambda f: demonstrations_from([_report(record=False)], _five_by_six(), "t"), "reports"),
    Case("demonstrations_from", "something else than a run",
         lambda f: demonstrations_from([{"torques": []}], _five_by_six(), "t"), "reports"),
    Case("demonstrations_from", "one tick", lambda f: demonstrations_from([_report(ticks=1)], _five_by_six(), "t"),
         "reports"),
    Case("demonstrations_from", "frames of another size",
         lambda f: demonstrations_from([_report()], PixelCartPoleConfig(height=8, width=10), "t"), "reports"),
    Case("import_authors_log", "a missing file", lambda f: import_authors_log(f.tmp / "none.npz"), "path"),
    Case("import_authors_log", "a file that is no .npz", lambda f: import_authors_log(f.corrupt), "path"),
    Case("import_authors_log", "an .npz of other arrays", lambda f: import_authors_log(_authors_log(f, drop="frames")),
         "path"),
    Case("import_authors_log", "states of another length than the frames",
         lambda f: import_authors_log(_authors_log(f, est_states_encoder=np.zeros((4, 9)))), "path"),
    Case("import_authors_log", "a horizon longer than a snippet",
         lambda f: import_authors_log(_authors_log(f), horizon=50), "horizon"),
    Case("import_authors_log", "a horizon of one step", lambda f: import_authors_log(_authors_log(f), horizon=1),
         "horizon"),
    Case("demonstrations_from", "a policy that keeps no estimate",
         lambda f: demonstrations_from([_report(estimates=NAN)], _five_by_six(), "t"), "reports"),
]


class _Frames:
    """A camera of ``count`` black ``shape`` frames."""

    def __init__(self, shape=(5, 6), count=3):
        self.shape, self.count = shape, count

    def read(self):
        self.count -= 1
        return np.zeros(self.shape, np.uint8) if self.count >= 0 else None

    def close(self):
        pass


def _loop(f, camera):
    return RealtimeLoop(camera, f.policy, lambda force: None, 60.0, pace=False)


def _authors_log(f, drop=None, **changes):
    arrays = {"frames": np.zeros((2, 3, 20), np.uint8), "est_states_encoder": np.zeros((4, 20)),
              "controls_encoder": np.zeros(20), "traj_snippet_start_indices": np.array([0]),
              "traj_snippet_end_indices": np.array([12]), **changes}
    arrays.pop(drop, None)
    np.savez(f.tmp / "authors.npz", **arrays)
    return f.tmp / "authors.npz"


def _finished(f):
    return FinishedWork(f.tmp / "finished-run", ExperimentConfig())


def _other_settings(f):
    FinishedWork(f.tmp / "other-run", ExperimentConfig())
    return FinishedWork(f.tmp / "other-run", ExperimentConfig(ridge=0.5), resume=True)


def _five_by_six():
    return PixelCartPoleConfig(height=5, width=6)


def _unreset_actuator():
    with PixelCartPole(PixelCartPoleConfig(height=8, width=10), seed=0) as env:
        return SimulatedActuator(env)(1.0)


def _report(record=True, ticks=3, estimates=0.0):
    zeros = np.zeros(ticks)
    return LoopReport(torques=zeros, applied=zeros, estimates=np.full((ticks, 4), estimates), starts=zeros,
                      scheduled=zeros, latencies=zeros, overruns=np.zeros(0, int), rate_hz=60.0, stopped="steps",
                      frames=np.zeros((ticks, 5, 6), np.uint8) if record else None)


def _yaml(f, text):
    path = f.tmp / "config.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    f = Fixtures(tmp_path_factory.mktemp("contract"))
    with PixelCartPole(PixelCartPoleConfig(height=8, width=10), seed=0) as env:
        f.env = env
        env.reset(np.zeros(4))
        yield f


@pytest.mark.parametrize("case", CASES, ids=[f"{c.entry}-{c.kind}" for c in CASES])
def test_bad_input_gets_a_clear_error_naming_the_argument(case, fixtures):
    with pytest.raises(P2TError) as caught:
        case.call(fixtures)
    message = str(caught.value)
    assert re.search(rf"(^|\W){re.escape(case.argument)}(\W|$)", message), message
    assert "\n" not in message.strip(), "one line"


def test_every_entry_point_has_at_least_five_bad_input_kinds():
    kinds = defaultdict(set)
    for case in CASES:
        kinds[case.entry].add(case.kind)
    assert {entry: len(found) for entry, found in kinds.items() if len(found) < 5} == {}
