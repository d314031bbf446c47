"""The saved-observer format: a fitted observer with what it takes to run and judge it, in one ``.pt`` file.

The file holds plain data only (``torch.load(..., weights_only=True)`` reads it): the observer's
:meth:`~p2t_torch.observers.Observer.spec` and ``state_dict``, the teacher's gain ``K``, the frame size, the
force limit and a free-form ``info`` mapping (the fit's facts).
"""

from __future__ import annotations

import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path

import torch

from p2t_torch.errors import DatasetError, OptionError
from p2t_torch.observers import Observer
from p2t_torch.policy import OutputFeedbackPolicy


@dataclass
class SavedObserver:
    """A fitted observer and what is needed to run and judge it.

    Attributes:
        observer: the fitted observer.
        gain: the teacher's ``K (m, n)``: the policy is ``u = -K x̂``.
        image_shape: ``(H, W)`` of the frames it reads.
        info: the fit's facts (size, variant, solver, certificate, ...), plain data.
        limit: the force limit the unfolded policy clips to (``None``: unclipped; a folded observer has no torque
            to clip).
    """

    observer: Observer
    gain: torch.Tensor
    image_shape: tuple[int, int]
    info: dict = field(default_factory=dict)
    limit: float | None = None

    def policy(self) -> OutputFeedbackPolicy:
        return OutputFeedbackPolicy(self.observer, self.gain, limit=None if self.observer.folded else self.limit)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"spec": self.observer.spec(), "state_dict": self.observer.state_dict(), "gain": self.gain,
                    "image_shape": list(self.image_shape), "input_dim": self.observer.input_dim, "info": self.info,
                    "limit": self.limit}, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> SavedObserver:
        """Read a file written by :meth:`save`.

        Raises:
            OptionError: when there is no such file.
            DatasetError: when the file is not a saved observer.
        """
        path = Path(path)
        if not path.is_file():
            raise OptionError(f"observer: no such file {str(path)!r}")
        try:
            saved = torch.load(path, weights_only=True)
            height, width = saved["image_shape"]
            state = saved["state_dict"]
            # Files from before observers saved their own description hold a 4-state linear observer.
            spec = saved.get("spec") or {"kind": "linear", "state_dim": 4, "obs_dim": height * width,
                                         "input_dim": saved["input_dim"]}
            observer = Observer.from_spec(spec).to(next(v.dtype for v in state.values() if v.is_floating_point()))
            observer.load_state_dict(state)
        except (KeyError, RuntimeError, ValueError, TypeError, EOFError, StopIteration,
                pickle.UnpicklingError) as error:
            raise DatasetError(f"observer: {path} is not a saved observer ({_reason(error)})") from None
        return cls(observer=observer, gain=saved["gain"], image_shape=(height, width), info=saved["info"],
                   limit=saved.get("limit"))


def _reason(error: Exception) -> str:
    """One plain line for why ``torch.load`` refused a file: a pickle that needs code to load (the ``weights_only``
    refusal of a class), not a torch file at all, a missing entry, or torch's first line without terminal codes."""
    if "Unsupported global" in str(error):  # torch's weights_only refusal of a class it would have to import
        return "a pickle that needs code to load, not the plain data SavedObserver.save writes"
    if isinstance(error, pickle.UnpicklingError) or "weights_only" in str(error):
        return "not a torch file"
    if isinstance(error, KeyError) and not isinstance(error.args[0] if error.args else None, str):
        return "not a torch file"  # torch's reader fails on the first byte of a file of another kind
    if isinstance(error, KeyError):
        return f"no {error.args[0]!r} entry"
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(error)).strip()
    return (text.splitlines()[0] if text else type(error).__name__)[:160]


__all__ = ["SavedObserver"]
