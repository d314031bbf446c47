"""A deployable policy: the TorchScript policy, its preprocessing and its metadata in one file.

:func:`export_deployment` writes the policy (:meth:`~p2t_torch.OutputFeedbackPolicy.export`) with a JSON
document inside it (``p2t.json``): the camera's frame size, the image operations the observer was fitted
with (:meth:`~p2t.envs.image_ops.Pipeline.spec`: plain kinds and numbers), the frame the policy reads, the
control rate, the force limit, the start estimate, the fit report and the package versions. It loads with
torch alone::

    extra = {"p2t.json": ""}
    policy = torch.jit.load("policy.pt", _extra_files=extra)  # reset(x0 (1, 4)), step(frame (1, H*W))
    meta = json.loads(extra["p2t.json"])

:func:`load_deployment` reads it back with the preprocessing rebuilt (what ``p2t run`` uses).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from p2t.envs.demonstrations import package_versions
from p2t.envs.image_ops import ImageOp, Pipeline
from p2t.envs.pixel_cartpole import PixelCartPoleConfig

from p2t_torch.errors import DatasetError, OptionError
from p2t_torch.policy import OutputFeedbackPolicy
from p2t_torch.validation import check_number, check_path

METADATA = "p2t.json"
FORMAT = "p2t_torch.deployment/1"
STATE = ("x", "theta", "x_dot", "theta_dot")


@dataclass
class Deployment:
    """A loaded deployment: the TorchScript ``policy``, its ``preprocessing`` operations and the ``metadata``."""

    policy: torch.jit.ScriptModule
    preprocessing: tuple[ImageOp, ...]
    metadata: dict

    @property
    def rate_hz(self) -> float:
        return float(self.metadata["rate_hz"])

    @property
    def initial_estimate(self) -> np.ndarray:
        return np.asarray(self.metadata["initial_estimate"], dtype=np.float64)

    @property
    def camera_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the frames the preprocessing was fitted on (the camera's, before any operation)."""
        return tuple(self.metadata["camera"])


def export_deployment(policy: OutputFeedbackPolicy, path: str | Path, config: PixelCartPoleConfig, *,
                      rate_hz: float | None = None, initial_estimate=None, fit_report: dict | None = None) -> Path:
    """Write ``policy`` with its preprocessing (``config.image_ops``) and metadata into ``path`` (see the module).

    Args:
        config: the camera settings the observer was fitted with (frame size, image operations, rate).
        rate_hz: the control rate (default ``config.control_rate``).
        initial_estimate: ``x̂_0 (n,)`` the loop starts from (default zeros).
        fit_report: the observer's fit report as plain data (default: the policy's observer's, if fitted).
    """
    if not isinstance(policy, OutputFeedbackPolicy):
        raise OptionError(f"policy: expected an OutputFeedbackPolicy, found {type(policy).__name__}")
    if not isinstance(config, PixelCartPoleConfig):
        raise OptionError(f"config: expected a PixelCartPoleConfig, found {type(config).__name__}")
    shape = config.observation_shape
    if shape[0] * shape[1] != policy.frame_dim:
        raise OptionError(f"config: its frames are {shape[0]}x{shape[1]} = {shape[0] * shape[1]} pixels after the "
                          f"image operations; the policy reads {policy.frame_dim}")
    rate = check_number(config.control_rate if rate_hz is None else rate_hz, "rate_hz", low=0.0, strict=True)
    start = np.zeros(policy.state_dim) if initial_estimate is None else np.asarray(initial_estimate, dtype=float)
    if start.shape != (policy.state_dim,) or not np.isfinite(start).all():
        raise OptionError(f"initial_estimate: expected {policy.state_dim} finite numbers, found {initial_estimate!r}")
    if fit_report is None:
        report = getattr(policy.observer, "_fit_report", None)
        fit_report = report.as_dict() if report is not None else None
    metadata = {"format": FORMAT, "camera": [config.height, config.width], "frame": list(shape),
                "preprocessing": Pipeline(config.image_ops, seed=config.image_seed).spec(),
                "rate_hz": rate, "force_limit": None if math.isinf(policy.limit) else policy.limit,
                "state": list(STATE)[:policy.state_dim] if policy.state_dim == len(STATE) else None,
                "initial_estimate": start.tolist(), "observer": type(policy.observer).__name__,
                "fit_report": fit_report, "env": config.to_dict(), "versions": package_versions()}
    return policy.export(path, extra_files={METADATA: json.dumps(metadata, default=_plain)})


def load_deployment(path: str | Path) -> Deployment:
    """The deployment at ``path`` (:func:`export_deployment`).

    Raises:
        DatasetError: when ``path`` is missing or is not a deployment (a TorchScript file without its metadata).
    """
    path = check_path(path, "path")
    if not path.is_file():
        raise DatasetError(f"path: no such deployment file {str(path)!r}")
    extra = {METADATA: ""}
    try:
        with warnings.catch_warnings():  # TorchScript is deprecated upstream but is what loads without us
            warnings.simplefilter("ignore", FutureWarning)
            policy = torch.jit.load(str(path), _extra_files=extra)
    except (RuntimeError, ValueError):
        raise DatasetError(f"path: {path} is not a TorchScript file (torch.jit.load cannot read it)") from None
    try:
        metadata = json.loads(extra[METADATA])
    except ValueError:
        metadata = None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise DatasetError(f"path: {path} is a TorchScript file without a deployment's metadata ({METADATA}); "
                           "write one with envs.deploy.export_deployment")
    return Deployment(policy=policy, preprocessing=Pipeline.from_spec(metadata["preprocessing"]).ops,
                      metadata=metadata)


def _plain(value):
    """JSON for what a fit report may hold besides plain numbers (tensors, numpy values)."""
    if isinstance(value, torch.Tensor | np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


__all__ = ["Deployment", "FORMAT", "METADATA", "export_deployment", "load_deployment"]
