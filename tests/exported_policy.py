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
    return many_torques_without_the_package({"policy": (path, x0, images)}, folder)["policy"]


def many_torques_without_the_package(policies: dict[str, tuple[Path, torch.Tensor, torch.Tensor]],
                                     folder: Path) -> dict[str, torch.Tensor]:
    """:func:`torques_without_the_package` of every ``name -> (path, x0, images)``, all in one new interpreter
    (one interpreter start, not one per policy)."""
    torch.save({name: {"path": str(path), "x0": x0, "images": images} for name, (path, x0, images) in policies.items()},
               folder / "data.pt")
    script = textwrap.dedent(f"""
        import sys
        sys.modules["p2t_torch"] = None  # the exported file must not need this package
        import torch
        results = {{}}
        for name, job in torch.load("{folder}/data.pt").items():
            policy = torch.jit.load(job["path"])
            steps = job["images"].shape[1]
            torques = [policy.reset(job["x0"])] + [policy.step(job["images"][:, k]) for k in range(1, steps)]
            results[name] = torch.stack(torques)
        torch.save(results, "{folder}/torques.pt")
    """)
    subprocess.run([sys.executable, "-W", "ignore", "-c", script], check=True)
    return torch.load(folder / "torques.pt")
