"""``p2t``: the experiments' command line, one configuration system for every command.

    p2t collect    [--preset NAME] [--config FILE] [--KEY VALUE ...]   teacher demonstrations (DIR/data/train.npz)
    p2t fit        ... --size 40 --variant none --l1 1e-3              fit one observer
    p2t evaluate   ... --observer DIR/observers/none_40.pt             score a fitted observer in closed loop
    p2t sweep      ... [--resume]                                      the sweep, analysis, plots, robustness, report
    p2t report     ...                                                 (re)write DIR/report.md from DIR/metrics.json
    p2t swingup    ... [--resume]                                      the pixel swing-up (Koopman observers), report
    p2t compare    ... [--resume]                                      the linear observer against deep baselines
    p2t robustness ... [--resume]                                      plain against robust (marginalised) observers
    p2t train      --preset linear | --config FILE                     gradient training in Lightning
    p2t run        --policy FILE (--camera 0 | --video FILE)            a deployed policy on a camera, fixed rate

Every command takes the same options, built from its settings dataclass (:mod:`p2t.experiments.settings`):
``--preset NAME`` (a YAML file of ``experiments/presets/<command>/``; ``p2t train``'s are
``experiments/gradient/configs/``), ``--config FILE`` (YAML over what came before), ``--KEY VALUE`` for any
setting (``--sizes [20,40]``, ``--env.height 24``), applied left to right; ``--print_config`` prints the
resolved settings as YAML, which ``--config`` reads back to the same run; ``--out DIR`` (the run folder,
default the preset's), ``--quiet`` (no progress bars), ``--executor local|ray`` (where the closed loops,
collections and trainings run) and ``--resume`` (keep an interrupted run's finished work). Bad input ends with
a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from jsonargparse import ActionConfigFile, ActionYesNo, ArgumentParser
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.balance.config import VARIANTS, ExperimentConfig
from p2t.experiments.camera.config import CameraRunConfig
from p2t.experiments.compare.config import CompareConfig
from p2t.experiments.robustness.config import RobustnessConfig
from p2t.experiments.settings import Settings
from p2t.experiments.swingup.config import SwingUpConfig

from p2t_torch.errors import OptionError, P2TError


@dataclass(frozen=True)
class Command:
    """A ``p2t`` command: its settings class, its one-line help and the run folder's name prefix."""

    settings: type[Settings]
    help: str
    prefix: str = ""
    resumable: bool = False  # finished work kept with --resume (rows, units, checkpoints); collections always resume


COMMANDS: dict[str, Command] = {
    "collect": Command(ExperimentConfig, "collect teacher demonstrations"),
    "fit": Command(ExperimentConfig, "fit one observer"),
    "evaluate": Command(ExperimentConfig, "score a fitted observer in closed loop"),
    "sweep": Command(ExperimentConfig, "the data-efficiency sweep, analysis, plots, robustness and report",
                     resumable=True),
    "report": Command(ExperimentConfig, "write report.md from a run's metrics.json"),
    "swingup": Command(SwingUpConfig, "the pixel swing-up experiment: teacher, Koopman and linear students",
                       "swingup-", resumable=True),
    "compare": Command(CompareConfig, "the closed-form linear observer against deep baselines, report", "compare-",
                       resumable=True),
    "robustness": Command(RobustnessConfig, "the plain observer against robust (marginalised) fits under occlusion, "
                                            "noise and camera shift, report", "robustness-", resumable=True),
    "run": Command(CameraRunConfig, "a deployed policy on a camera or a video at a fixed rate (Ctrl-C stops it "
                                    "and sends the actuator zero)", "camera-"),
}
RUN_FOLDER_CONFIG = {"evaluate", "report"}  # read the run folder's config.yaml when no preset or file is given


