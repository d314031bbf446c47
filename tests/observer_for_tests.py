"""Two minimal observers written for the tests only: they show that a new observer needs only its own module
and a registration line to run through fit, the policy, export, certify, saving and the closed loops (the
contract tests in ``tests/p2t_torch/test_contracts.py`` run them). One wraps a linear observer; the other is
fitted by the base class's template fit."""

from __future__ import annotations

import torch

from p2t_torch.observers import LinearObserver, Observer, Regression, register_observer
from p2t_torch.regression import RegressionProblem, Regressors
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
        self.record_fit_report(self.inner.fit_report)
        return self

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        return self.inner.internal_dynamics(gain)


@register_observer("test-static-readout")
class StaticReadoutObserver(Observer):
    """``x̂_{k+1} = L y_{k+1} + d``: the pixels alone, no dynamics (a linear virtual sensor), fitted through the
    base class's template fit: it declares its regression blocks and how it loads a solution, nothing else."""

    def __init__(self, *, state_dim: int, obs_dim: int, input_dim: int = 0):
        super().__init__(state_dim=state_dim, obs_dim=obs_dim, input_dim=input_dim)
        self.L = torch.nn.Parameter(torch.zeros(state_dim, obs_dim))
        self.d = torch.nn.Parameter(torch.zeros(state_dim))

    def spec(self) -> dict:
        return {"kind": self.kind, "state_dim": self.state_dim, "obs_dim": self.obs_dim, "input_dim": self.input_dim}

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        return y_next @ self.L.t() + self.d

    def fit(self, states, inputs, observations, *, l1=0.0, ridge=0.0, solver="auto",
            **solver_options) -> StaticReadoutObserver:
        return self.fit_regression(states, inputs, observations, solver=solver, solver_options=solver_options,
                                   l1=l1, ridge=ridge)

    def regression(self, states, inputs, observations, *, l1: float, ridge: float) -> Regression:
        states, _, observations, _, _ = self._check_fit_data(states, inputs, observations)
        pixels, kept = self._pixel_block(observations, l1=l1, ridge=ridge)
        ones = torch.ones(pixels.values.shape[0], 1, dtype=torch.float64, device=observations.device)
        targets = states[:, 1:].reshape(-1, self.state_dim).to(ones)
        return Regression(RegressionProblem(targets=targets, blocks=[Regressors("offset", ones)], pixels=pixels), kept)

    def load_solution(self, coefficients, pixel_gain, context) -> torch.Tensor:
        self.L.copy_(pixel_gain.to(self.L))
        self.d.copy_(coefficients["offset"][:, 0].to(self.d))
        return self.internal_dynamics().to(pixel_gain)

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        return torch.zeros(self.state_dim, self.state_dim, dtype=self.L.dtype, device=self.L.device)

    def pixel_gains(self) -> list[torch.nn.Parameter]:
        return [self.L]
