"""``p2t train``: a tiny Lightning run through the CLI, its outputs, resume, closed-loop validation, bad input."""

import warnings

import numpy as np
import pytest
import torch
import yaml
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.cli import main
from p2t.experiments.gradient.cli import CONFIGS

from tests.experiments.interrupted import kill_when


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _demonstrations(path, count=6, horizon=12, height=5, width=6):
    rng = np.random.default_rng(0)
    estimates = 0.1 * rng.standard_normal((count, horizon, 4))
    images = (np.clip(0.5 + estimates[:, :, :1, None] + 0.1 * rng.standard_normal((count, horizon, height, width)),
                      0, 1) * 255).astype(np.uint8)
    env = PixelCartPoleConfig(height=height, width=width).to_dict()
    return Demonstrations(estimates=estimates, true_states=estimates.copy(),
                          commanded=rng.standard_normal((count, horizon - 1, 1)),
                          applied=rng.standard_normal((count, horizon - 1, 1)),
                          saturated=np.zeros((count, horizon - 1), dtype=bool), images=images,
                          seeds=np.arange(count), config={"env": env}).save(path)


def _config(tmp_path, epochs=3, **model):
    data = _demonstrations(tmp_path / "demos.npz")
    config = {"seed_everything": 0,
              "trainer": {"default_root_dir": str(tmp_path / "run"), "max_epochs": epochs, "accelerator": "cpu",
                          "enable_progress_bar": False,
                          "callbacks": [{"class_path": "p2t.experiments.gradient.validation.ClosedLoopValidation",
                                         "init_args": {"every_n_epochs": 1, "starts": 2, "preset": "tiny"}}]},
              "model": {"observer": {"class_path": "p2t_torch.LinearObserver",
                                     "init_args": {"state_dim": 4, "obs_dim": 30, "input_dim": 1}},
                        "ridge": 0.1, "l1": 0.01, "lr": 0.01, **model},
              "data": {"path": str(data), "validation": 2, "batch_size": 16}}
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def test_a_tiny_run_writes_checkpoints_logs_and_closed_loop_success(tmp_path, capsys):
    assert main(["train", "--config", str(_config(tmp_path))]) == 0
    run = tmp_path / "run"
    assert (run / "checkpoints" / "last.ckpt").is_file() and (run / "checkpoints" / "best.ckpt").is_file()
    metrics = (run / "logs" / "version_0" / "metrics.csv").read_text()
    assert "val_loss" in metrics and "closed_loop_success" in metrics and "train_objective" in metrics
    assert "trained LinearObserver for 3 epochs" in capsys.readouterr().out


def test_resume_continues_to_the_uninterrupted_result(tmp_path):
    whole = tmp_path / "whole"
    whole.mkdir()
    assert main(["train", "--config", str(_config(whole, epochs=4))]) == 0
    part = tmp_path / "part"
    part.mkdir()
    config = _config(part, epochs=2)
    assert main(["train", "--config", str(config)]) == 0
    assert main(["train", "--config", str(config), "--trainer.max_epochs", "4", "--resume"]) == 0
    ours = torch.load(part / "run" / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    theirs = torch.load(whole / "run" / "checkpoints" / "last.ckpt", weights_only=False)["state_dict"]
    for key, value in theirs.items():
        torch.testing.assert_close(ours[key], value, rtol=0, atol=1e-6, msg=key)


def test_a_run_killed_after_a_checkpoint_resumes_to_the_uninterrupted_result(tmp_path):
    whole = tmp_path / "whole"
    whole.mkdir()
    assert main(["train", "--config", str(_config(whole, epochs=6))]) == 0
    part = tmp_path / "part"
    part.mkdir()
    config = _config(part, epochs=6)
    last = part / "run" / "checkpoints" / "last.ckpt"
    kill_when(["train", "--config", str(config)], last.is_file)
    assert main(["train", "--config", str(config), "--resume"]) == 0
    ours = torch.load(last, weights_only=False)
    theirs = torch.load(whole / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert ours["epoch"] == theirs["epoch"] == 5
    for key, value in theirs["state_dict"].items():
        torch.testing.assert_close(ours["state_dict"][key], value, rtol=0, atol=1e-6, msg=key)


@pytest.mark.parametrize("extra,message", [
    (["--model.lrr", "0.1"], "unrecognized arguments: --model.lrr"),
    (["--model.lr", "abc"], 'Parser key "model.lr"'),
    (["--data.path", "/nonexistent/demos.npz"], "no such demonstrations file"),
    (["--data.validation", "6"], "validation: holding out 6 of 6 trajectories leaves none to train on"),
    (["--model.observer.init_args.obs_dim", "31"], "observer: obs_dim=31, but the demonstrations' frames are 5x6"),
    (["--model.gain", "teacher"], None),  # valid without max_norm: no error
])
def test_bad_settings_end_in_one_line_and_exit_2(tmp_path, capsys, extra, message):
    status = main(["train", "--config", str(_config(tmp_path, epochs=1)), *extra])
    error = capsys.readouterr().err.strip().splitlines()
    if message is None:
        assert status == 0
        return
    assert status == 2 and len(error) == 1 and error[0].startswith("p2t train: error:") and message in error[0]


def test_an_unknown_key_in_the_yaml_is_named(tmp_path, capsys):
    path = _config(tmp_path, epochs=1)
    config = yaml.safe_load(path.read_text())
    config["model"]["sparsity"] = 3
    path.write_text(yaml.safe_dump(config))
    assert main(["train", "--config", str(path)]) == 2
    assert "sparsity" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.yaml")))
def test_the_shipped_configs_parse(name, tmp_path):
    from p2t.experiments.gradient.cli import ObserverCLI
    from p2t.train.datamodule import DemonstrationsDataModule
    from p2t.train.training import ObserverTraining

    cli = ObserverCLI(ObserverTraining, DemonstrationsDataModule, run=False,
                      args=["--config", str(CONFIGS / name), "--trainer.default_root_dir", str(tmp_path)],
                      parser_kwargs={"exit_on_error": False})
    assert cli.model.observer.obs_dim == 20000


def test_the_koopman_config_holds_the_swing_ups_authors_lifting(tmp_path):
    from p2t.experiments.gradient.cli import ObserverCLI
    from p2t.experiments.swingup.config import SWING_UP_RANGES
    from p2t.train.datamodule import DemonstrationsDataModule
    from p2t.train.training import ObserverTraining

    from p2t_torch.lifting import authors_lifting

    cli = ObserverCLI(ObserverTraining, DemonstrationsDataModule, run=False,
                      args=["--config", str(CONFIGS / "koopman-gauss-newton.yaml"),
                            "--trainer.default_root_dir", str(tmp_path)], parser_kwargs={"exit_on_error": False})
    assert cli.model.observer.lifting.spec() == authors_lifting(SWING_UP_RANGES).spec()
    assert (cli.model.l1, cli.model.l1_dynamics, cli.model.optimizer_name) == (2e-3, 1e-3, "gauss-newton")
