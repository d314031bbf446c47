"""The swing-up experiment runs tiny end to end through the CLI, and refuses bad settings."""

import json
import shutil

import numpy as np
import pytest
from p2t.envs.collect import collect
from p2t.experiments.balance.pipeline import FORCE_LIMIT
from p2t.experiments.cli import main
from p2t.experiments.swingup.evaluation import evaluate, tracking_policy
from p2t.experiments.swingup.report import demos_cell
from p2t.experiments.swingup.run import (
    SWING_UP_RANGES,
    SwingUpConfig,
    collect_demonstrations,
    fit_observer,
    hanging_starts,
    load_or_plan_reference,
    make_observer,
)

from p2t_torch.errors import OptionError
from tests.experiments.interrupted import assert_same_metrics, finished_units, kill_and_resume, run_keeping_output


@pytest.fixture(scope="module")
def tiny_swingup(tmp_path_factory):
    out = tmp_path_factory.mktemp("swingup")
    run_keeping_output(["swingup", "--preset", "tiny", "--out", str(out), "--quiet"], out)
    shutil.copy(out / "metrics.json", out / "uninterrupted.json")  # a test below runs again in this folder
    return out


def test_swingup_runs_tiny_and_writes_its_report(tiny_swingup, capsys):
    out = tiny_swingup
    metrics = json.loads((out / "metrics.json").read_text())
    config = SwingUpConfig.preset("tiny")
    students = [(row["student"], row["size"]) for row in metrics["students"]]
    assert students == [("koopman-authors", 3), ("linear", 3), ("koopman-authors+balance", 3),
                        ("koopman-authors+dagger", 3), ("koopman-authors+relabel", 3), ("koopman-authors", 2)]
    relabel_row = metrics["students"][4]
    assert relabel_row["relabel"] == {"draws": config.relabel_draws, "noise": config.relabel_noise,
                                      "ridge_dynamics": config.relabel_ridge_dynamics}
    assert relabel_row["samples"] == (1 + config.relabel_draws) * metrics["students"][0]["samples"]
    dagger = metrics["students"][3]["dagger"]
    assert dagger["rounds"] == config.dagger_rounds and dagger["rollouts"] == config.dagger_rollouts
    assert len(dagger["round_success"]) == config.dagger_rounds and dagger["transitions"] > 3 * 4
    balance_row = metrics["students"][2]
    assert balance_row["demonstrations"] == 3 + metrics["balance"]["kept"]
    assert metrics["balance"]["kept"] + metrics["balance"]["dropped"] == config.balance_demos
    for row in metrics["students"]:
        assert row["test"]["rollouts"] == config.test and row["fit_seconds"] > 0
    assert metrics["teacher"]["test"]["rollouts"] == config.test
    report = (out / "report.md").read_text()
    assert "| koopman-authors | 3 |" in report and "| teacher (EKF on encoders) |" in report
    assert f"| koopman-authors+balance | {demos_cell(balance_row)} |" in report
    assert "| koopman-authors+dagger | 3 + 2 own rollouts (1 rounds) |" in report
    assert "| koopman-authors+relabel | 3 (+ 1 relabelled copy) |" in report  # the tiny preset: 1 draw
    for name in ("fig5", "filmstrip", "success"):
        assert (out / "plots" / f"{name}.png").stat().st_size > 1000
    assert "teacher (EKF on encoders): success" in (out / "printed.txt").read_text()
    for purpose, count in (("train", config.demonstrations), ("test", config.test)):
        starts, seeds = hanging_starts(config, purpose, count)
        assert metrics["rollouts"][purpose] == {"starts": starts.tolist(), "seeds": seeds}
    lost = [i for i, ok in enumerate(metrics["students"][1]["success"]) if not ok]
    assert f"- linear ({demos_cell(metrics['students'][1])}): {', '.join(map(str, lost)) or 'none'}" in report
    # a second run (one student: its results are not what is checked) reuses the planned reference and the
    # collected demonstrations
    stamps = [(out / name).stat().st_mtime_ns for name in ("reference.npz", "data/train.npz")]
    assert main(["swingup", "--preset", "tiny", "--out", str(out), "--quiet", "--students", "[linear]",
                 "--sizes", "[3]"]) == 0
    assert [(out / name).stat().st_mtime_ns for name in ("reference.npz", "data/train.npz")] == stamps
    # moving the tiny run's demonstrations (their cart reaches the frame's edge) is refused in one line
    assert main(["swingup", "--preset", "tiny", "--out", str(out), "--quiet", "--students", "[linear]",
                 "--sizes", "[3]", "--translate", "1"]) == 2
    assert "would move lit pixels off the frame" in capsys.readouterr().err


