"""Collection: teacher rollouts on tiny frames, worker-count independence, resume, and a first fit."""

import math

import numpy as np
import pytest
import torch
from p2t.envs import collect as collect_module
from p2t.envs.collect import collect
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.pixel_cartpole import PixelCartPoleConfig

from p2t_torch import LinearObserver
from p2t_torch.errors import OptionError

CONFIG = PixelCartPoleConfig(height=16, width=20)


def _starts(count, seed=0):
    rng = np.random.default_rng(seed)
    box = np.array([1 / 6, math.radians(7.5), 0.05, math.radians(5)])
    return rng.uniform(-box, box, size=(count, 4)), np.arange(count) + 100


def test_teacher_rollouts_balance_and_record_everything(tmp_path):
    starts, seeds = _starts(3)
    demos = collect(tmp_path / "d.npz", starts, seeds, horizon=90, config=CONFIG, progress=False)
    assert demos.images.shape == (3, 90, 16, 20) and demos.estimates.shape == (3, 90, 4)
    assert demos.commanded.shape == (3, 89, 1) and demos.saturated.dtype == bool
    assert np.abs(demos.true_states[:, -1, 1]).max() < math.radians(10)  # still up after 1.5 s
    assert np.abs(demos.estimates - demos.true_states)[:, :, :2].max() < 0.05
    assert Demonstrations.load(tmp_path / "d.npz").config["env"]["height"] == 16
    assert not (tmp_path / "d.npz.parts").exists()


def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    starts, seeds = _starts(2)
    one = collect(tmp_path / "one.npz", starts, seeds, horizon=10, config=CONFIG, progress=False)
    two = collect(tmp_path / "two.npz", starts, seeds, horizon=10, config=CONFIG, workers=2, progress=False)
    assert np.array_equal(one.images, two.images) and np.array_equal(one.estimates, two.estimates)


def test_an_interrupted_collection_resumes_without_redoing_finished_work(tmp_path):
    starts, seeds = _starts(3)
    done = []

    def failing(job):
        if job[0] == 1:
            raise KeyboardInterrupt("killed")
        done.append(job[0])
        return collect_module._work(job)

    with pytest.raises(KeyboardInterrupt):
        collect(tmp_path / "d.npz", starts, seeds, horizon=8, config=CONFIG, progress=False, worker=failing)
    assert not (tmp_path / "d.npz").exists() and done == [0]
    resumed = []

    def counting(job):
        resumed.append(job[0])
        return collect_module._work(job)

    demos = collect(tmp_path / "d.npz", starts, seeds, horizon=8, config=CONFIG, progress=False, worker=counting)
    assert resumed == [1, 2] and len(demos) == 3
    fresh = collect(tmp_path / "fresh.npz", starts, seeds, horizon=8, config=CONFIG, progress=False)
    assert np.array_equal(fresh.images, demos.images)


def test_end_to_end_a_linear_observer_fits_the_teacher(tmp_path):
    starts, seeds = _starts(6)
    demos = collect(tmp_path / "d.npz", starts, seeds, horizon=60, config=CONFIG, progress=False)
    images = torch.from_numpy(demos.observations()).double()
    estimates = torch.from_numpy(demos.estimates)
    observer = LinearObserver(state_dim=4, obs_dim=16 * 20).double().fit(estimates, None, images, ridge=1e-3)
    report = observer.fit_report
    assert 0 < report.kept_pixels < 16 * 20
    with torch.no_grad():
        rolled = observer.rollout(estimates[:, 0], None, images)
    # The student tracks the teacher's estimates of angle closely along the demonstrations.
    assert float((rolled - estimates)[:, :, 1].abs().mean()) < 0.02


def _interrupted(tmp_path, starts, seeds, **settings):
    def failing(job):
        if job[0] == 1:
            raise KeyboardInterrupt("killed")
        return collect_module._work(job)

    with pytest.raises(KeyboardInterrupt):
        collect(tmp_path / "d.npz", starts, seeds, progress=False, worker=failing, **settings)
    assert (tmp_path / "d.npz.parts" / "000000.npz").exists()


@pytest.mark.parametrize("changed", [{"config": PixelCartPoleConfig(height=16, width=20, mass_scale=1.0)},
                                     {"horizon": 6}, {"seeds": [7, 101, 102]}])
