"""An observer reading an encoder's features instead of raw pixels: ``x̂_{k+1} = observer(x̂_k, u_k, E(y_{k+1}))``.

:class:`EncodedObserver` is an :class:`~p2t_torch.observers.Observer` like any other (registered as
``"encoded"``), so :class:`~p2t_torch.OutputFeedbackPolicy`, ``certify``, saving, export and
``envs.closed_loop`` run it unchanged. Its ``obs_dim`` is the encoder's flattened input ``C H W``; with
``C > 1`` frames it reads the stack of the last ``C`` images (fit it on
:func:`~p2t_torch.pixels.stack_frames` of the demonstrations; the policy stacks in closed loop).
Two ways to fit it: :meth:`EncodedObserver.fit` freezes the encoder and runs the inner observer's closed
form on the features; gradient descent (``train.lightning``) trains both end to end.
"""

from __future__ import annotations

from typing import Any

import torch
from p2t.models.encoders import ImageEncoder, encoder_from_spec

from p2t_torch.errors import OptionError
from p2t_torch.observers import Observer, register_observer
from p2t_torch.validation import check_int, check_shape


def encoder_features(encoder: ImageEncoder, observations: torch.Tensor, *, batch_size: int = 1024) -> torch.Tensor:
    """``encoder``'s features of ``observations (B, T, C H W)``, shape ``(B, T, p')``, without gradients, in chunks.

    A flattening encoder hands ``uint8`` frames on unchanged (an observer's fit reads them as ``code / 255``
    and forms its pixel Gram exactly in integers)."""
    batch_size = check_int(batch_size, "batch_size", low=1)
    batch, horizon, _ = observations.shape
    flat = observations.reshape(batch * horizon, -1)
    if encoder.passes_codes and flat.dtype == torch.uint8:
        return flat.reshape(batch, horizon, -1)
    with torch.no_grad():
        chunks = [encoder(flat[start:start + batch_size]) for start in range(0, flat.shape[0], batch_size)]
    return torch.cat(chunks).reshape(batch, horizon, -1)


@register_observer("encoded")
class EncodedObserver(Observer):
    """``encoder`` (images → ``p'`` features) followed by ``observer`` (whose ``obs_dim`` must be ``p'``).

    Args:
        encoder: an :class:`~p2t.models.encoders.ImageEncoder`.
        observer: any observer of :mod:`p2t_torch` (linear, Koopman, ...).

    Raises:
        OptionError: when ``observer.obs_dim`` differs from ``encoder.output_dim``.
    """

    def __init__(self, encoder: ImageEncoder, observer: Observer):
        if not isinstance(encoder, ImageEncoder):
            raise OptionError(f"encoder: expected an ImageEncoder (models.encoders), found {type(encoder).__name__}")
        if not isinstance(observer, Observer):
            raise OptionError(f"observer: expected an Observer (LinearObserver, ...), found {type(observer).__name__}")
        if observer.obs_dim != encoder.output_dim:
            raise OptionError(f"observer: its obs_dim={observer.obs_dim} must equal the encoder's output_dim="
                              f"{encoder.output_dim} ({type(encoder).__name__})")
        super().__init__(state_dim=observer.state_dim, obs_dim=encoder.input_dim, input_dim=observer.input_dim)
        self.encoder = encoder
        self.observer = observer
        self.frames = encoder.frames  # a stack encoder: observations are the last C frames (the policy keeps them)

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "encoder": self.encoder.spec(), "observer": self.observer.spec()}

    @classmethod
    def build(cls, **fields) -> EncodedObserver:
        return cls(encoder_from_spec(fields["encoder"]), Observer.from_spec(fields["observer"]))

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``observer.advance(x, u, E(y_next))`` for flattened intensities ``y_next (B, C H W)``."""
        frames = y_next.reshape(y_next.shape[0], self.encoder.frames, self.encoder.height, self.encoder.width)
        features = self.encoder.encode(frames)
        return self.observer.advance(x, u, features.to(x.dtype))

    @property
    def carried_dim(self) -> int:
        return self.observer.carried_dim

    def lift_estimate(self, x: torch.Tensor) -> torch.Tensor:
        return self.observer.lift_estimate(x)

    def read_estimate(self, carried: torch.Tensor) -> torch.Tensor:
        return self.observer.read_estimate(carried)

    def linear_head(self) -> list[torch.nn.Parameter] | None:
        """The inner observer's linear head, if it has one: linear in it on the encoder's features."""
        return self.observer.linear_head()

    def regressors(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """The inner observer's regressors on ``E(y_next)`` (see :meth:`Observer.linear_head`)."""
        frames = y_next.reshape(y_next.shape[0], self.encoder.frames, self.encoder.height, self.encoder.width)
        return self.observer.regressors(x, u, self.encoder.encode(frames).to(x.dtype))

    def features(self, observations: torch.Tensor, *, batch_size: int = 1024) -> torch.Tensor:
        """The encoder's features of ``observations (B, T, C H W)``, shape ``(B, T, p')`` (:func:`encoder_features`)."""
        return encoder_features(self.encoder, check_shape(observations, (None, None, self.obs_dim), "observations"),
                                batch_size=batch_size)

    def fit(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor,
            **options) -> EncodedObserver:
        """The inner observer's closed-form fit on the frozen encoder's :meth:`features` (``options`` are its)."""
        observations = check_shape(observations, (None, None, self.obs_dim), "observations")
        self._check_observations(observations, "observations")
        self.observer.fit(states, inputs, self.features(observations), **options)
        self.record_fit_report(self.observer.fit_report)
        return self

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        return self.observer.internal_dynamics(gain)


__all__ = ["EncodedObserver", "encoder_features"]
