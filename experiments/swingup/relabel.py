"""Demonstrations relabelled by the teacher's own filter from perturbed estimates: no rollouts, no new data.

A swing-up student fails when its estimate drifts off the teacher's a little near the end of the swing: the
demonstrations, all from one hanging start, show it one thin tube of estimates, and nothing says how an
estimate off that tube should come back. The teacher's filter does say: started at ``x̂_k + δ`` with its
covariance ``P_k``, fed the recorded command ``u_k`` and encoder reading ``e_{k+1}``, its next estimate is
where a good observer goes from that error. Each transition of each demonstration gets ``draws`` such copies::

    (x̂_k + δ, u_k, y_{k+1}) → EKF(x̂_k + δ, P_k; u_k, e_{k+1}),   δ ~ N(0, diag(noise²))

the frame ``y_{k+1}`` unchanged (the world is the same; only the prior is wrong). This is DAgger's label on a
one-step excursion, computed from the demonstrations alone; the student regresses on the originals and the
copies together.
"""

from __future__ import annotations

import numpy as np
import torch
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.swing_up import SwingUpReference
from p2t.envs.teachers import _unwrap, filter_path, swing_up_teacher

from p2t_torch.errors import OptionError

# The perturbation's unit, per component (x, θ, ẋ, θ̇): about the student's estimate error late in the swing
# (measured on design rollouts: 0.002-0.04 m, 0.01-0.05 rad, 0.05-0.1 m/s, 0.06-0.3 rad/s).
NOISE_UNIT = (0.005, 0.01, 0.05, 0.1)


def relabelled_transitions(demos: Demonstrations, reference: SwingUpReference, *, draws: int, noise, seed: int,
                           substeps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The demonstrations' transitions and ``draws`` relabelled copies of each, as two-step windows a fit reads:
    states ``(S, 2, n)``, inputs ``(S, 1, m)``, images ``(S, 2, p)`` uint8, ``S = (1 + draws) B (T - 1)``.

    ``noise``: the standard deviation of ``δ`` per state component ``(n,)``. The filter is the teacher's
    (:func:`~p2t.envs.teachers.swing_up_teacher` on ``reference``); along each demonstration it reproduces the
    recorded estimates, which is checked.

    Raises:
        OptionError: for ``draws < 0``, a negative noise, or demonstrations the teacher's filter does not
            reproduce (another teacher's).
    """
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 0:
        raise OptionError(f"draws: expected a whole number >= 0, found {draws!r}")
    noise = torch.as_tensor(np.asarray(noise, dtype=np.float64))
    estimates = torch.from_numpy(demos.estimates)
    batch, horizon, n = estimates.shape
    if noise.shape != (n,) or not bool(torch.isfinite(noise).all()) or bool((noise < 0).any()):
        raise OptionError(f"noise: expected {n} finite standard deviations >= 0, found {noise.tolist()}")
    readings = torch.from_numpy(demos.encoder_readings())
    commands = torch.from_numpy(demos.commanded)
    teacher = swing_up_teacher(reference, substeps=substeps)
    means, covs = filter_path(teacher, readings.numpy(), demos.commanded)
    if not torch.allclose(means, estimates, rtol=0.0, atol=1e-9):
        raise OptionError("demos: the teacher's filter does not reproduce their estimates (recorded with another "
                          "teacher or reference)")
    codes = torch.from_numpy(demos.observation_codes())
    priors = estimates[:, :-1].reshape(-1, n)
    prior_covs = covs[:, :-1].reshape(-1, n, n)
    inputs = commands.reshape(-1, commands.shape[-1])
    next_readings = readings[:, 1:].reshape(-1, 2)
    now, future = codes[:, :-1].reshape(-1, codes.shape[-1]), codes[:, 1:].reshape(-1, codes.shape[-1])
    starts, targets = [priors], [estimates[:, 1:].reshape(-1, n)]
    generator = torch.Generator().manual_seed(int(seed))
    for _ in range(draws):
        start = priors + noise * torch.randn(priors.shape, generator=generator, dtype=torch.float64)
        teacher.filter.mean, teacher.filter.cov = start.clone(), prior_covs.clone()
        reading = next_readings.clone()
        reading[:, 1] = _unwrap(reading[:, 1], start[:, 1])  # as the teacher unwraps near its estimate
        teacher.filter.step(inputs, reading)
        starts.append(start)
        targets.append(teacher.filter.mean.clone())
    copies = 1 + draws
    states = torch.stack([torch.cat(starts), torch.cat(targets)], dim=1)
    images = torch.stack([now.repeat(copies, 1), future.repeat(copies, 1)], dim=1)
    return states, inputs.repeat(copies, 1).unsqueeze(1), images


__all__ = ["NOISE_UNIT", "relabelled_transitions"]
