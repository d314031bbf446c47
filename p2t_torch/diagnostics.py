"""Diagnostics that show where a learned observer fails: its teacher-forced error against the teacher's estimates."""

from __future__ import annotations

import torch

from p2t_torch.observers.base import Observer
from p2t_torch.pixels import stack_frames
from p2t_torch.validation import check_int, check_shape


def one_step_errors(observer: Observer, states: torch.Tensor, inputs: torch.Tensor | None,
                    observations: torch.Tensor, *, batch_size: int = 4096) -> torch.Tensor:
    """Teacher-forced one-step RMSE per state component, ``(n,)``:

        sqrt(mean_{b,k} (observer(x̂_k, u_k, y_{k+1}) - x̂_{k+1})²),   k = 1..T-1,

    with the teacher's estimates ``x̂`` fed in at every step (so one bad step does not compound).

    Args:
        observer: any :class:`~p2t_torch.observers.Observer`.
        states: the teacher's estimates ``(B, T, n)``; inputs: ``(B, T-1, m)`` or ``None`` (folded).
        observations: ``(B, T, p)`` images (``uint8`` or intensities); for an observer of ``C`` stacked frames,
            single frames ``(B, T, p / C)`` are stacked here as the policy stacks them.
        batch_size: steps evaluated at once.
    """
    batch_size = check_int(batch_size, "batch_size", low=1)
    if observer.frames > 1 and observations.shape[-1] * observer.frames == observer.obs_dim:
        observations = stack_frames(observations, observer.frames)
    observations = check_shape(observations, (None, None, observer.obs_dim), "observations")
    batch, horizon = observations.shape[:2]
    states = check_shape(states, (batch, horizon, observer.state_dim), "states")
    like = observer.parameter_like()
    current = states[:, :-1].reshape(-1, observer.state_dim).to(like.dtype)
    following = states[:, 1:].reshape(-1, observer.state_dim).to(torch.float64)
    controls = None if inputs is None else inputs.reshape(-1, inputs.shape[-1]).to(like.dtype)
    images = observations[:, 1:].reshape(-1, observer.obs_dim)
    squared = torch.zeros(observer.state_dim, dtype=torch.float64)
    with torch.no_grad():
        for start in range(0, current.shape[0], batch_size):
            rows = slice(start, start + batch_size)
            predicted = observer(current[rows], None if controls is None else controls[rows], images[rows])
            squared += (predicted.to(torch.float64).cpu() - following[rows].cpu()).square().sum(0)
    return (squared / max(current.shape[0], 1)).sqrt()


__all__ = ["one_step_errors"]
