"""Run an exported policy in a fresh process where ``p2t_torch`` cannot be imported (shared by the tests)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import torch


def torques_without_the_package(path: Path, x0: torch.Tensor, images: torch.Tensor, folder: Path) -> torch.Tensor:
    """``[reset(x0), step(images[:, 1]), ..., step(images[:, T-1])]`` of the TorchScript file ``path``, stacked,
    computed in a new interpreter with ``p2t_torch`` blocked."""
    torch.save({"x0": x0, "images": images}, folder / "data.pt")
    script = textwrap.dedent(f"""
        import sys
        sys.modules["p2t_torch"] = None  # the exported file must not need this package
        import torch
        policy = torch.jit.load("{path}")
        data = torch.load("{folder}/data.pt")
        steps = data["images"].shape[1]
        torques = [policy.reset(data["x0"])] + [policy.step(data["images"][:, k]) for k in range(1, steps)]
        torch.save(torch.stack(torques), "{folder}/torques.pt")
    """)
    subprocess.run([sys.executable, "-W", "ignore", "-c", script], check=True)
    return torch.load(folder / "torques.pt")
