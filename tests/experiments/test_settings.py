"""One configuration system: every command takes --preset, --config, overrides and --print_config alike, and a
printed configuration read back is the same run."""

import pytest
import yaml
from p2t.experiments.cli import COMMANDS, main, parse
from p2t.experiments.gradient.cli import CONFIGS
from p2t.experiments.settings import Settings

from p2t_torch.errors import OptionError

EXTRA = {"evaluate": ["--observer", "o.pt"]}  # the one required option
CASES = [(name, preset) for name, command in COMMANDS.items() for preset in command.settings.presets()]


def _printed(capsys, argv) -> str:
    with pytest.raises(SystemExit) as done:
        main([*argv, "--print_config"])
    assert done.value.code in (0, None)
    return capsys.readouterr().out


@pytest.mark.parametrize("name,preset", CASES, ids=[f"{n}-{p}" for n, p in CASES])
def test_a_printed_preset_loads_back_to_the_same_run(name, preset, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # evaluate and report would read a run folder's config.yaml
    argv = [name, "--preset", preset, *EXTRA.get(name, [])]
    printed = _printed(capsys, argv)
    path = tmp_path / "printed.yaml"
    path.write_text(printed)
    _, run, settings = parse(argv)
    _, run_again, settings_again = parse([name, "--config", str(path), *EXTRA.get(name, [])])
    assert settings_again == settings == COMMANDS[name].settings.preset(preset)
    assert vars(run_again) == vars(run)
    assert yaml.safe_load(printed)["out"] == str(run.out)


def test_every_command_has_presets_and_the_paper_defaults():
    for name, command in COMMANDS.items():
        assert "paper" in command.settings.presets(), name
        assert command.settings.preset("paper") == command.settings()  # the paper preset is the defaults


def test_overrides_apply_left_to_right_and_single_camera_keys_merge(tmp_path):
    _, run, settings = parse(["sweep", "--preset", "tiny", "--test", "7", "--env.height", "12", "--sizes", "[2, 4]"])
    assert settings.test == 7 and settings.sizes == [2, 4] and run.out.name == "tiny"
    assert settings.env["height"] == 12 and settings.env["width"] == 32  # the preset's other camera keys stay
    override = tmp_path / "override.yaml"
    override.write_text(yaml.safe_dump({"test": 9, "env": {"width": 16}}))
    _, _, settings = parse(["sweep", "--test", "7", "--preset", "tiny", "--config", str(override)])
    assert settings.test == 9 and (settings.env["height"], settings.env["width"]) == (24, 16)
    _, _, settings = parse(["sweep", "--config", str(override), "--test", "5"])
    assert settings.test == 5


def test_run_options_are_the_same_in_every_command():
    for name in COMMANDS:
        _, run, _ = parse([name, "--out", "runs/x", "--quiet", *EXTRA.get(name, [])])
        assert str(run.out) == "runs/x" and run.quiet is True
    _, run, _ = parse(["compare", "--resume"])
    assert run.resume is True and run.out.name == "compare-paper"


def test_a_run_folders_saved_settings_reproduce_it(tmp_path):
    settings = COMMANDS["sweep"].settings.preset("main")
    settings.save(tmp_path / "config.yaml")
    _, _, again = parse(["sweep", "--config", str(tmp_path / "config.yaml")])
    assert again == settings


def test_domain_checks_and_unknown_presets_are_one_line(capsys):
    assert main(["sweep", "--preset", "huge"]) == 2
    assert "preset: unknown preset 'huge'; expected one of ['full-box', 'main', 'paper', 'tiny']" in \
        capsys.readouterr().err
    assert main(["sweep", "--preset", "tiny", "--box_scale", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "box_scale: expected a finite number > 0" in err[0]
    assert main(["sweep", "--form", "sideways"]) == 2
    assert "form" in capsys.readouterr().err
    with pytest.raises(OptionError, match="preset: unknown preset 'nope'"):
        Settings.preset_path.__func__(COMMANDS["swingup"].settings, "nope")


def test_train_takes_the_same_preset_and_print_config(capsys, tmp_path):
    printed = _printed(capsys, ["train", "--preset", "linear", "--out", str(tmp_path / "run")])
    data = yaml.safe_load(printed)
    assert data["out"] == str(tmp_path / "run") and data["model"]["optimizer"] == "adam"
    assert (CONFIGS / "linear.yaml").is_file()
    assert main(["train", "--preset", "nope"]) == 2
    assert "preset: unknown preset 'nope'; expected one of" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["sweep", "fit", "swingup", "robustness"])
@pytest.mark.parametrize("device,message", [
    ("cuda:99", "device: 'cuda:99' asked, but torch sees"),
    ("gpu", "device: expected 'cpu', 'cuda' or 'cuda:N', found 'gpu'"),
])
def test_every_fitting_command_takes_a_device_and_refuses_one_torch_does_not_see(name, device, message, capsys):
    _, _, settings = parse([name, "--device", "cpu"])
    assert settings.device == "cpu"
    assert main([name, "--device", device, "--out", "runs/never"]) == 2
    assert message in capsys.readouterr().err