def test_a_resumed_collection_with_other_settings_never_mixes_them(tmp_path, changed):
    starts, seeds = _starts(3)
    before = {"config": CONFIG, "horizon": 8, "seeds": seeds}
    _interrupted(tmp_path, starts, before["seeds"], config=before["config"], horizon=before["horizon"])
    after = {**before, **changed}
    redone = []

    def counting(job):
        redone.append(job[0])
        return collect_module._work(job)

    demos = collect(tmp_path / "d.npz", starts, after["seeds"], config=after["config"], horizon=after["horizon"],
                    progress=False, worker=counting)
    assert redone == [0, 1, 2]  # the part made with the old settings is collected again
    fresh = collect(tmp_path / "fresh.npz", starts, after["seeds"], config=after["config"], horizon=after["horizon"],
                    progress=False)
    assert np.array_equal(fresh.images, demos.images) and np.array_equal(fresh.estimates, demos.estimates)


def test_bad_collection_arguments_fail_before_any_file_is_made(tmp_path):
    from p2t_torch.errors import NonFiniteError, OptionError

    starts, seeds = _starts(2)
    cases = [
        (dict(initial_states=starts, seeds=seeds[:1]), OptionError, r"seeds: expected one per initial state \(2\)"),
        (dict(initial_states=starts[:, :3], seeds=seeds), OptionError, r"initial_states: expected shape \(B, 4\)"),
        (dict(initial_states=starts * np.nan, seeds=seeds), NonFiniteError, "initial_states: holds NaN"),
        (dict(initial_states=starts, seeds=[0.7, 1]), OptionError, "seeds: expected non-negative integers"),
        (dict(initial_states=starts, seeds=seeds, horizon=0), OptionError, "horizon: expected an int >= 2"),
        (dict(initial_states=starts, seeds=seeds, workers=0), OptionError, "workers: expected an int >= 1"),
    ]
    for arguments, error, message in cases:
        with pytest.raises(error, match=message):
            collect(tmp_path / "d.npz", config=CONFIG, progress=False, **arguments)
    assert list(tmp_path.iterdir()) == []  # no empty .parts folder left behind


SCRIPT = ("import sys, numpy as np\n"
          "from p2t.envs.collect import collect\n"
          "from p2t.envs.pixel_cartpole import PixelCartPoleConfig\n"
          "starts = np.array(eval(sys.argv[2])); seeds = eval(sys.argv[3])\n"
          "collect(sys.argv[1], starts, seeds, horizon=40, config=PixelCartPoleConfig(height=16, width=20),"
          " progress=False)\n")


def _interrupt_a_real_collection(path, starts, seeds, signal_number, *, after_parts=1, delay=0.0):
    """Start ``collect`` in a new process, wait for ``after_parts`` saved parts and ``delay`` s, signal it."""
    import os
    import subprocess
    import sys
    import time

    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    process = subprocess.Popen([sys.executable, "-c", SCRIPT, str(path), repr(starts.tolist()), repr(seeds.tolist())],
                               env=env, stderr=subprocess.PIPE, text=True)
    parts = path.with_name(path.name + ".parts")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and process.poll() is None:
        if parts.exists() and len(list(parts.glob("*.npz"))) >= after_parts:
            break
        time.sleep(0.002)
    time.sleep(delay)
    assert process.poll() is None, "the collection ended before it could be interrupted"
    process.send_signal(signal_number)
    _, stderr = process.communicate(timeout=60)
    return process.returncode, stderr


def test_sigint_during_a_real_collection_stops_it_and_a_resume_equals_an_uninterrupted_run(tmp_path):
    # A real Ctrl-C just after a part is saved (when renderers used to be torn down by a finaliser,
    # which swallowed the interrupt and let the collection run on to exit 0).
    import signal

    starts, seeds = _starts(6)
    path = tmp_path / "d.npz"
    returncode, stderr = _interrupt_a_real_collection(path, starts, seeds, signal.SIGINT)
    assert returncode != 0 and "KeyboardInterrupt" in stderr
    assert not path.exists()
    resumed = collect(path, starts, seeds, horizon=40, config=CONFIG, progress=False)
    fresh = collect(tmp_path / "fresh.npz", starts, seeds, horizon=40, config=CONFIG, progress=False)
    assert np.array_equal(resumed.images, fresh.images) and np.array_equal(resumed.estimates, fresh.estimates)


def test_sigkill_at_random_points_then_a_resume_equals_an_uninterrupted_run(tmp_path):
    # SIGKILL runs no handler and no finaliser: whatever it leaves (a half-written part's temporary file,
    # parts of other trajectories) must resume into exactly the uninterrupted collection.
    import signal

    starts, seeds = _starts(6)
    path = tmp_path / "d.npz"
    rng = np.random.default_rng(7)  # seeded: the same kill points on every run
    for after_parts in (1, 3):
        returncode, _ = _interrupt_a_real_collection(path, starts, seeds, signal.SIGKILL, after_parts=after_parts,
                                                     delay=float(rng.uniform(0.0, 0.05)))
        assert returncode == -signal.SIGKILL and not path.exists()
    resumed = collect(path, starts, seeds, horizon=40, config=CONFIG, progress=False)
    fresh = collect(tmp_path / "fresh.npz", starts, seeds, horizon=40, config=CONFIG, progress=False)
    assert np.array_equal(resumed.images, fresh.images) and np.array_equal(resumed.estimates, fresh.estimates)
    assert not (tmp_path / "d.npz.parts").exists()


