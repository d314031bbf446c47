"""``p2t compare`` in worker processes and under disturbances: trainings side by side give the rows one process
gives, and a run with disturbances records each occluded rollout and how much of the pole it saw."""

import json

import pytest
import yaml
from p2t.experiments.cli import main


def test_trainings_side_by_side_in_workers_match_one_process(tmp_path):
    """Two worker processes give the rows one process gives (to float tolerance: the thread counts differ), and
    a deep Koopman model trained in a worker serves its second controller without training again."""
    runs = {}
    for workers in (1, 2):
        path = tmp_path / f"settings-{workers}.yaml"
        path.write_text(yaml.safe_dump({"students": ["deep-koopman", "deep-koopman-lqr"],
                                        "workers": workers}))
        out = tmp_path / f"run-{workers}"
        assert main(["compare", "--preset", "tiny", "--out", str(out), "--config", str(path), "--quiet"]) == 0
        runs[workers] = json.loads((out / "metrics.json").read_text())["rows"]
    one, two = runs[1], runs[2]
    assert [row["student"] for row in two] == ["deep-koopman", "deep-koopman-lqr"]
    assert two[0]["train_seconds"] == two[1]["train_seconds"] and two[0]["curve"] == two[1]["curve"]
    assert "2 processes of 1 thread" in two[0]["device"] and "threads" in one[0]["device"]
    for mine, theirs in zip(one, two, strict=True):
        assert mine["lr"] == theirs["lr"] and mine["error_by_lr"].keys() == theirs["error_by_lr"].keys()
        assert theirs["held_out_error"] == pytest.approx(mine["held_out_error"], rel=1e-4)
        assert theirs["test"]["successes"] == mine["test"]["successes"]


def test_a_run_with_disturbances_records_each_occluded_rollout_and_the_pole_in_view(tmp_path):
    path, out = tmp_path / "settings.yaml", tmp_path / "run"
    path.write_text(yaml.safe_dump({"students": ["sensor-filter"], "robustness": True, "workers": 1}))
    assert main(["compare", "--preset", "tiny", "--out", str(out), "--config", str(path), "--quiet"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["pole_visible"]) == 2 and all(0 <= v <= 1 for v in metrics["pole_visible"])
    occluded = metrics["rows"][0]["robustness"]["occlusion 10%"]
    assert len(occluded["success_by_rollout"]) == 2 and sum(occluded["success_by_rollout"]) == occluded["successes"]
    assert "by how much of the pole the first frame shows" in (out / "report.md").read_text()
