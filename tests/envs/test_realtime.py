"""The camera loop without hardware: a rendered video replayed through OpenCV commands the simulated closed loop's
torques; overruns, Ctrl-C and the end of a stream are reported; a teacher's recorded run is a demonstration."""

import json
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest
import torch
from p2t.envs.closed_loop import run_closed_loop
from p2t.envs.collect import collect
from p2t.envs.deploy import export_deployment, load_deployment
from p2t.envs.pixel_cartpole import PixelCartPole
from p2t.envs.realtime import (
    RealtimeLoop,
    SimulatedActuator,
    SimulatedCamera,
    VideoCamera,
    demonstrations_from,
)
from p2t.envs.teachers import LQGRecipe
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.pipeline import teacher_gain

from p2t_torch import LinearObserver, OutputFeedbackPolicy

CONFIG = ExperimentConfig.preset("tiny").env_config()  # 24x32 frames through a 3x3 Gaussian blur
STARTS = np.array([[0.05, 0.04, 0.0, 0.0], [-0.1, -0.03, 0.1, 0.0], [0.0, 0.06, 0.0, -0.1]])
SEEDS = [3, 4, 5]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A linear observer fitted on three short teacher runs, its policy, and one closed loop of it (60 steps)."""
    folder = tmp_path_factory.mktemp("realtime")
    demos = collect(folder / "d.npz", STARTS, SEEDS, horizon=60, config=CONFIG, progress=False)
    observer = LinearObserver(state_dim=4, obs_dim=24 * 32, input_dim=1).double()
    observer.fit(torch.from_numpy(demos.estimates), torch.from_numpy(demos.commanded),
                 torch.from_numpy(demos.observation_codes()), ridge=1e-2)
    policy = OutputFeedbackPolicy(observer, teacher_gain(CONFIG), limit=10.0)
    loop = run_closed_loop(policy, STARTS[:1], SEEDS[:1], config=CONFIG, horizon=60, stop_outside=False)
    return folder, policy, loop


def rendered_video(path, states, fps=60.0):
    """The camera's raw frames (before the image operations) of ``states (T, 4)``, as a lossless FFV1 video."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (CONFIG.width, CONFIG.height),
                             isColor=False)
    assert writer.isOpened()
    with PixelCartPole(CONFIG) as env:
        for state in states:
            env.reset(state)
            writer.write(env.renderer.render(env.physics.data.ptr))
    writer.release()
    return path


def test_on_a_rendered_video_the_loop_commands_the_simulated_closed_loops_torques(fitted, tmp_path):
    folder, policy, loop = fitted
    video = rendered_video(tmp_path / "run.mkv", loop.states[0])
    exported = load_deployment(export_deployment(policy, tmp_path / "policy.pt", CONFIG))
    for acting in (policy, exported.policy):  # the Python policy and its TorchScript deployment
        sent = []
        with VideoCamera(video) as camera:
            report = RealtimeLoop(camera, acting, sent.append, rate_hz=60.0, preprocessing=exported.preprocessing,
                                  pace=False).run(loop.estimates[0, 0])
        assert report.stopped == "end of stream" and len(report) == 60
        np.testing.assert_allclose(report.torques[:-1], loop.forces[0], rtol=0, atol=1e-12)
        assert sent[:-1] == list(report.torques) and sent[-1] == 0.0  # the actuator is sent zero at the end
        np.testing.assert_allclose(report.estimates[1:], loop.estimates[0, 1:], rtol=0, atol=1e-12)


def test_the_simulator_behind_the_same_interface_closes_the_same_loop(fitted):
    _, policy, loop = fitted
    with PixelCartPole(CONFIG, seed=SEEDS[0]) as env:
        env.reset(STARTS[0])
        report = RealtimeLoop(SimulatedCamera(env), policy, SimulatedActuator(env), rate_hz=60.0,
                              preprocessing=CONFIG.image_ops, pace=False).run(loop.estimates[0, 0], steps=60)
    np.testing.assert_allclose(report.torques[:-1], loop.forces[0], rtol=0, atol=1e-12)


class Still:
    """A camera that gives one frame, ``frames`` times (then the stream ends), or raises at read ``interrupt``."""

    def __init__(self, frames=1000, interrupt=None):
        self.frame, self.left, self.reads, self.interrupt = np.zeros((24, 32), np.uint8), frames, 0, interrupt

    def read(self):
        self.reads += 1
        if self.reads == self.interrupt:
            raise KeyboardInterrupt
        self.left -= 1
        return self.frame if self.left >= 0 else None

    def close(self):
        pass


class FakeTime:
    """A clock that only sleeping and the policy's work move: deterministic timings."""

    def __init__(self):
        self.now = 0.0

    def clock(self):
        return self.now

    def sleep(self, seconds):
        self.now += seconds


