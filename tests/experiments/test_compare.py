"""``p2t compare``: the tiny comparison through the CLI writes its report; the protocol (a budget of steps,
rates searched by held-out error at the first seed and reused at the others, the held-out split) holds; bad
settings are named."""

import json
import shutil

import pytest
import yaml
from p2t.experiments.cli import main, parse
from p2t.experiments.compare.run import COMPARE_STUDENTS, CompareConfig, held_out_split
from p2t.experiments.compare.students import StudentContext, Trained, closed_form

from p2t_torch import LinearObserver
from tests.experiments.interrupted import assert_same_metrics, kill_when


def test_the_tiny_comparison_runs_every_student_and_writes_its_report(tmp_path, capsys):
    out = tmp_path / "compare"
    assert main(["compare", "--preset", "tiny", "--out", str(out), "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert [row["student"] for row in metrics["rows"]] == COMPARE_STUDENTS.names()
    for row in metrics["rows"]:
        assert row["test"]["rollouts"] == 2 and row["parameters"] > 0 and row["latency_one_ms"] > 0
        assert row["held_out_error"] >= 0 and (row["state_rmse"] is not None or row["command_rmse"] is not None)
        if row["closed_form"]:
            assert row["lr"] is None and row["error_by_lr"] == {} and row["steps"] is None
        else:  # every rate tried, the lowest held-out error kept, the curve checked every 2 of 4 steps
            assert set(row["error_by_lr"]) == {"0.001", "0.003"} and row["steps"] == 4
            assert row["error_by_lr"][str(row["lr"])] == min(row["error_by_lr"].values()) == row["held_out_error"]
            assert [step for step, _ in row["curve"]] == [2, 4] and row["step"] in (2, 4)
    koopman = next(row for row in metrics["rows"] if row["student"] == "deep-koopman")
    assert len(koopman["latent_eigenvalue_moduli"]) == 6
    report = (out / "report.md").read_text()
    assert "| linear | 5 |" in report and "deep-koopman-lqr" in report and (out / "plots" / "compare.png").is_file()
    assert "4 × 16" in report and "Largest moduli" in report
    assert "linear at 5:" in capsys.readouterr().out


def test_later_seeds_reuse_the_first_seeds_rate(tmp_path):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "seeds": [0, 1]}))
    assert main(["compare", "--preset", "tiny", "--out", str(tmp_path / "run"), "--config", str(path), "--quiet"]) == 0
    rows = json.loads((tmp_path / "run" / "metrics.json").read_text())["rows"]
    assert [(row["student"], row["seed"]) for row in rows] == [("linear", 0), ("cloned-cnn", 0), ("cloned-cnn", 1)]
    first, second = rows[1:]
    assert len(first["error_by_lr"]) == 2 and list(second["error_by_lr"]) == [str(first["lr"])]
    assert "| cloned-cnn | 5 |" in (tmp_path / "run" / "report.md").read_text()


def test_the_held_out_split_is_one_per_size_and_never_empty():
    inside, outside = held_out_split(10, 0.2)
    assert len(outside) == 2 and sorted(inside + outside) == list(range(10)) and held_out_split(10, 0.2) == (inside,
                                                                                                            outside)
    assert len(held_out_split(3, 0.01)[1]) == 1
    from p2t_torch.errors import OptionError

    with pytest.raises(OptionError, match="held_out: holding out 2 of 2"):
        held_out_split(2, 0.9)


