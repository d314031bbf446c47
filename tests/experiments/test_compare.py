"""``p2t compare``: the tiny comparison through the CLI writes its report; bad settings are named."""

import json

import pytest
import yaml
from p2t.experiments.cli import main, parse
from p2t.experiments.compare.run import COMPARE_STUDENTS, CompareConfig
from p2t.experiments.compare.students import StudentContext, Trained, closed_form

from p2t_torch import LinearObserver


def test_the_tiny_comparison_runs_every_student_and_writes_its_report(tmp_path, capsys):
    out = tmp_path / "compare"
    assert main(["compare", "--preset", "tiny", "--out", str(out), "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert [row["student"] for row in metrics["rows"]] == COMPARE_STUDENTS.names()
    for row in metrics["rows"]:
        assert row["test"]["rollouts"] == 2 and row["parameters"] > 0 and row["latency_one_ms"] > 0
        assert row["validation_by_lr"] == {}  # one rate (or a closed form): nothing to choose on validation
    report = (out / "report.md").read_text()
    assert "| linear | 3 |" in report and "deep-koopman-lqr" in report and (out / "plots" / "compare.png").is_file()
    assert "linear at 3:" in capsys.readouterr().out


def test_each_learning_rate_is_scored_on_validation_and_the_best_kept(tmp_path):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "lrs": [1e-3, 3e-3], "robustness": False}))
    assert main(["compare", "--preset", "tiny", "--out", str(tmp_path / "run"), "--config", str(path), "--quiet"]) == 0
    linear, cloned = json.loads((tmp_path / "run" / "metrics.json").read_text())["rows"]
    assert linear["validation_by_lr"] == {} and linear["lr"] is None
    rates = cloned["validation_by_lr"]
    assert set(rates) == {"0.001", "0.003"} and all(0 <= v <= 1 for v in rates.values())
    assert rates[str(cloned["lr"])] == max(rates.values())  # ties keep the first rate
    assert cloned["lr"] == 1e-3 or rates["0.003"] > rates["0.001"]


@pytest.mark.parametrize("settings,message", [
    ({"students": ["linear", "transformer"]}, "students: unknown student 'transformer'"),
    ({"epochs": 0}, "epochs: expected an int >= 1"),
    ({"lrs": []}, "lrs: expected positive learning rates"),
    ({"stride": 0}, "stride: expected an int >= 1"),
    ({"checkpoint_every": -1}, "checkpoint_every: expected an int >= 0"),
    ({"epoch_ties": "first"}, 'Parser key "epoch_ties": Expected a typing.Literal[\'later\', \'earlier\']'),
    ({"pooling": 5}, "pooling: 5 must divide the 'tiny' camera's 24x32 frames"),
    ({"baseline": "x"}, "Subcommand 'compare' does not accept option 'baseline'"),
])
def test_bad_compare_settings_end_in_one_line(tmp_path, capsys, settings, message):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump(settings))
    assert main(["compare", "--preset", "tiny", "--out", str(tmp_path / "run"), "--config", str(path)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0]


def test_presets_and_their_experiment():
    assert CompareConfig.preset("main").experiment_config().test == 30
    paper = CompareConfig.preset("paper")
    assert paper.sizes == [10, 20, 40, 80, 150] and paper.checkpoint_every > 0 and paper.epoch_ties == "later"
    assert CompareConfig.preset("main").checkpoint_every == CompareConfig.preset("tiny").checkpoint_every == 0
    search = CompareConfig.preset("search")
    assert len(search.lrs) == 3 and search.epochs > CompareConfig.preset("main").epochs and search.checkpoint_every == 3
    assert search.epoch_ties == "earlier"  # as its committed run
    with pytest.raises(Exception, match="preset: unknown preset 'huge'"):
        CompareConfig.preset("huge")
    for name in CompareConfig.presets():  # the CLI offers every preset, and its file is the preset
        command, run, settings = parse(["compare", "--preset", name])
        assert settings == CompareConfig.preset(name) and run.out.name == f"compare-{name}"


def test_epoch_checks_keep_each_students_best_epoch_and_choose_the_rate_by_it(tmp_path):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn", "deep-koopman", "deep-koopman-lqr"],
                                    "lrs": [1e-3, 3e-3], "epochs": 2, "checkpoint_every": 1, "robustness": False}))
    assert main(["compare", "--preset", "tiny", "--out", str(tmp_path / "run"), "--config", str(path), "--quiet"]) == 0
    rows = json.loads((tmp_path / "run" / "metrics.json").read_text())["rows"]
    assert rows[0]["epoch"] is None and rows[0]["validation_by_epoch"] == {}  # a closed form has no epochs
    for row in rows[1:]:
        by_epoch, by_lr = row["validation_by_epoch"], row["validation_by_lr"]
        assert set(by_epoch) == {"1", "2"} and set(by_lr) == {"0.001", "0.003"}
        assert by_epoch[str(row["epoch"])] == max(by_epoch.values()) == by_lr[str(row["lr"])] == max(by_lr.values())
        assert row["epoch"] == 2 or by_epoch["1"] > by_epoch["2"]  # ties keep the later epoch
    assert "| epoch |" in (tmp_path / "run" / "report.md").read_text()