class SlowPolicy:
    """Takes ``work`` seconds of the fake clock a step."""

    def __init__(self, time, work):
        self.time, self.work, self.frame_dim = time, work, 24 * 32

    def reset(self, x0):
        return torch.zeros(1, 1, dtype=torch.float64)

    def step(self, image):
        self.time.now += self.work
        return torch.ones(1, 1, dtype=torch.float64)


@pytest.mark.parametrize("work,overruns", [(0.005, 0), (0.030, 5)])
def test_a_policy_slower_than_the_period_overruns_and_is_reported(work, overruns):
    time = FakeTime()
    loop = RealtimeLoop(Still(), SlowPolicy(time, work), lambda force: None, rate_hz=60.0, clock=time.clock,
                        sleep=time.sleep)
    report = loop.run(np.zeros(4), steps=6)
    summary = report.summary()
    assert summary["overruns"] == overruns == len(report.overruns)
    assert summary["latency_ms_max"] == pytest.approx(work * 1e3)
    if overruns:  # late ticks start when the last one ended: no burst of catch-up ticks
        np.testing.assert_allclose(np.diff(report.starts[1:]), work, rtol=1e-9)
    else:
        assert summary["achieved_hz"] == pytest.approx(60.0) and summary["jitter_ms_p99"] == pytest.approx(0.0)


def test_ctrl_c_stops_the_loop_and_sends_the_actuator_zero():
    sent = []
    report = RealtimeLoop(Still(interrupt=4), SlowPolicy(FakeTime(), 0.0), sent.append, rate_hz=60.0,
                          pace=False).run(np.zeros(4))
    assert report.stopped == "interrupted" and len(report) == 3 and sent == [0.0, 1.0, 1.0, 0.0]


def test_a_teachers_recorded_run_is_the_collected_demonstration_and_p2t_fit_reads_it(tmp_path):
    from p2t.experiments.balance.pipeline import fit_student, load_training_data
    from p2t.experiments.cli import main

    from p2t_torch.saving import SavedObserver

    recipe = LQGRecipe()
    reports = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as collect's rollouts run: the same sums in the teacher's filter
    for start, seed in zip(STARTS, SEEDS, strict=True):
        with PixelCartPole(CONFIG, seed=seed) as env:
            env.reset(start)
            loop = RealtimeLoop(SimulatedCamera(env), recipe.build(CONFIG, seed), SimulatedActuator(env), 60.0,
                                preprocessing=CONFIG.image_ops, sensors=env.encoders, record=True, pace=False)
            reports.append(loop.run(np.concatenate([env.encoders(), np.zeros(2)]), steps=40))
    torch.set_num_threads(threads)
    recorded = demonstrations_from(reports, CONFIG, recipe.identity)
    collected = collect(tmp_path / "c.npz", STARTS, SEEDS, horizon=40, config=CONFIG, progress=False)
    for name in ("estimates", "commanded", "applied", "images", "saturated"):
        np.testing.assert_array_equal(getattr(recorded, name), getattr(collected, name), err_msg=name)
    out = tmp_path / "run"
    recorded.save(out / "data" / "train.npz")
    assert main(["fit", "--preset", "tiny", "--out", str(out), "--size", "3", "--l1", "0", "--quiet"]) == 0
    from_file = SavedObserver.load(out / "observers" / "none_3.pt").observer
    experiment = ExperimentConfig.preset("tiny")
    in_memory = fit_student(load_training_data(out / "data" / "train.npz", experiment), size=3, variant="none",
                            l1=0.0, ridge=experiment.ridge, form=experiment.form, gain=teacher_gain(CONFIG)).observer
    again = fit_student(recorded, size=3, variant="none", l1=0.0, ridge=experiment.ridge, form=experiment.form,
                        gain=teacher_gain(CONFIG)).observer
    for name, value in from_file.state_dict().items():
        torch.testing.assert_close(in_memory.state_dict()[name], value, rtol=0, atol=0, msg=name)
        torch.testing.assert_close(again.state_dict()[name], value, rtol=1e-12, atol=1e-12, msg=name)
    # a user's own teacher on their robot: the recording names it, and p2t fit reads it all the same
    demonstrations_from(reports, CONFIG, "my robot's LQR").save(out / "data" / "train.npz")
    assert main(["fit", "--preset", "tiny", "--out", str(out), "--size", "3", "--l1", "0", "--quiet"]) == 0


