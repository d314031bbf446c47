"""Observer training on the cart-pole's demonstrations: :class:`~p2t.train.training.ObserverTraining` that knows the
teacher, so that ``gain: teacher`` in a config means the LQG teacher of the demonstrations' own camera and plant."""

from __future__ import annotations

import torch
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.balance.pipeline import teacher_gain
from p2t.train.training import ObserverTraining


class CartPoleTraining(ObserverTraining):
    """:class:`~p2t.train.training.ObserverTraining` on stabilisation demonstrations (same arguments)."""

    def teacher_gain(self, demonstrations) -> torch.Tensor:
        stored = demonstrations.config.get("env")
        return teacher_gain(PixelCartPoleConfig.from_dict(stored) if stored else PixelCartPoleConfig())


__all__ = ["CartPoleTraining"]