@pytest.mark.parametrize("settings,message", [
    ({"students": ["linear", "transformer"]}, "students: unknown student 'transformer'"),
    ({"steps": 0}, "steps: expected an int >= 1"),
    ({"lrs": []}, "lrs: expected positive learning rates"),
    ({"seeds": [0, 0]}, "seeds: expected distinct whole numbers"),
    ({"held_out": 1.0}, "held_out: expected a fraction in (0, 1)"),
    ({"sizes": [1]}, "sizes: expected whole numbers >= 2"),
    ({"stride": 0}, "stride: expected an int >= 1"),
    ({"workers": 0}, "workers: expected an int >= 1"),
    ({"devices": 0}, "devices: expected a whole number >= 1 or 'auto'"),
    ({"accelerator": ""}, "accelerator: expected a Lightning accelerator name"),
    ({"pooling": 5}, "pooling: 5 must divide the 'tiny' camera's 24x32 frames"),
    ({"epochs": 3}, "Subcommand 'compare' does not accept option 'epochs'"),
])
def test_bad_compare_settings_end_in_one_line(tmp_path, capsys, settings, message):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump(settings))
    assert main(["compare", "--preset", "tiny", "--out", str(tmp_path / "run"), "--config", str(path)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0]


def test_presets_and_their_experiment():
    main_preset = CompareConfig.preset("main")
    assert main_preset.experiment_config().test == 30 and main_preset.seeds == [0, 1, 2]
    assert len(main_preset.lrs) >= 5  # a rate search worth the name
    paper = CompareConfig.preset("paper")
    assert paper.sizes == [10, 20, 40, 80, 150] and paper.robustness
    with pytest.raises(Exception, match="preset: unknown preset 'huge'"):
        CompareConfig.preset("huge")
    for name in CompareConfig.presets():  # the CLI offers every preset, and its file is the preset
        command, run, settings = parse(["compare", "--preset", name])
        assert settings == CompareConfig.preset(name) and run.out.name == f"compare-{name}"


def test_a_resumed_comparison_keeps_the_finished_rows_and_trains_the_rest(tmp_path, capsys):
    path, out = tmp_path / "settings.yaml", tmp_path / "run"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "seeds": [0, 1]}))
    command = ["compare", "--preset", "tiny", "--out", str(out), "--config", str(path), "--quiet"]
    assert main(command) == 0
    first = json.loads((out / "metrics.json").read_text())
    interrupted = {**first, "rows": first["rows"][:2], "finished": False}
    (out / "metrics.json").write_text(json.dumps(interrupted))
    assert main([*command, "--resume"]) == 0
    resumed = json.loads((out / "metrics.json").read_text())
    assert resumed["finished"] and [row["seed"] for row in resumed["rows"]] == [0, 0, 1]
    assert resumed["rows"][:2] == first["rows"][:2]  # kept as they were, not trained again
    assert resumed["rows"][2]["lr"] == first["rows"][1]["lr"]  # the kept row's rate is reused
    assert resumed["rows"][2]["train_seconds"] != first["rows"][2]["train_seconds"]  # trained again
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "seeds": [0, 1], "workers": 1}))
    assert main([*command, "--resume"]) == 0  # where it runs is not what it measures
    assert json.loads((out / "metrics.json").read_text())["rows"] == resumed["rows"]
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "seeds": [0, 1], "steps": 2}))
    capsys.readouterr()
    assert main([*command, "--resume"]) == 2
    error = capsys.readouterr().err.strip()
    assert "resume:" in error and "other settings (steps)" in error and "\n" not in error


def test_a_comparison_killed_part_way_resumes_to_the_uninterrupted_metrics(tmp_path):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "seeds": [0, 1]}))
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert main(["compare", "--preset", "tiny", "--out", str(whole), "--config", str(path), "--quiet"]) == 0
    shutil.copytree(whole / "data", part / "data")
    command = ["compare", "--preset", "tiny", "--out", str(part), "--config", str(path), "--quiet", "--resume"]

    def rows_written() -> int:
        try:
            return len(json.loads((part / "metrics.json").read_text())["rows"])
        except (OSError, ValueError, KeyError):  # not there yet, or being replaced
            return 0

    kill_when(command, lambda: rows_written() >= 2)
    kept = json.loads((part / "metrics.json").read_text())["rows"]
    assert 2 <= len(kept) < 3
    assert main(command) == 0
    ours, theirs = (json.loads((out / "metrics.json").read_text()) for out in (part, whole))
    assert ours["rows"][:len(kept)] == kept  # kept as they were, not trained again
    assert_same_metrics({k: v for k, v in ours.items() if k != "out"}, {k: v for k, v in theirs.items() if k != "out"})


def test_a_comparison_on_ray_gives_the_local_processes_metrics(tmp_path, local_ray):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "seeds": [0, 1], "workers": 2}))
    runs = {}
    for executor in ("local", "ray"):  # both: two worker processes of one thread each
        runs[executor] = tmp_path / executor
        assert main(["compare", "--preset", "tiny", "--out", str(runs[executor]), "--config", str(path), "--quiet",
                     "--executor", executor]) == 0
    ours, theirs = (json.loads((runs[name] / "metrics.json").read_text()) for name in ("ray", "local"))
    assert [row.pop("device") for row in ours["rows"]] == ["cpu (2 Ray tasks of 1 thread)"] * 3  # where, not what
    assert [row.pop("device") for row in theirs["rows"]] == ["cpu (2 processes of 1 thread)"] * 3
    assert_same_metrics({k: v for k, v in ours.items() if k != "out"}, {k: v for k, v in theirs.items() if k != "out"})