class OneLineParser(ArgumentParser):
    """jsonargparse's parser, raising instead of exiting so that :func:`main` reports one line."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, exit_on_error=False, **kwargs)


def _field_type(hint: Any) -> Any:
    """The type jsonargparse checks a setting against (tuples of image operations travel as their specs)."""
    return list[dict] if typing.get_origin(hint) is tuple else hint


def _default(field: dataclasses.Field) -> Any:
    return field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default


def attribute_docs(cls: type) -> dict[str, str]:
    """``name -> text`` from the ``Attributes:`` section of ``cls``'s docstring (Google style; ``a, b: text``
    documents both), for ``--help``."""
    docs, names, lines = {}, [], (cls.__doc__ or "").splitlines()
    inside = False
    for line in lines:
        stripped = line.strip()
        if stripped == "Attributes:":
            inside = True
            continue
        if not inside:
            continue
        if not stripped or (not line.startswith(" " * 8) and stripped.endswith(":")):
            if not stripped:
                continue
            break
        head, colon, text = stripped.partition(": ")
        if colon and line.startswith(" " * 8) and not line.startswith(" " * 12) and all(
                part.strip().isidentifier() for part in head.split(",")):
            names = [part.strip() for part in head.split(",")]
            for name in names:
                docs[name] = text
        else:
            for name in names:
                docs[name] += " " + stripped
    return docs


def add_settings(parser: ArgumentParser, settings: type[Settings]) -> None:
    """One option per field of ``settings``, typed by its hint; a camera mapping ``env`` gets one per key
    (``--env.height``), so files and overrides change single keys of it."""
    hints = typing.get_type_hints(settings)
    env_hints = typing.get_type_hints(PixelCartPoleConfig)
    docs, env_docs = attribute_docs(settings), attribute_docs(PixelCartPoleConfig)
    for field in dataclasses.fields(settings):
        default = _default(field)
        if field.name == "env" and isinstance(default, dict):
            for key, value in default.items():
                parser.add_argument(f"--env.{key}", type=_field_type(env_hints[key]), default=value,
                                    help=env_docs.get(key, "a camera or plant setting"))
            continue
        parser.add_argument(f"--{field.name}", type=_field_type(hints[field.name]), default=default,
                            help=docs.get(field.name, ""))


def command_parser(name: str) -> ArgumentParser:
    command = COMMANDS[name]
    presets = ", ".join(command.settings.presets())
    parser = OneLineParser(prog=f"p2t {name}", description=f"{command.help}. --preset NAME reads the preset's YAML "
                                                          f"file first (presets: {presets}; default: the paper's).")
    parser.add_argument("--config", action=ActionConfigFile, help="YAML settings over what came before")
    parser.add_argument("--out", type=Path | None, default=None,
                        help=f"run folder (default: runs/{command.prefix}<preset>)")
    parser.add_argument("--quiet", action=ActionYesNo, default=False, help="no progress bars")
    parser.add_argument("--executor", type=Literal["local", "ray"], default="local",
                        help="where the closed loops, collections and trainings run: local spawned processes, or Ray "
                             "(RAY_ADDRESS's cluster, else a local Ray of `workers` CPUs; pip install -e '.[ray]')")
    if command.resumable:
        parser.add_argument("--resume", action=ActionYesNo, default=False,
                            help="keep the finished work an interrupted run of the same settings left in --out")
    if name == "fit":
        parser.add_argument("--size", type=int, default=40, help="training trajectories")
        parser.add_argument("--variant", type=Literal[VARIANTS], default="none")  # type: ignore[valid-type]
        parser.add_argument("--l1", type=float, default=1e-3)
    if name == "evaluate":
        parser.add_argument("--observer", type=Path, required=True, help="a .pt file written by `p2t fit`")
    add_settings(parser, command.settings)
    return parser


def build_parser() -> ArgumentParser:
    parser = OneLineParser(prog="p2t", description="Pixels-to-torques experiments on dm-control's cart-pole. "
                                                  "`p2t train` (gradient training, LightningCLI) has its own --help.")
    commands = parser.add_subcommands(dest="command")
    for name, command in COMMANDS.items():
        commands.add_subcommand(name, command_parser(name), help=command.help)
    return parser


def expand_presets(argv: list[str]) -> tuple[list[str], str]:
    """``argv`` with each ``--preset NAME`` replaced by ``--config <its YAML file>``, and the last preset's name
    (``paper`` without one): presets are plain configuration files."""
    if not argv or argv[0] not in COMMANDS:
        return argv, "paper"
    settings, expanded, name, k = COMMANDS[argv[0]].settings, argv[:1], "paper", 1
    while k < len(argv):
        word = argv[k]
        if word == "--preset" or word.startswith("--preset="):
            if word == "--preset":
                if k + 1 >= len(argv):
                    raise OptionError(f"preset: expected a name, one of {settings.presets()}")
                name, k = argv[k + 1], k + 2
            else:
                name, k = word.split("=", 1)[1], k + 1
            expanded += ["--config", str(settings.preset_path(name))]
            continue
        expanded.append(word)
        k += 1
    return expanded, name


def with_run_folder_config(argv: list[str]) -> list[str]:
    """``evaluate`` and ``report`` without a preset or file start from the run folder's own ``config.yaml``."""
    if argv[:1] and argv[0] in RUN_FOLDER_CONFIG and "--config" not in argv:
        out = next((argv[k + 1] for k in range(len(argv) - 1) if argv[k] == "--out"), None)
        saved = Path(out) / "config.yaml" if out else None
        if saved is not None and saved.is_file():
            return [argv[0], "--config", str(saved), *argv[1:]]
    return argv


def parse(argv: list[str]) -> tuple[str, argparse.Namespace, Settings]:
    """``(command, run options, settings)`` of a command line (the settings checked by their dataclass)."""
    argv, preset = expand_presets(list(argv))
    argv = with_run_folder_config(argv)
    parsed = build_parser().parse_args(argv)
    name = parsed.command
    options = parsed[name].as_dict()
    settings_class = COMMANDS[name].settings
    fields = {field.name for field in dataclasses.fields(settings_class)}
    values = {key: value for key, value in options.items() if key in fields}
    settings = settings_class(**values)  # the domain checks, one line naming the key
    run = argparse.Namespace(**{key: value for key, value in options.items() if key not in fields and key != "config"})
    run.out = Path(run.out) if run.out is not None else Path("runs") / f"{COMMANDS[name].prefix}{preset}"
    return name, run, settings


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:  # LightningCLI parses its own arguments (the same jsonargparse options)
        from p2t.experiments.gradient.cli import train_main

        return train_main(argv[1:])
    try:
        name, run, settings = parse(argv)
        from p2t.envs.worker_pool import use_executor
        from p2t.experiments.commands import run_command

        use_executor(run.executor)

        return run_command(name, run, settings)
    except (P2TError, OSError, argparse.ArgumentError) as error:
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"p2t: error: {message} (see p2t --help)" if isinstance(error, argparse.ArgumentError)
              else f"p2t: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("p2t: interrupted (collections resume where they stopped; rerun with --resume to keep finished work)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