def test_the_deployment_loads_with_torch_alone_and_keeps_its_preprocessing(fitted, tmp_path):
    _, policy, loop = fitted
    path = export_deployment(policy, tmp_path / "policy.pt", CONFIG, initial_estimate=loop.estimates[0, 0])
    script = textwrap.dedent(f"""
        import json, sys
        sys.modules["p2t_torch"] = None
        sys.modules["p2t"] = None  # neither package: torch alone
        import torch
        extra = {{"p2t.json": ""}}
        policy = torch.jit.load("{path}", _extra_files=extra)
        meta = json.loads(extra["p2t.json"])
        u = policy.reset(torch.tensor([meta["initial_estimate"]], dtype=torch.float64))
        print(meta["rate_hz"], meta["frame"], meta["preprocessing"]["ops"][0]["kind"], float(u[0, 0]))
    """)
    printed = subprocess.run([sys.executable, "-W", "ignore", "-c", script], check=True, capture_output=True,
                             text=True).stdout.split()
    assert printed[:4] == ["60.0", "[24,", "32]", "blur"]
    assert float(printed[4]) == pytest.approx(float(loop.forces[0, 0]), abs=1e-12)
    deployment = load_deployment(path)
    assert deployment.preprocessing == tuple(CONFIG.image_ops) and deployment.rate_hz == 60.0
    assert deployment.camera_shape == (24, 32) and deployment.metadata["force_limit"] == 10.0
    assert deployment.metadata["fit_report"]["kept_pixels"] > 0


def test_p2t_run_replays_a_video_through_the_deployment_and_writes_its_report(fitted, tmp_path, capsys):
    from p2t.experiments.cli import main

    _, policy, loop = fitted
    video = rendered_video(tmp_path / "run.mkv", loop.states[0])
    deployed = export_deployment(policy, tmp_path / "policy.deploy.pt", CONFIG, initial_estimate=loop.estimates[0, 0])
    out = tmp_path / "camera"
    assert main(["run", "--policy", str(deployed), "--video", str(video), "--pace", "false", "--out", str(out)]) == 0
    summary = json.loads((out / "run.json").read_text())
    assert summary["ticks"] == 60 and summary["stopped"] == "end of stream" and summary["rate_hz"] == 60.0
    torques = np.loadtxt(out / "ticks.csv", delimiter=",", skiprows=1)[:, 3]
    np.testing.assert_allclose(torques[:-1], loop.forces[0], rtol=0, atol=1e-8)  # printed to 9 digits
    assert "60 ticks at" in capsys.readouterr().out
    # a camera of another size: refused before the policy runs, and read through --resize
    big = tmp_path / "big.mkv"
    writer = cv2.VideoWriter(str(big), cv2.VideoWriter_fourcc(*"FFV1"), 60.0, (64, 48), isColor=False)
    with VideoCamera(video) as camera:
        for _ in range(5):
            writer.write(cv2.resize(camera.read(), (64, 48)))
    writer.release()
    command = ["run", "--policy", str(deployed), "--video", str(big), "--pace", "false", "--out", str(out)]
    assert main(command) == 2
    assert "camera: its 48x64 frames give 48x64 = 3072 pixels after preprocessing; the policy reads 768" in (
        capsys.readouterr().err)
    assert main([*command, "--resize", "true"]) == 0
    assert json.loads((out / "run.json").read_text())["ticks"] == 5


@pytest.mark.parametrize("extra,message", [
    ([], "policy: give the deployment file to run"),
    (["--policy", "{deployed}", "--video", "/nonexistent.mkv"], "source: no such video file '/nonexistent.mkv'"),
    (["--policy", "{deployed}", "--video", "{video}", "--actuator", "no_such_module:send"],
     "actuator: cannot import module 'no_such_module'"),
    (["--policy", "{deployed}", "--video", "{video}", "--actuator", "math:no_such_function"],
     "actuator: module 'math' has no callable 'no_such_function'"),
    (["--policy", "{video}", "--video", "{video}"], "is not a TorchScript file"),
    (["--policy", "{deployed}", "--video", "{video}", "--steps", "0"], "steps: expected"),
    (["--policy", "{deployed}", "--video", "{video}", "--initial_estimate", "[0, 0]"],
     "initial_estimate: expected 4 numbers"),
    (["--policy", "{deployed}", "--video", "{video}", "--actuator", "send"], "actuator: expected 'module:function'"),
])
def test_bad_run_settings_end_in_one_line(fitted, tmp_path, capsys, extra, message):
    from p2t.experiments.cli import main

    _, policy, loop = fitted
    names = {"deployed": str(export_deployment(policy, tmp_path / "p.deploy.pt", CONFIG)),
             "video": str(rendered_video(tmp_path / "v.mkv", loop.states[0, :3]))}
    assert main(["run", "--out", str(tmp_path / "out"), *[word.format(**names) for word in extra]]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0], error