def test_a_swingup_killed_after_a_dagger_round_resumes_to_the_uninterrupted_metrics(tiny_swingup, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(tiny_swingup / "data", part / "data")
    for name in ("reference.npz", "reference.json"):
        shutil.copy(tiny_swingup / name, part / name)
    command = ["swingup", "--preset", "tiny", "--out", str(part), "--quiet"]
    _, resumed = kill_and_resume(command, part,
                                 lambda: "student-koopman-authors+dagger-3-round-0.pkl" in finished_units(part))
    assert "student-koopman-authors-2.pkl" in resumed
    ours = json.loads((part / "metrics.json").read_text())
    theirs = json.loads((tiny_swingup / "uninterrupted.json").read_text())
    assert_same_metrics(ours, theirs)


def test_one_rollout_alone_is_that_rollout_of_the_whole_row(tmp_path):
    config = SwingUpConfig.preset("tiny")
    reference = load_or_plan_reference(config, tmp_path)
    demos = collect_demonstrations(config, reference, tmp_path, progress=False)
    observer, _ = fit_observer("linear", demos, config.size, config)
    policy = tracking_policy(observer, reference, FORCE_LIMIT)
    row = evaluate(policy, config, reference, observe="pixels")
    alone = evaluate(policy, config, reference, observe="pixels", indices=[1])
    np.testing.assert_allclose(alone.states[0], row.states[1], atol=1e-6)
    assert alone.score.success[0] == row.score.success[1]


def test_hanging_starts_exact_or_perturbed_and_seeds_apart():
    exact, train_seeds = hanging_starts(SwingUpConfig(start_noise=0.0), "train", 3)
    np.testing.assert_array_equal(exact, np.tile([0.0, np.pi, 0.0, 0.0], (3, 1)))
    perturbed, test_seeds = hanging_starts(SwingUpConfig(start_noise=1.0), "test", 3)
    assert np.abs(perturbed[:, 1] - np.pi).max() > 0 and not set(train_seeds) & set(test_seeds)


def test_students_use_the_swing_up_domain():
    observer = make_observer("koopman-authors", obs_dim=10)
    assert observer.lifted_dim == 48 and make_observer("koopman-paper", obs_dim=10).lifted_dim == 56
    assert not make_observer("koopman-linear-input", obs_dim=10).bilinear
    assert SWING_UP_RANGES[1][1] - SWING_UP_RANGES[1][0] == pytest.approx(2 * np.pi)


@pytest.mark.parametrize(("changes", "match"), [
    ({"students": ["deep"]}, "students"), ({"students": []}, "students"), ({"sizes": [0]}, "sizes"),
    ({"test": 0}, "test"), ({"ridge": -1.0}, "ridge"), ({"planning_limit": 0.0}, "planning_limit"),
    ({"env": {"task": "balance"}}, "task"), ({"test_hold": 3}, "test_hold"),
    ({"relabel_draws": -1}, "relabel_draws"), ({"relabel_noise": -1.0}, "relabel_noise"),
    ({"relabel_ridge_dynamics": -1.0}, "relabel_ridge_dynamics"), ({"swing_excitation": -1.0}, "swing_excitation"),
    ({"translate": -1}, "translate"), ({"translate": 2, "env": {"task": "swingup", "look": "default"}},
                                       "translate: needs the clean look"),
])
def test_bad_settings_name_the_field(changes, match):
    with pytest.raises(OptionError, match=match):
        SwingUpConfig(**changes)


def test_unknown_student_and_bad_teacher():
    with pytest.raises(OptionError, match="students"):
        make_observer("resnet", obs_dim=4)
    with pytest.raises(OptionError, match="teacher"):
        collect("unused.npz", np.zeros((1, 4)), [0], teacher=object())


def test_bad_reference_options_and_a_balance_student_without_its_data():
    from p2t.envs.cartpole_model import CartPoleParameters
    from p2t.envs.swing_up import swing_up_reference

    from p2t_torch.lifting import authors_lifting
    from tests.experiments.test_pipeline import fake_demos

    with pytest.raises(OptionError, match="terminal"):
        swing_up_reference(terminal="100Q")
    with pytest.raises(OptionError, match="planning_limit"):
        swing_up_reference(CartPoleParameters.dm_control(), planning_limit=12.0)
    with pytest.raises(OptionError, match="ranges"):
        authors_lifting([(-1.0, 1.0)])
    with pytest.raises(OptionError, match="balance"):
        fit_observer("koopman-authors+balance", fake_demos(), 2, SwingUpConfig())
    with pytest.raises(OptionError, match="reference"):
        fit_observer("koopman-authors+dagger", fake_demos(), 2, SwingUpConfig())


@pytest.mark.parametrize("student, ridge_dynamics, path", [("linear", 0.0, "lstsq/sufficient-statistics"),
                                                            ("koopman-authors", 1e-2, "lstsq/sufficient-statistics"),
                                                            ("koopman-authors", 0.0, "lstsq"),
                                                            ("koopman-lifted", 1e-2, "lstsq/sufficient-statistics")])
def test_a_moved_student_is_fitted_on_its_demonstrations_and_their_moved_copies(student, ridge_dynamics, path):
    import torch
    from p2t.envs.demonstrations import Demonstrations
    from p2t.envs.pixel_cartpole import rail_metres_per_pixel

    settings = dict(env={**SwingUpConfig().env, "height": 4, "width": 7}, ridge=1e-2, ridge_dynamics=ridge_dynamics)
    config = SwingUpConfig(**settings, translate=1)
    rng = np.random.default_rng(0)
    horizon = 40
    states = rng.normal(size=(3, horizon, 4))
    images = rng.integers(0, 256, size=(3, horizon, 4, 7), dtype=np.uint8)
    images[..., :1] = images[..., -1:] = 0  # the black background at the edges
    demos = Demonstrations(estimates=states, true_states=states, commanded=rng.normal(size=(3, horizon - 1, 1)),
                           applied=rng.normal(size=(3, horizon - 1, 1)), saturated=np.zeros((3, horizon - 1), bool),
                           images=images, seeds=np.arange(3), config={"env": config.env})
    observer, info = fit_observer(student, demos, 2, config)
    # as maps (never written out), but for free Koopman dynamics, whose near-singular Gram the maps would square
    assert observer.fit_report.path == path
    pitch = rail_metres_per_pixel(config.env_config())
    first = demos.select(range(2))
    moved = Demonstrations.concatenate([first.translated(s, pitch) for s in (-1, 0, 1)])
    by_hand, _ = fit_observer(student, moved, len(moved), SwingUpConfig(**settings))
    for mine, theirs in zip(observer.linear_head(), by_hand.linear_head(), strict=True):
        torch.testing.assert_close(mine, theirs, rtol=1e-7, atol=1e-9)
    assert info["translate"] == 1 and info["demonstrations"] == 2 and info["samples"] == 3 * 2 * (horizon - 1)
    assert demos_cell(info) == "2 (+ moved ±1 px)"


def test_the_deep_student_trains_its_keypoint_cnn_through_the_koopman_head():
    from p2t.envs.demonstrations import Demonstrations
    from p2t.models import EncodedObserver

    config = SwingUpConfig(env={**SwingUpConfig().env, "height": 16, "width": 20}, deep_steps=3, deep_batch=96,
                           deep_lrs=[1e-3, 1e-2], ridge_dynamics=1e-3)
    rng = np.random.default_rng(2)
    horizon = 40
    states = rng.normal(size=(5, horizon, 4))
    demos = Demonstrations(estimates=states, true_states=states, commanded=rng.normal(size=(5, horizon - 1, 1)),
                           applied=rng.normal(size=(5, horizon - 1, 1)), saturated=np.zeros((5, horizon - 1), bool),
                           images=rng.integers(0, 256, size=(5, horizon, 16, 20), dtype=np.uint8),
                           seeds=np.arange(5), config={"env": config.env})
    observer, info = fit_observer("keypoints-koopman", demos, 5, config)
    assert isinstance(observer, EncodedObserver) and observer.observer.kind == "koopman"
    assert observer.fit_report.num_samples == 5 * (horizon - 1)  # the head refitted on every demonstration
    deep = info["deep"]
    assert deep["lr"] in config.deep_lrs and set(deep["held_out_error"]) == {"0.001", "0.01"}
    assert deep["held_out_error"][str(deep["lr"])] == min(deep["held_out_error"].values())
    assert info["parameters"] == sum(p.numel() for p in observer.parameters()) > observer.observer.L.numel()
    with pytest.raises(OptionError, match="relabel_ridge_dynamics > 0"):
        free = SwingUpConfig(env=config.env, translate=1, relabel_ridge_dynamics=0.0)
        fit_observer("koopman-authors+relabel", demos, 5, free, reference=object())
    with pytest.raises(OptionError, match="trains on its demonstrations as recorded"):
        fit_observer("keypoints-koopman", demos, 5, SwingUpConfig(env=config.env, translate=1))
    with pytest.raises(OptionError, match="deep_lrs"):
        SwingUpConfig(deep_lrs=[0.0])
    assert "keypoints-koopman" not in SwingUpConfig().students  # trained for minutes: asked for by name


def test_a_swingup_on_ray_gives_the_local_runs_metrics(tiny_swingup, tmp_path, local_ray):
    out = tmp_path / "ray"  # its 6 students are rows: Ray tasks side by side (the tiny preset's 1 worker, 2 CPUs)
    shutil.copytree(tiny_swingup / "data", out / "data")
    for name in ("reference.npz", "reference.json"):
        shutil.copy(tiny_swingup / name, out / name)
    assert main(["swingup", "--preset", "tiny", "--out", str(out), "--quiet", "--executor", "ray"]) == 0
    assert "student-koopman-authors+dagger-3-round-0.pkl" in finished_units(out)  # written by its row's task
    ours = json.loads((out / "metrics.json").read_text())
    assert_same_metrics(ours, json.loads((tiny_swingup / "uninterrupted.json").read_text()))
