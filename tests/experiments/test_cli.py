"""The p2t CLI: a tiny sweep end to end with every artefact; reloading; bad input as one-line errors."""

import argparse
import json
import shutil
import subprocess
import sys

import pytest
import torch
import yaml
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.cli import main

from p2t_torch.saving import SavedObserver
from tests.experiments.interrupted import assert_same_metrics, finished_units, kill_and_resume


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["sweep", "--preset", "tiny", "--out", str(out), "--quiet"]) == 0
    return out


def test_tiny_sweep_writes_every_artefact(tiny_run, capsys):
    for name in ("config.yaml", "data/train.npz", "data/train_default_look.npz", "metrics.json", "report.md",
                 "plots/sweep.png", "plots/heatmaps.png", "plots/heatmaps_dense.png", "plots/heatmaps_sparse.png",
                 "plots/beliefs.png"):
        assert (tiny_run / name).is_file(), name
    metrics = json.loads((tiny_run / "metrics.json").read_text())
    assert {(row["size"], row["variant"]) for row in metrics["sweep"]} == {
        (s, v) for s in (3, 5) for v in ("none", "spectral", "lyapunov")}
    for row in metrics["sweep"]:
        assert 0.0 <= row["test"]["success_rate"] <= 1.0 and row["test"]["rollouts"] == 3
        if row["variant"] == "spectral":
            assert row["spectral_norm"] <= 1.0 + 1e-6
    conditions = [entry["condition"] for entry in metrics["robustness"]]
    assert "occlusion 20%" in conditions and "camera shift 2 px" in conditions and len(conditions) == 8
    best = next(row for row in metrics["sweep"] if (row["size"], row["variant"]) == (
        metrics["best"]["size"], metrics["best"]["variant"]))
    clean = {k: v for k, v in metrics["robustness"][0].items() if k != "condition"}
    assert clean == best["test"]  # the sweep's own test of the shown observer, not a second run of it
    assert set(metrics["seconds"]) >= {"collection", "fitting", "evaluation"}
    report = (tiny_run / "report.md").read_text()
    assert "![sweep](plots/sweep.png)" in report and "## Robustness" in report
    assert metrics["teacher"]["rollouts"] == 3 and 0 <= metrics["teacher_left_limits"] <= 5
    assert "The teacher (LQG on the encoders) from the same test starts" in report
    reading = metrics["gain_reading"]
    assert sum(reading["pixels"].values()) == 24 * 32 and "![sparse heat maps](plots/heatmaps_sparse.png)" in report
    assert "![dense heat maps](plots/heatmaps_dense.png)" in report
    assert reading["sparsest"]["nonzeros"] <= reading["best"]["nonzeros"]
    for name in ("best", "sparsest"):
        for shares in reading[name]["shares"].values():
            assert sum(shares.values()) == pytest.approx(1.0) or reading[name]["nonzeros"] == 0
    for row in metrics["sweep"]:  # the best is within its own margin, so the sparsest never has more gains
        assert row["sparsest"]["nonzeros"] <= row["nonzero_L"]
    assert ExperimentConfig.load(tiny_run / "config.yaml") == ExperimentConfig.preset("tiny")


def test_reloaded_observer_gives_the_same_torques(tiny_run):
    student = SavedObserver.load(tiny_run / "observers" / "none_5.pt")
    again = SavedObserver.load(tiny_run / "observers" / "none_5.pt")
    images = torch.rand(3, 24 * 32, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    start = torch.zeros(3, 4, dtype=torch.float64)
    first, second = student.policy(), again.policy()
    torch.testing.assert_close(first.reset(start), second.reset(start))
    torch.testing.assert_close(first.step(images), second.step(images), rtol=0, atol=0)


def test_fit_and_evaluate_commands(tiny_run, capsys):
    assert main(["fit", "--preset", "tiny", "--out", str(tiny_run), "--size", "4", "--l1", "1e-3", "--quiet"]) == 0
    assert (tiny_run / "observers" / "none_4.pt").is_file()
    assert main(["evaluate", "--out", str(tiny_run), "--observer", str(tiny_run / "observers" / "none_4.pt"),
                 "--test", "2", "--quiet"]) == 0
    summary = json.loads((tiny_run / "evaluations" / "none_4.json").read_text())
    assert summary["rollouts"] == 2
    assert "none_4.pt: success" in capsys.readouterr().out


def one_line_error(capsys, argv, fragment):
    code = main(argv)
    err = capsys.readouterr().err
    assert code != 0 and fragment in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bad_input_is_one_line(tiny_run, tmp_path, capsys):
    one_line_error(capsys, ["report", "--out", str(tmp_path / "nowhere")], "no metrics.json")
    one_line_error(capsys, ["fit", "--preset", "tiny", "--out", str(tmp_path / "empty")], "no such demonstrations file")
    one_line_error(capsys, ["evaluate", "--out", str(tmp_path), "--observer", str(tmp_path / "missing.pt")],
                   "no such file")
    # an observer fitted on 24x32 images cannot read 12x16 frames
    small = tmp_path / "small.yaml"
    small.write_text(yaml.safe_dump({"env": {"height": 12, "width": 16}}))
    one_line_error(capsys, ["evaluate", "--preset", "tiny", "--config", str(small), "--out", str(tmp_path),
                            "--observer", str(tiny_run / "observers" / "none_5.pt")], "fitted on 24x32 images")
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"sizes": [3], "colour": "blue"}))
    one_line_error(capsys, ["sweep", "--config", str(bad), "--out", str(tmp_path / "x")],
                   "Subcommand 'sweep' does not accept option 'colour'")