def test_leftovers_of_a_killed_write_are_cleaned_on_resume(tmp_path):
    # What a SIGKILL during a part's write leaves, made deterministic: a temporary file beside the parts,
    # and a truncated part. Both are redone; the folder is removed at the end.
    starts, seeds = _starts(2)
    path = tmp_path / "d.npz"
    parts = tmp_path / "d.npz.parts"
    parts.mkdir()
    (parts / ".000000.npz.abc123.tmp").write_bytes(b"half a zip")
    (parts / "000001.npz").write_bytes(b"PK\x03\x04 truncated")
    resumed = collect(path, starts, seeds, horizon=10, config=CONFIG, progress=False)
    fresh = collect(tmp_path / "fresh.npz", starts, seeds, horizon=10, config=CONFIG, progress=False)
    assert np.array_equal(resumed.images, fresh.images)
    assert not parts.exists()


def test_a_finished_collection_is_reused_only_for_the_same_settings(tmp_path):
    starts, seeds = _starts(2)
    path = tmp_path / "d.npz"
    first = collect(path, starts, seeds, horizon=6, config=CONFIG, progress=False)
    ran = []

    def counting(job):
        ran.append(job[0])
        return collect_module._work(job)

    again = collect(path, starts, seeds, horizon=6, config=CONFIG, progress=False, worker=counting)
    assert ran == [] and np.array_equal(again.images, first.images)
    collect(path, starts, [seeds[0], seeds[1] + 1], horizon=6, config=CONFIG, progress=False, worker=counting)
    assert ran == [0, 1]  # another seed: collected again (parts are only reused by a resume)
    collect(path, starts, seeds, horizon=7, config=CONFIG, progress=False, worker=counting)
    assert ran == [0, 1, 0, 1]


def test_a_dithered_teacher_excites_the_commands_so_the_input_matrix_is_identifiable(tmp_path):
    """Undithered, the commands are ``-K x̂`` exactly (no regression can separate ``B`` from ``A``); dithered, their
    residual from ``-K x̂`` has the excitation's spread, the filter predicted with the noisy command, and the pole
    still stays up. Each trajectory's dither is seeded by its seed: a recollection repeats it."""
    from p2t.envs.teachers import LQGRecipe, lqg_teacher

    starts, seeds = _starts(3)
    plain = collect(tmp_path / "plain.npz", starts, seeds, horizon=90, config=CONFIG, progress=False)
    dithered = collect(tmp_path / "dithered.npz", starts, seeds, horizon=90, config=CONFIG, progress=False,
                       teacher=LQGRecipe(excitation=1.0))
    gain = lqg_teacher(dt=CONFIG.dt, substeps=CONFIG.substeps).K.numpy()
    for demos, spread in ((plain, (0.0, 1e-9)), (dithered, (0.8, 1.2))):
        residual = demos.commanded[..., 0] - np.clip(-(demos.estimates[:, :-1] @ gain.T)[..., 0], -10, 10)
        assert spread[0] <= residual.std() <= spread[1]
    assert np.abs(dithered.true_states[:, -1, 1]).max() < math.radians(10)
    assert dithered.config["teacher"] == "lqg_teacher(excitation=1)" and plain.config["teacher"] == "lqg_teacher()"
    again = collect(tmp_path / "again.npz", starts, seeds, horizon=90, config=CONFIG, progress=False,
                    teacher=LQGRecipe(excitation=1.0))
    np.testing.assert_array_equal(again.commanded, dithered.commanded)
    with pytest.raises(OptionError, match="excitation: expected a finite number >= 0"):
        LQGRecipe(excitation=-1.0)


def test_a_relative_path_is_read_from_the_working_directory_of_the_call(tmp_path, monkeypatch):
    starts, seeds = np.array([[0.05, 0.03, 0.0, 0.0], [-0.05, 0.02, 0.0, 0.0]]), [1, 2]
    first, later = tmp_path / "first", tmp_path / "later"
    first.mkdir()
    later.mkdir()
    monkeypatch.chdir(first)  # the shared pool's workers start here and keep this working directory
    collect("demos.npz", starts, seeds, horizon=5, config=CONFIG, workers=2, progress=False)
    monkeypatch.chdir(later)
    demos = collect("demos.npz", starts, [3, 4], horizon=5, config=CONFIG, workers=2, progress=False)
    assert (later / "demos.npz").is_file() and list(demos.seeds) == [3, 4]
