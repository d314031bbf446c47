"""One configuration system for every experiment: typed setting dataclasses, presets as YAML files.

A setting class is a dataclass whose type hints say what each key takes and whose ``__post_init__`` holds the
domain checks that types cannot say (one line naming the key). Its presets are the YAML files in
``experiments/presets/<PRESETS>/``: ``out`` (the run folder) and the settings that differ from the defaults. The
``p2t`` command line (:mod:`p2t.experiments.cli`) builds its parsers from the same dataclasses, so
``--config FILE``, ``--preset NAME``, overrides of any key and ``--print_config`` work alike in every command.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, ClassVar

import yaml

from p2t_torch.errors import OptionError

PRESETS = Path(__file__).resolve().parent / "presets"
RUN_KEYS = ("out",)  # what a preset file holds besides the settings: the run folder


def check_device(value: Any, name: str = "device") -> str:
    """``"cpu"``, ``"cuda"`` or ``"cuda:N"``, where torch sees that device (one line naming ``name`` otherwise)."""
    import torch

    if not isinstance(value, str) or not (value in ("cpu", "cuda") or (value.startswith("cuda:") and
                                                                        value[5:].isdigit())):
        raise OptionError(f"{name}: expected 'cpu', 'cuda' or 'cuda:N', found {value!r}")
    if value != "cpu":
        index = int(value[5:]) if ":" in value else 0
        if not torch.cuda.is_available() or index >= torch.cuda.device_count():
            raise OptionError(f"{name}: {value!r} asked, but torch sees {torch.cuda.device_count()} CUDA device(s) "
                              "here")
    return value


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in a YAML file, with one-line errors for a missing file, bad YAML or a non-mapping."""
    path = Path(path)
    if not path.is_file():
        raise OptionError(f"config: no such file {str(path)!r}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise OptionError(f"config: {path} is not valid YAML ({str(error).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise OptionError(f"config: {path} must hold a mapping of settings")
    return data


class Settings:
    """YAML reading and writing, and presets, for the experiments' setting dataclasses.

    Subclasses set ``PRESETS``, the folder of their preset files under ``experiments/presets/``.
    """

    PRESETS: ClassVar[str] = ""

    def save(self, path: Path) -> Path:
        path.write_text(yaml.safe_dump(dataclasses.asdict(self), sort_keys=False))
        return path

    @classmethod
    def from_mapping(cls, data: dict[str, Any], base=None, source: str = "settings"):
        """``base`` (default: the class's defaults) with the keys of ``data`` over it; ``env`` merges key by key.

        Raises:
            OptionError: for a key the class does not have, naming it and ``source``.
        """
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise OptionError(f"config: unknown setting(s) {unknown} in {source}; expected some of {sorted(known)}")
        merged = dataclasses.asdict(base or cls())
        if "env" in data:
            env = data.pop("env") or {}
            if not isinstance(env, dict):
                raise OptionError(f"env: expected a mapping of camera and plant settings, found {env!r}")
            merged["env"] = {**merged.get("env", {}), **env}
        merged.update(data)
        return cls(**merged)

    @classmethod
    def load(cls, path: str | Path, base=None):
        """Read YAML; keys it leaves out keep ``base``'s values (default: the class's defaults). A run key
        (``out``) is allowed and ignored: a printed or preset configuration loads as it is."""
        data = {key: value for key, value in read_yaml(path).items() if key not in RUN_KEYS}
        return cls.from_mapping(data, base=base, source=str(path))

    @classmethod
    def presets(cls) -> list[str]:
        """The names of this class's presets (its YAML files)."""
        return sorted(path.stem for path in (PRESETS / cls.PRESETS).glob("*.yaml"))

    @classmethod
    def preset_path(cls, name: str) -> Path:
        """The YAML file of preset ``name``.

        Raises:
            OptionError: for an unknown preset, listing the known ones.
        """
        if name not in cls.presets():
            raise OptionError(f"preset: unknown preset {name!r}; expected one of {cls.presets()}")
        return PRESETS / cls.PRESETS / f"{name}.yaml"

    @classmethod
    def preset(cls, name: str):
        """The settings of preset ``name``."""
        return cls.load(cls.preset_path(name))


__all__ = ["PRESETS", "RUN_KEYS", "Settings", "check_device", "read_yaml"]
