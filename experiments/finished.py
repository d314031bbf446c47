"""Finished work of a long run, kept unit by unit so that ``--resume`` after any stop (a SIGKILL included) redoes
only what was not finished.

A unit (a sweep cell, a robustness candidate, a swing-up student, one DAgger round) is computed once and saved in
``out/finished/<key>.pkl`` the moment it is done: written to a temporary file, then renamed, so a kill leaves a
whole file or none. The folder holds the settings it was made with (``settings.yaml``); a resume with settings
that change a result is refused, naming them. Without ``resume`` the folder is cleared first: a fresh run
recomputes everything. Every unit is a pure function of the settings and its seeds (no state carried between
units), so a resumed run's metrics equal an uninterrupted run's in every value but the timings.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from p2t_torch.errors import OptionError

T = TypeVar("T")
EXECUTION = ("accelerator", "devices", "workers", "device")  # where a run executes, not what it measures
FOLDER = "finished"


class FinishedWork:
    """``run(key, compute)``: the unit ``key``'s saved result, or ``compute()`` saved under ``key``.

    Args:
        out: the run folder (``out/finished/`` is created).
        settings: the run's settings dataclass (compared, but for :data:`EXECUTION`, on resume).
        resume: keep what an earlier run of the same settings finished; else start from nothing.

    Raises:
        OptionError: on resume, when ``out`` holds finished work of other settings.
    """

    def __init__(self, out: Path, settings: Any, resume: bool = False):
        if not dataclasses.is_dataclass(settings) or isinstance(settings, type):
            raise OptionError(f"settings: expected a run's settings (a dataclass instance), found "
                              f"{type(settings).__name__}")
        if not isinstance(resume, bool):
            raise OptionError(f"resume: expected True or False, found {resume!r}")
        self.folder = Path(out) / FOLDER
        # through YAML, as saved: tuples read back as lists
        mine = yaml.safe_load(yaml.safe_dump({k: v for k, v in dataclasses.asdict(settings).items()
                                              if k not in EXECUTION}))
        stamp = self.folder / "settings.yaml"
        if resume and stamp.is_file():
            theirs = yaml.safe_load(stamp.read_text()) or {}
            differing = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            if differing:
                raise OptionError(f"resume: {out} holds finished work of other settings ({', '.join(differing)}); "
                                  "give another --out, or leave out --resume to start it again")
        elif self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        for leftover in self.folder.glob(".*.tmp"):  # a write a kill interrupted: never renamed, never read
            leftover.unlink()
        if not stamp.is_file():
            stamp.write_text(yaml.safe_dump(mine, sort_keys=True))
        self.reused: list[str] = []

    def path(self, key: str) -> Path:
        if not isinstance(key, str) or not key or "/" in key or key.startswith("."):
            raise OptionError(f"key: expected a plain file name, found {key!r}")
        return self.folder / f"{key}.pkl"

    def run(self, key: str, compute: Callable[[], T]) -> T:
        self.path(key)  # a bad key is refused first
        if not callable(compute):
            raise OptionError(f"compute: expected a callable that makes the unit, found {type(compute).__name__}")
        if self.has(key):
            return self.load(key)
        return self.save(key, compute())

    def has(self, key: str) -> bool:
        """Whether the unit ``key`` is finished (kept by this run, or by the run it resumes)."""
        return self.path(key).is_file()

    def load(self, key: str):
        """The finished unit ``key`` (noted in :attr:`reused`)."""
        if not self.has(key):
            raise OptionError(f"key: no finished unit {key!r} in {self.folder}")
        with self.path(key).open("rb") as file:
            value = pickle.load(file)
        self.reused.append(key)
        return value

    def save(self, key: str, value: T) -> T:
        """Keep ``value`` as the unit ``key``: written to a temporary file, then renamed; returns ``value``."""
        path = self.path(key)
        handle, temporary = tempfile.mkstemp(dir=self.folder, prefix=f".{key}.", suffix=".tmp")
        with os.fdopen(handle, "wb") as file:
            pickle.dump(value, file, protocol=pickle.HIGHEST_PROTOCOL)
            file.flush()
            os.fsync(file.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # as any file the run writes (mkstemp's is private)
        os.replace(temporary, path)
        return value


def compute_now(key: str, compute: Callable[[], T]) -> T:
    """A stand-in for :meth:`FinishedWork.run` where nothing is kept: ``compute()``."""
    return compute()


__all__ = ["EXECUTION", "FinishedWork", "compute_now"]