def test_resuming_a_folder_without_its_settings_is_refused(tmp_path):
    from p2t.experiments.compare.run import finished_rows

    from p2t_torch.errors import OptionError

    config = CompareConfig.preset("tiny")
    assert finished_rows(config, tmp_path) == {}  # nothing to resume: a fresh start
    (tmp_path / "metrics.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(OptionError, match="resume: .* has metrics.json but no compare.yaml"):
        finished_rows(config, tmp_path)


def _row(student="linear", seed=0, successes=4, **extra):
    def score(count):
        return {"successes": count, "rollouts": 4, "success_rate": count / 4, "error_median": 0.1}

    return {"student": student, "size": 3, "seed": seed, "frames_of_data": 30, "closed_form": student == "linear",
            "lr": None if student == "linear" else 1e-3, "error_by_lr": {}, "steps": 4, "batch_size": 16,
            "step": None, "held_out_error": 1e-4, "state_rmse": [1e-3, 1e-3, 1e-2, 1e-2], "command_rmse": None,
            "curve": [] if student == "linear" else [[2, 2e-4], [4, 1e-4]], "train_seconds": 0.1,
            "parameters": 10, "latency_one_ms": 0.1, "latency_batch_ms": 1.0, "device": "cpu", "test": score(successes),
            **extra}


def test_the_report_gives_the_spread_over_seeds_and_draws_robustness_bars(tmp_path):
    from matplotlib.image import imread
    from p2t.experiments.compare.run import DISTURBANCES, write_compare_report

    def score(successes):
        return {"successes": successes, "rollouts": 4, "success_rate": successes / 4, "error_median": 0.1}

    seeds = [_row("cnn", 0, 4), _row("cnn", 1, 2), _row("cnn", 2, 0)]
    disturbed = _row(robustness={label: score(k) for k, (label, _) in enumerate(DISTURBANCES)})
    widths = []
    for name, rows in (("plain", [_row(), *seeds]), ("disturbed", [disturbed])):
        metrics = {"rows": rows, "pixel_rl_frames": 1, "test_starts": 4, "experiment": "tiny", "finished": True}
        report = write_compare_report(tmp_path / name, metrics, CompareConfig.preset("tiny")).read_text()
        widths.append(imread(tmp_path / name / "plots" / "compare.png").shape[1])
        assert ("| linear | 4/4 | 0/4 | 1/4 | 2/4 |" in report) == (name == "disturbed")
    assert "| cnn | 3 | 50 ± 41 (0–100) | 3 |" in (tmp_path / "plain" / "report.md").read_text()
    assert "1.00 mm, 0.057°" in (tmp_path / "plain" / "report.md").read_text()
    assert widths[1] > 1.4 * widths[0]  # a third panel: the bars


def test_the_occluded_rollouts_are_split_by_how_much_of_the_pole_stays_in_view(tmp_path):
    from p2t.experiments.compare.run import DISTURBANCES, OCCLUSION, write_compare_report

    scores = {label: {"successes": 2, "rollouts": 4, "success_rate": 0.5, "error_median": 0.1}
              for label, _ in DISTURBANCES}
    scores[OCCLUSION]["success_by_rollout"] = [True, False, True, False]
    metrics = {"rows": [_row(robustness=scores)], "pixel_rl_frames": 1, "test_starts": 4, "experiment": "tiny",
               "finished": True, "pole_visible": [1.0, 1.0, 0.6, 0.2]}
    report = write_compare_report(tmp_path, metrics, CompareConfig.preset("tiny")).read_text()
    assert "| student | all of the pole (2) | at least half (1) | less than half (1) |" in report
    assert "| linear | 1/2 | 1/1 | 0/1 |" in report
    metrics["pole_visible"] = None  # an older run: no split, no error
    assert "all of the pole" not in write_compare_report(tmp_path, metrics, CompareConfig.preset("tiny")).read_text()


def test_the_success_panel_puts_data_sizes_on_a_log_axis_when_they_span_4x():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from p2t.experiments.compare.run import size_axis

    figure, (wide, narrow) = plt.subplots(1, 2)
    size_axis(wide, [10, 20, 40, 80, 150, 10])
    size_axis(narrow, [3, 5])
    assert wide.get_xscale() == "log" and list(wide.get_xticks()) == [10, 20, 40, 80, 150]
    assert [tick.get_text() for tick in wide.get_xticklabels()] == ["10", "20", "40", "80", "150"]
    assert narrow.get_xscale() == "linear" and list(narrow.get_xticks()) == [3, 5]
    plt.close(figure)


@pytest.fixture
def heavy_ridge_student():
    """A new student, added by one registration: the linear observer with 100 times the ridge."""

    @COMPARE_STUDENTS.register("heavy-ridge-linear", closed_form=True)
    def heavy_ridge_linear(context: StudentContext, lr: float) -> Trained:
        height, width = context.image_shape
        context.config = CompareConfig.from_mapping({"ridge": 100 * context.config.ridge}, base=context.config)
        return closed_form(context, lambda: LinearObserver(state_dim=4, obs_dim=height * width, input_dim=1).double())

    yield "heavy-ridge-linear"
    COMPARE_STUDENTS.unregister("heavy-ridge-linear")


def test_a_new_student_is_one_registration(tmp_path, heavy_ridge_student):
    out = tmp_path / "run"
    assert main(["compare", "--preset", "tiny", "--students", f"[linear, {heavy_ridge_student}]", "--out", str(out),
                 "--quiet"]) == 0
    linear, heavy = json.loads((out / "metrics.json").read_text())["rows"]
    assert heavy["student"] == heavy_ridge_student and heavy["lr"] is None  # a closed form: no rate searched
    assert heavy["parameters"] == linear["parameters"] and heavy["test"]["rollouts"] == 2
    assert f"| {heavy_ridge_student} | 5 |" in (out / "report.md").read_text()
    assert heavy_ridge_student in CompareConfig().students  # the default run takes it too


def test_an_unknown_student_is_refused_by_the_registry():
    from p2t_torch.errors import OptionError

    with pytest.raises(OptionError, match="students: unknown student 'transformer'; expected some of"):
        COMPARE_STUDENTS["transformer"]
    with pytest.raises(OptionError, match="'linear' is already registered in compare"):
        COMPARE_STUDENTS.register("linear")(lambda context, lr: None)
