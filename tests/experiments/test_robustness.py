"""``p2t robustness``: the tiny experiment through the CLI writes its report; bad settings are named."""

import json
import shutil

import pytest
import yaml
from p2t.experiments.cli import main
from p2t.experiments.robustness.run import RobustnessConfig, conditions, disturbance_models

from tests.experiments.interrupted import assert_same_metrics, finished_units, kill_and_resume, run_keeping_output


@pytest.fixture(scope="module")
def tiny_robustness(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust")
    run_keeping_output(["robustness", "--preset", "tiny", "--out", str(out), "--quiet"], out)
    return out


def test_the_tiny_robustness_run_chooses_scores_and_reports(tiny_robustness):
    out = tiny_robustness
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["finished"]
    assert metrics["chosen"] == {"area": 0.1, "probability": 1.0, "std": 10.0}  # the only candidate
    assert [row["condition"] for row in metrics["curves"]] == ["clean", "occlusion 10%", "noise σ=10", "shift 1 px"]
    for row in metrics["curves"]:
        assert row["plain"]["rollouts"] == row["robust"]["rollouts"] == 2
    candidate = metrics["candidates"][0]
    assert set(candidate["validation"]) == {"mean_success", "clean", "occlusion 10%", "noise σ=10"}
    report = (out / "report.md").read_text()
    assert "| occlusion 10% |" in report and (out / "plots" / "robustness.png").is_file()
    assert "chosen: occlusion area 0.1 in 1 of the frames, noise σ 10" in (out / "printed.txt").read_text()


def test_a_robustness_run_killed_part_way_resumes_to_the_uninterrupted_metrics(tiny_robustness, tmp_path):
    part = tmp_path / "part"
    shutil.copytree(tiny_robustness / "data", part / "data")
    command = ["robustness", "--preset", "tiny", "--out", str(part), "--quiet"]
    _, resumed = kill_and_resume(command, part, lambda: "candidate-0.pkl" in finished_units(part))
    assert "condition-3.pkl" in resumed
    ours, theirs = (json.loads((out / "metrics.json").read_text()) for out in (part, tiny_robustness))
    assert_same_metrics(ours, theirs)


def test_the_models_and_conditions_of_a_config():
    models = disturbance_models(0.1, 0.0, (24, 32))
    assert len(models) == 1 and models[0].patch == (8, 10)  # round(sqrt(0.1) * 24), round(sqrt(0.1) * 32)
    assert disturbance_models(0.0, 0.0, (24, 32)) == []
    labels = [label for _, label, _, _ in conditions(RobustnessConfig.preset("main"))]
    assert labels == ["clean", "occlusion 10%", "occlusion 20%", "noise σ=10", "shift 2 px"]


@pytest.mark.parametrize("settings,message", [
    ({"areas": [1.5]}, "areas: expected occluded fractions in [0, 1)"),
    ({"noises": [-1]}, "noises: expected noise levels >= 0"),
    ({"shifts": [0.5]}, 'Parser key "shifts": Expected a <class \'int\'>. Got value: 0.5'),
    ({"stds": []}, "areas, probabilities, stds: the robust fit needs at least one candidate"),
    ({"probabilities": [0.0]}, "probabilities: expected fractions of frames in (0, 1]"),
    ({"strength": 3}, "Subcommand 'robustness' does not accept option 'strength'"),
    ({"mirror": "often"}, 'Parser key "mirror"'),
    ({"translate": -1}, "translate"),
])
def test_bad_robustness_settings_end_in_one_line(tmp_path, capsys, settings, message):
    path = tmp_path / "settings.yaml"
    path.write_text(yaml.safe_dump(settings))
    assert main(["robustness", "--preset", "tiny", "--out", str(tmp_path / "run"), "--config", str(path)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0]


def test_the_plain_and_robust_fits_see_the_mirrors_and_moved_copies_asked_for(tmp_path, monkeypatch):
    import dataclasses

    import p2t.experiments.robustness.run as robustness

    class Stop(Exception):
        pass

    seen = []

    def recorder(demos, **options):
        seen.append(options)
        raise Stop

    monkeypatch.setattr(robustness, "fit_student", recorder)
    config = dataclasses.replace(RobustnessConfig.preset("tiny"), mirror=True, translate=1)
    assert config.experiment_config().mirror and config.experiment_config().translate == 1
    with pytest.raises(Stop):
        robustness.run_robustness(config, tmp_path / "run", progress=False)
    assert seen[0]["mirror"] is True and seen[0]["translate"] == 1


def test_a_robustness_run_on_ray_gives_the_local_runs_metrics(tiny_robustness, tmp_path, local_ray):
    out = tmp_path / "ray"  # its 4 test conditions are rows, each a Ray task (the tiny preset's 1 worker: in turn)
    shutil.copytree(tiny_robustness / "data", out / "data")
    assert main(["robustness", "--preset", "tiny", "--out", str(out), "--quiet", "--executor", "ray"]) == 0
    assert {f"condition-{index}.pkl" for index in range(4)} <= set(finished_units(out))
    ours, theirs = (json.loads((folder / "metrics.json").read_text()) for folder in (out, tiny_robustness))
    assert_same_metrics(ours, theirs)