def test_unknown_option_exits_with_one_line_and_no_traceback():
    done = subprocess.run([sys.executable, "-m", "p2t.experiments.cli", "sweep", "--colour", "blue"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["p2t: error: unrecognized arguments: --colour blue (see p2t --help)"]


def test_help_lists_the_commands(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for command in ("collect", "fit", "evaluate", "sweep", "report", "swingup", "compare", "robustness"):
        assert command in out


def test_a_failed_command_leaves_the_run_and_its_config_as_they_were(tiny_run, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    before = (run / "config.yaml").read_text()
    # the paper preset's camera does not match the run's 24x32 data: refused, config.yaml untouched
    one_line_error(capsys, ["fit", "--out", str(run), "--size", "3"], "holds 24x32 images")
    one_line_error(capsys, ["fit", "--preset", "tiny", "--out", str(run), "--size", "0"],
                   "size: expected at least 1 trajectory, found 0")
    one_line_error(capsys, ["fit", "--preset", "tiny", "--out", str(run), "--size", "99"],
                   "size: 99 trajectories requested, the data hold 5")
    negative = tmp_path / "negative.yaml"
    negative.write_text(yaml.safe_dump({"ridge": -5}))
    one_line_error(capsys, ["fit", "--preset", "tiny", "--config", str(negative), "--out", str(run), "--size", "3"],
                   "ridge: expected a finite number >= 0, found -5")
    garbage = tmp_path / "bad.pt"
    garbage.write_bytes(b"not a saved observer")
    one_line_error(capsys, ["evaluate", "--preset", "tiny", "--out", str(run), "--observer", str(garbage)],
                   "is not a saved observer (not a torch file)")
    pickled = tmp_path / "pickled.pt"
    torch.save({"model": argparse.Namespace(kind="not plain data")}, pickled)  # needs code to unpickle
    assert main(["evaluate", "--preset", "tiny", "--out", str(run), "--observer", str(pickled)]) != 0
    err = capsys.readouterr().err
    assert "is not a saved observer (a pickle that needs code to load" in err and len(err.strip().splitlines()) == 1
    assert "weights_only" not in err and "\x1b[" not in err  # none of torch's advice, no terminal codes
    assert (run / "config.yaml").read_text() == before


@pytest.mark.parametrize("setting,message", [
    ({"ridge": "big"}, "ridge: expected a finite number >= 0, found 'big'"),
    ({"ridge": -5}, "ridge: expected a finite number >= 0"),
    ({"l1_grid": [-1]}, "l1_grid: expected a finite number >= 0, found -1"),
    ({"l1_grid": []}, "l1_grid: expected a non-empty list"),
    ({"box_scale": -1}, "box_scale: expected a finite number > 0"),
    ({"seed": "x"}, "seed: expected an int >= 0, found 'x'"),
    ({"horizon": "x"}, "horizon: expected an int >= 2, found 'x'"),
    ({"robustness": "no"}, "robustness: expected true or false, found 'no'"),
    ({"env": 5}, "env: expected a mapping"),
    ({"env": {"height": -1}}, "height: expected an int >= 1, found -1"),
    ({"env": {"mass_scale": "heavy"}}, "mass_scale: expected a finite number > 0"),
    ({"workers": True}, "workers: expected an int >= 1, found True"),
])
def test_config_values_are_checked_when_read(tmp_path, setting, message):
    from p2t_torch.errors import OptionError

    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump(setting))
    with pytest.raises(OptionError, match=message.replace("(", r"\(").replace("[", r"\[")):
        ExperimentConfig.load(path, base=ExperimentConfig.preset("tiny"))


def test_a_sweep_killed_part_way_resumes_to_the_uninterrupted_metrics(tiny_run, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(tiny_run / "data", part / "data")  # the same collection: the finished units are what is tested
    command = ["sweep", "--preset", "tiny", "--out", str(part), "--quiet"]
    kept, resumed = kill_and_resume(command, part, lambda: len(finished_units(part)) >= 2)
    assert any(name.startswith("cell-") for name in kept) and len(resumed) > len(kept)
    ours, theirs = (json.loads((out / "metrics.json").read_text()) for out in (part, tiny_run))
    assert_same_metrics(ours, theirs)


def test_a_resume_with_other_settings_is_refused_and_a_fresh_run_starts_over(tiny_run, tmp_path, capsys):
    part = tmp_path / "part"
    shutil.copytree(tiny_run / "finished", part / "finished")
    assert main(["sweep", "--preset", "tiny", "--out", str(part), "--quiet", "--resume", "--ridge", "0.5"]) == 2
    error = capsys.readouterr().err.strip()
    assert "resume:" in error and "other settings (ridge)" in error and "\n" not in error
    from p2t.experiments.finished import FinishedWork

    FinishedWork(part, ExperimentConfig.preset("tiny"), resume=False)  # no --resume: nothing kept
    assert finished_units(part) == {}


def test_a_sweep_on_ray_gives_the_local_runs_metrics(tiny_run, tmp_path, local_ray):
    out = tmp_path / "ray"
    shutil.copytree(tiny_run / "data", out / "data")
    assert main(["sweep", "--preset", "tiny", "--out", str(out), "--quiet", "--workers", "2", "--executor", "ray"]) == 0
    ours, theirs = (json.loads((folder / "metrics.json").read_text()) for folder in (out, tiny_run))
    assert_same_metrics(ours, theirs)  # each rollout depends only on its start and seed: not on where it ran
