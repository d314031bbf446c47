"""A second, minimal observer written for the tests only: it shows that a new observer needs only its
own module and a registration line to run through fit, the policy, export, certify, saving and the
closed loops (the contract tests in ``tests/p2t_torch/test_contracts.py`` run it)."""

from __future__ import annotations

import torch

from p2t_torch.observers import LinearObserver, Observer, register_observer
from p2t_torch.validation import check_shape


@register_observer("test-pixel-subset")
class PixelSubsetObserver(Observer):
    """A linear observer that reads only the pixels at ``pixels`` (indices into the flattened image)."""

    def __init__(self, *, state_dim: int, obs_dim: int, input_dim: int = 0, pixels: list[int]):
        super().__init__(state_dim=state_dim, obs_dim=obs_dim, input_dim=input_dim)
        self.register_buffer("pixels", torch.as_tensor(pixels, dtype=torch.long))
        self.inner = LinearObserver(state_dim=state_dim, obs_dim=len(pixels), input_dim=input_dim)

    def spec(self) -> dict:
        return {"kind": self.kind, "state_dim": self.state_dim, "obs_dim": self.obs_dim,
                "input_dim": self.input_dim, "pixels": self.pixels.tolist()}

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        return self.inner.advance(x, u, y_next.index_select(1, self.pixels))

    def fit(self, states, inputs, observations, **options) -> PixelSubsetObserver:
        observations = check_shape(observations, (None, None, self.obs_dim), "observations")
        self.inner.fit(states, inputs, observations.index_select(2, self.pixels.to(observations.device)), **options)
        self._fit_report = self.inner.fit_report
        return self

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        return self.inner.internal_dynamics(gain)