def test_a_resumed_comparison_keeps_the_finished_rows_and_trains_the_rest(tmp_path, capsys):
    path, out = tmp_path / "settings.yaml", tmp_path / "run"
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "robustness": False}))
    command = ["compare", "--preset", "tiny", "--out", str(out), "--config", str(path), "--quiet"]
    assert main(command) == 0
    first = json.loads((out / "metrics.json").read_text())
    interrupted = {**first, "rows": first["rows"][:1], "finished": False}
    (out / "metrics.json").write_text(json.dumps(interrupted))
    assert main([*command, "--resume"]) == 0
    resumed = json.loads((out / "metrics.json").read_text())
    assert resumed["finished"] and [row["student"] for row in resumed["rows"]] == ["linear", "cloned-cnn"]
    assert resumed["rows"][0] == first["rows"][0]  # kept as it was, not fitted again (its timings are equal)
    assert resumed["rows"][1]["train_seconds"] != first["rows"][1]["train_seconds"]  # trained again
    path.write_text(yaml.safe_dump({"students": ["linear", "cloned-cnn"], "robustness": False, "epochs": 2}))
    capsys.readouterr()
    assert main([*command, "--resume"]) == 2
    error = capsys.readouterr().err.strip()
    assert "resume:" in error and "other settings (epochs)" in error and "\n" not in error


def test_resuming_a_folder_without_its_settings_is_refused(tmp_path):
    from p2t.experiments.compare.run import finished_rows

    from p2t_torch.errors import OptionError

    config = CompareConfig.preset("tiny")
    assert finished_rows(config, tmp_path) == {}  # nothing to resume: a fresh start
    (tmp_path / "metrics.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(OptionError, match="resume: .* has metrics.json but no compare.yaml"):
        finished_rows(config, tmp_path)


def test_the_report_draws_robustness_bars_when_the_rows_were_disturbed(tmp_path):
    from matplotlib.image import imread
    from p2t.experiments.compare.run import DISTURBANCES, write_compare_report

    def score(successes):
        return {"successes": successes, "rollouts": 4, "success_rate": successes / 4, "error_median": 0.1}

    row = {"student": "linear", "size": 3, "frames_of_data": 30, "lr": None, "epoch": None, "train_seconds": 0.1,
           "parameters": 10, "latency_one_ms": 0.1, "latency_batch_ms": 1.0, "test": score(4)}
    disturbed = {**row, "robustness": {label: score(k) for k, (label, _) in enumerate(DISTURBANCES)}}
    widths = []
    for name, rows in (("plain", [row]), ("disturbed", [disturbed])):
        metrics = {"rows": rows, "pixel_rl_frames": 1, "test_starts": 4, "experiment": "tiny", "finished": True}
        report = write_compare_report(tmp_path / name, metrics, CompareConfig.preset("tiny")).read_text()
        widths.append(imread(tmp_path / name / "plots" / "compare.png").shape[1])
        assert ("| linear | 4/4 | 0/4 | 1/4 | 2/4 |" in report) == (name == "disturbed")
    assert widths[1] > 1.4 * widths[0]  # a third panel: the bars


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
        return closed_form(context, LinearObserver(state_dim=4, obs_dim=height * width, input_dim=1).double())

    yield "heavy-ridge-linear"
    COMPARE_STUDENTS.unregister("heavy-ridge-linear")


def test_a_new_student_is_one_registration(tmp_path, heavy_ridge_student):
    out = tmp_path / "run"
    assert main(["compare", "--preset", "tiny", "--students", f"[linear, {heavy_ridge_student}]", "--out", str(out),
                 "--quiet"]) == 0
    linear, heavy = json.loads((out / "metrics.json").read_text())["rows"]
    assert heavy["student"] == heavy_ridge_student and heavy["lr"] is None  # a closed form: no rate searched
    assert heavy["parameters"] == linear["parameters"] and heavy["test"]["rollouts"] == 2
    assert f"| {heavy_ridge_student} | 3 |" in (out / "report.md").read_text()
    assert heavy_ridge_student in CompareConfig().students  # the default run takes it too


def test_an_unknown_student_is_refused_by_the_registry():
    from p2t_torch.errors import OptionError

    with pytest.raises(OptionError, match="students: unknown student 'transformer'; expected some of"):
        COMPARE_STUDENTS["transformer"]
    with pytest.raises(OptionError, match="'linear' is already registered in compare"):
        COMPARE_STUDENTS.register("linear")(lambda context, lr: None)


def test_the_settings_epoch_ties_are_the_callbacks():
    from typing import get_args

    from p2t.experiments.compare.config import EpochTies
    from p2t.train.callbacks import EPOCH_TIES

    assert get_args(EpochTies) == EPOCH_TIES
