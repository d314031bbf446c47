"""Deep baselines from pixels: a CNN virtual sensor, a cloned CNN policy and a deep Koopman model.

- :class:`VirtualSensor`: the last ``C`` frames → the state, ``x̂_{k+1} = W E(y_{k-C+2..k+1}) + b``, an
  :class:`~p2t_torch.observers.Observer` without memory of ``x̂_k`` (the teacher's gain closes the loop on
  its output, through :class:`~p2t_torch.OutputFeedbackPolicy`). Its internal dynamics are 0.
- :class:`ClonedPolicy`: the last ``C`` frames → the torque, ``u_k = clip(W E(y_{k-C+1..k}) + b)``,
  behaviour cloning of the teacher (a policy with ``reset``/``step``, exportable).
- :class:`DeepKoopman`: a CNN encoder of the last frames to a latent ``z``, latent dynamics
  ``z' = A z + B u (+ Σ_i u_i C_i z)`` (``A`` free by default, or norm-bounded), and the state read from the
  latent, ``x = D z`` (by default ``D = [I 0]``: the latent's first components are the state);
  :meth:`DeepKoopman.losses` gives state reconstruction, multi-step state prediction and latent linearity on a
  window. In closed loop, :class:`LatentFilterPolicy` runs a steady-state Kalman filter in the learned latent
  model with the encoder as its measurement (:func:`latent_filter_gain`), so the learned dynamics are used,
  and feeds back either the teacher's gain on the decoded state (``K D``) or LQR designed in the latent model
  (:meth:`DeepKoopman.latent_lqr_gain`). :class:`DeepKoopmanObserver` (each frame stack decoded, no memory)
  and :class:`LatentLQRPolicy` (latent LQR on each encoding, no filter) are the memoryless forms.

Encoders are those of :mod:`~p2t.models.encoders` (random initialisation; nothing downloaded).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from p2t.models.encoders import ImageEncoder, encoder_from_spec
from torch import nn

from p2t_torch.control import dlqe, dlqr
from p2t_torch.errors import OptionError
from p2t_torch.observers import Observer, register_observer
from p2t_torch.validation import check_int, check_number


class FrameStackPolicy(nn.Module):
    """Base of the pixel policies that keep the last ``frames`` images: ``reset`` clears the stack,
    ``step(image (B, H W))`` pushes the newest image (the first one fills the stack) and acts on it."""

    def __init__(self, encoder: ImageEncoder, controls: int, limit: float | None):
        super().__init__()
        if not isinstance(encoder, ImageEncoder):
            raise OptionError(f"encoder: expected an ImageEncoder (models.encoders), found {type(encoder).__name__}")
        self.encoder = encoder
        self.frames, self.frame_dim = encoder.frames, encoder.height * encoder.width
        self.controls = check_int(controls, "controls", low=1)
        if limit is not None and not (isinstance(limit, int | float) and limit > 0):
            raise OptionError(f"limit: expected a number > 0 or None, found {limit!r}")
        self.limit = float(limit) if limit is not None else math.inf
        self.register_buffer("stack", torch.zeros(0, encoder.input_dim), persistent=False)

    def push(self, image: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """The frame stack ``(B, C H W)`` after adding ``image (B, H W)`` (uint8 read as ``code / 255``), in
        ``like``'s dtype."""
        intensities = image.to(like.dtype) / 255.0 if image.dtype == torch.uint8 else image.to(like.dtype)
        if self.stack.shape[0] != intensities.shape[0]:
            self.stack = intensities.repeat(1, self.frames)
        else:
            self.stack = torch.cat([self.stack[:, self.frame_dim:], intensities], dim=1)
        return self.stack

    @torch.jit.export
    def reset(self, initial_estimate: torch.Tensor) -> torch.Tensor:
        """Clear the frame stack; the first torques are zero (no frame seen yet)."""
        self.stack = self.stack.new_zeros(0, self.encoder.input_dim)
        return initial_estimate.new_zeros(initial_estimate.shape[0], self.controls)

    def step(self, image: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.step(image)

    def features(self, stack: torch.Tensor) -> torch.Tensor:
        batch = stack.shape[0]
        return self.encoder.encode(stack.reshape(batch, self.frames, self.encoder.height, self.encoder.width))


class ClonedPolicy(FrameStackPolicy):
    """Behaviour cloning: ``u_k = clip(W E(stack_k) + b, ±limit)``; ``reset`` returns zero torques (it has
    seen no frame yet). Train it on ``(stack of y_1..y_k, u_k)`` pairs (:func:`cloning_pairs`)."""

    def __init__(self, encoder: ImageEncoder, controls: int = 1, limit: float | None = None):
        super().__init__(encoder, controls, limit)
        self.head = nn.Linear(encoder.output_dim, self.controls)

    def command(self, stack: torch.Tensor) -> torch.Tensor:
        """Unclipped torques of frame stacks ``(B, C H W)`` (what cloning regresses)."""
        return self.head(self.features(stack))

    @torch.jit.export
    def step(self, image: torch.Tensor) -> torch.Tensor:
        return self.command(self.push(image, self.head.weight)).clamp(-self.limit, self.limit)


def cloning_pairs(observations: torch.Tensor, commands: torch.Tensor, frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(stacks (B (T-1), C p), commands (B (T-1), m))``: the stack of frames up to ``y_k`` with the teacher's
    ``u_k`` (computed from the estimate at ``k``), for ``k = 1..T-1``."""
    from p2t_torch.pixels import stack_frames

    stacks = stack_frames(observations, frames)[:, :-1]
    return stacks.reshape(-1, stacks.shape[-1]), commands.reshape(-1, commands.shape[-1])


@register_observer("virtual-sensor")
class VirtualSensor(Observer):
    """``x̂_{k+1} = W E(stack of y up to y_{k+1}) + b``: an encoder and a linear read-out to the state.

    It ignores ``x̂_k`` and ``u_k`` (no internal dynamics: ``M = 0``). The read-out starts at zero. ``fit``
    freezes the encoder and solves the read-out by ridge least squares on its features.
    """

    def __init__(self, encoder: ImageEncoder, *, state_dim: int = 4, input_dim: int = 1):
        if not isinstance(encoder, ImageEncoder):
            raise OptionError(f"encoder: expected an ImageEncoder (models.encoders), found {type(encoder).__name__}")
        super().__init__(state_dim=state_dim, obs_dim=encoder.input_dim, input_dim=input_dim)
        self.encoder, self.frames = encoder, encoder.frames
        self.readout = nn.Linear(encoder.output_dim, state_dim)
        nn.init.zeros_(self.readout.weight)
        nn.init.zeros_(self.readout.bias)

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "encoder": self.encoder.spec(), "state_dim": self.state_dim,
                "input_dim": self.input_dim}

    @classmethod
    def build(cls, **fields) -> VirtualSensor:
        return cls(encoder_from_spec(fields["encoder"]), state_dim=fields["state_dim"], input_dim=fields["input_dim"])

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        frames = y_next.reshape(y_next.shape[0], self.encoder.frames, self.encoder.height, self.encoder.width)
        return self.readout(self.encoder.encode(frames).to(self.readout.weight.dtype))

    def fit(self, states, inputs, observations, *, ridge: float = 0.0, **options) -> VirtualSensor:
        """Ridge least squares of ``x̂_{k+1}`` on ``[E(y_{k+1}), 1]`` with the encoder frozen."""
        from p2t.models.encoded import encoder_features

        from p2t_torch.observers.fit_report import FitReport

        if options:
            raise OptionError(f"fit: the virtual sensor takes only ridge, found {sorted(options)}")
        ridge = check_number(ridge, "ridge", low=0.0)
        states, inputs, observations, _, _ = self._check_fit_data(states, inputs, observations)
        features = encoder_features(self.encoder, observations).to(torch.float64)[:, 1:]
        features = features.reshape(-1, self.encoder.output_dim)
        targets = states[:, 1:].reshape(-1, self.state_dim).to(torch.float64)
        regressors = torch.cat([features, torch.ones_like(features[:, :1])], dim=1)
        gram = regressors.mT @ regressors
        gram.diagonal()[:-1] += ridge
        solution = torch.linalg.solve(gram, regressors.mT @ targets)  # (p' + 1, n)
        with torch.no_grad():
            self.readout.weight.copy_(solution[:-1].mT.to(self.readout.weight))
            self.readout.bias.copy_(solution[-1].to(self.readout.bias))
        residual = regressors @ solution - targets
        self.record_fit_report(FitReport(
            solver="lstsq", objective=float(residual.square().sum()), iterations=0, seconds=0.0, spectral_norm=0.0,
            spectral_radius=0.0, weighted_norm=None, max_norm=None, gap=0.0, converged=True,
            num_samples=targets.shape[0], kept_pixels=self.encoder.output_dim, gram_path="none",
            gram_path_reason="the read-out's features are floats", path="lstsq"))
        return self

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        return self.readout.weight.new_zeros(self.state_dim, self.state_dim).detach()


class DeepKoopman(nn.Module):
    """``z = E(stack)``, ``z' = A z + B u (+ Σ_i u_i C_i z)``, ``x = D z`` (Lusch et al. 2018, from pixels).

    Args:
        encoder: an :class:`~p2t.models.encoders.ImageEncoder` (its ``output_dim`` is the latent size ``r``).
        state_dim, input_dim: ``n``, ``m``; bilinear: learn the ``u_i C_i z`` terms.
        radius: ``None`` (the default): ``A`` is free, so the latent model can hold the plant's unstable upright
            mode and the cart's integrator; a number ``r > 0``: ``||A||_2 <= r`` by construction
            (``A = r W / max(||W||_2, r)``; ``r < 1`` makes the latent dynamics stable whatever the weights).
        state_in_latent: the latent's first ``n`` components are the state in units of ``state_scale``
            (``D = [diag(σ) 0]``, fixed; needs ``r >= n``), as pykoop lifts the state first; ``False``: a learned
            linear decoder ``D``.
        state_scale: ``σ (n,)``, positive: each state's scale (its spread in the demonstrations, say). The losses
            measure state errors in these units, so a state of small range (an angle of a few degrees) weighs
            as much as one of large range (a velocity), and the latent's state part is of order one. Default: ones.
    """

    def __init__(self, encoder: ImageEncoder, *, state_dim: int = 4, input_dim: int = 1, bilinear: bool = False,
                 radius: float | None = None, state_in_latent: bool = True, state_scale: torch.Tensor | None = None):
        super().__init__()
        if not isinstance(encoder, ImageEncoder):
            raise OptionError(f"encoder: expected an ImageEncoder (models.encoders), found {type(encoder).__name__}")
        self.encoder = encoder
        self.latent_dim = r = encoder.output_dim
        self.state_dim = check_int(state_dim, "state_dim", low=1)
        self.input_dim = check_int(input_dim, "input_dim", low=1)
        self.radius = None if radius is None else check_number(radius, "radius", low=0.0, strict=True)
        if not isinstance(state_in_latent, bool):
            raise OptionError(f"state_in_latent: expected True or False, found {state_in_latent!r}")
        if state_in_latent and r < self.state_dim:
            raise OptionError(f"state_in_latent: the latent ({r}) must hold the {self.state_dim} states; give the "
                              "encoder at least as many outputs")
        self.state_in_latent = state_in_latent
        self.raw_dynamics = nn.Parameter(torch.eye(r) * (1.0 if self.radius is None else 0.9 * min(self.radius, 1.0)))
        self.B = nn.Parameter(torch.zeros(r, self.input_dim))
        self.C = nn.Parameter(torch.zeros(self.input_dim if bilinear else 0, r, r))
        scale = torch.ones(self.state_dim) if state_scale is None else torch.as_tensor(state_scale).float()
        if scale.shape != (self.state_dim,) or not torch.isfinite(scale).all() or (scale <= 0).any():
            raise OptionError(f"state_scale: expected {self.state_dim} positive numbers, found {scale.tolist()}")
        self.register_buffer("state_scale", scale.clone())
        self.decoder = nn.Linear(r, self.state_dim, bias=False)
        if state_in_latent:
            with torch.no_grad():
                self.decoder.weight.copy_(torch.eye(self.state_dim, r) * scale[:, None])
            self.decoder.weight.requires_grad_(False)

    @property
    def A(self) -> torch.Tensor:  # noqa: N802 - the control literature's name
        """The latent dynamics: ``W`` itself, or ``radius · W / max(||W||_2, radius)`` (``||A||_2 <= radius``)."""
        if self.radius is None:
            return self.raw_dynamics
        norm = torch.linalg.matrix_norm(self.raw_dynamics, ord=2)
        return self.raw_dynamics * (self.radius / torch.clamp(norm, min=self.radius))

    def encode(self, stacks: torch.Tensor) -> torch.Tensor:
        """``(..., C H W)`` frame stacks (intensities) → latents ``(..., r)``."""
        shape = stacks.shape[:-1]
        e = self.encoder
        frames = stacks.reshape(-1, e.frames, e.height, e.width)
        return e.encode(frames.to(self.decoder.weight.dtype)).reshape(*shape, self.latent_dim)

    def predict(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One latent step ``A z + B u + Σ_i u_i C_i z``."""
        following = z @ self.A.mT + u @ self.B.mT
        if self.C.shape[0]:
            following = following + torch.einsum("bi,ijk,bk->bj", u, self.C, z)
        return following

    def losses(self, stacks: torch.Tensor, inputs: torch.Tensor, states: torch.Tensor) -> dict[str, torch.Tensor]:
        """Mean losses on windows: ``stacks (b, k+1, C H W)`` intensities, ``inputs (b, k, m)``, ``states (b, k+1, n)``.

        ``reconstruction``: ``||(D z_t - x̂_t) / σ||^2``; ``prediction``: ``||(D z̃_t - x̂_t) / σ||^2`` along the latent
        rollout ``z̃_0 = z_0, z̃_{t+1} = A z̃_t + B u_t``; ``linearity``: ``||z̃_t - z_t||^2`` (``t >= 1``); ``σ``: the
        state scale.
        """
        latents = self.encode(stacks)
        scale = self.state_scale.to(latents)
        reconstruction = ((self.decoder(latents) - states) / scale).square().sum(-1).mean()
        rolled, predicted = latents[:, 0], []
        for t in range(inputs.shape[1]):
            rolled = self.predict(rolled, inputs[:, t])
            predicted.append(rolled)
        predicted = torch.stack(predicted, dim=1)
        prediction = ((self.decoder(predicted) - states[:, 1:]) / scale).square().sum(-1).mean()
        linearity = (predicted - latents[:, 1:]).square().sum(-1).mean()
        return {"reconstruction": reconstruction, "prediction": prediction, "linearity": linearity}

    def latent_lqr_gain(self, q: torch.Tensor, r: torch.Tensor, regularisation: float = 1e-6) -> torch.Tensor:
        """``K_z (m, r)``: ``dlqr(A, B, D^T Q D + ε I, R)``, the LQR of the learned latent model (``u = -K_z z``)."""
        with torch.no_grad():
            a, b, d = (t.detach().to(torch.float64) for t in (self.A, self.B, self.decoder.weight))
            weight = d.mT @ q.to(torch.float64) @ d + regularisation * torch.eye(self.latent_dim, dtype=torch.float64)
            return dlqr(a, b, weight, r.to(torch.float64)).K


@register_observer("deep-koopman")
class DeepKoopmanObserver(Observer):
    """The deep Koopman model read as an observer: ``x̂_{k+1} = D E(stack up to y_{k+1})`` (for the teacher's gain)."""

    def __init__(self, model: DeepKoopman):
        if not isinstance(model, DeepKoopman):
            raise OptionError(f"model: expected a DeepKoopman, found {type(model).__name__}")
        super().__init__(state_dim=model.state_dim, obs_dim=model.encoder.input_dim, input_dim=model.input_dim)
        self.model, self.frames = model, model.encoder.frames

    def spec(self) -> dict[str, Any]:
        m = self.model
        return {"kind": self.kind, "encoder": m.encoder.spec(), "state_dim": m.state_dim, "input_dim": m.input_dim,
                "bilinear": bool(m.C.shape[0]), "radius": m.radius, "state_in_latent": m.state_in_latent}

    @classmethod
    def build(cls, **fields) -> DeepKoopmanObserver:
        encoder = encoder_from_spec(fields.pop("encoder"))
        return cls(DeepKoopman(encoder, **fields))

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        e = self.model.encoder
        latent = e.encode(y_next.reshape(y_next.shape[0], e.frames, e.height, e.width))
        return self.model.decoder(latent.to(self.model.decoder.weight.dtype))

    def fit(self, states, inputs, observations, **options):
        raise OptionError("fit: a deep Koopman model has no closed form; train it with p2t.train.baselines")

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        return self.model.decoder.weight.new_zeros(self.state_dim, self.state_dim).detach()


class LatentLQRPolicy(FrameStackPolicy):
    """``u_k = clip(-K_z E(stack_k), ±limit)`` with ``K_z`` from :meth:`DeepKoopman.latent_lqr_gain`."""

    def __init__(self, model: DeepKoopman, gain: torch.Tensor, limit: float | None = None):
        super().__init__(model.encoder, model.input_dim, limit)
        self.register_buffer("K", torch.as_tensor(gain).to(model.decoder.weight).clone())
        if self.K.shape != (model.input_dim, model.latent_dim):
            raise OptionError(f"gain: expected K_z of shape ({model.input_dim}, {model.latent_dim}), "
                              f"found {tuple(self.K.shape)}")

    @torch.jit.export
    def step(self, image: torch.Tensor) -> torch.Tensor:
        latent = self.features(self.push(image, self.K))
        return (-latent @ self.K.t()).clamp(-self.limit, self.limit)


def latent_filter_gain(model: DeepKoopman, stacks: torch.Tensor, inputs: torch.Tensor, *, trust: float = 1.0,
                       batch_size: int = 1024) -> torch.Tensor:
    """The steady-state Kalman gain ``M (r, r)`` of the latent model with the encoder as its measurement,
    ``z' = A z + B u + w``, ``E(y) = z + v``, from demonstrations:

    ``W`` is the second moment of the one-step latent residuals ``E(y_{t+1}) - (A E(y_t) + B u_t (+ ...))`` over
    ``stacks (B, T, C H W)`` (intensities or ``uint8``) and ``inputs (B, T-1, m)``; ``V = trust · W`` (a larger
    ``trust`` leans on the model's prediction, a smaller one on the encoder). Returns the filter-form gain of
    ``dlqe(A, I, W, V)``, in float64.
    """
    trust = check_number(trust, "trust", low=0.0, strict=True)
    batch, horizon, _ = stacks.shape
    like = model.decoder.weight
    with torch.no_grad():
        flat = stacks.reshape(batch * horizon, -1)
        chunks = [model.encode((flat[i:i + batch_size].to(like.dtype) / 255.0) if flat.dtype == torch.uint8
                               else flat[i:i + batch_size].to(like.dtype)) for i in range(0, flat.shape[0], batch_size)]
        latents = torch.cat(chunks).reshape(batch, horizon, -1).to(torch.float64)
        a, b, c = (t.detach().to(torch.float64) for t in (model.A, model.B, model.C))
        z, u = latents[:, :-1].reshape(-1, model.latent_dim), inputs.reshape(-1, model.input_dim).to(torch.float64)
        predicted = z @ a.mT + u @ b.mT
        if c.shape[0]:
            predicted = predicted + torch.einsum("bi,ijk,bk->bj", u, c, z)
        residual = latents[:, 1:].reshape(-1, model.latent_dim) - predicted
    eye = torch.eye(model.latent_dim, dtype=torch.float64)
    process = residual.mT @ residual / residual.shape[0] + 1e-9 * eye
    return dlqe(a, eye, process, trust * process).filter_gain


class LatentFilterPolicy(FrameStackPolicy):
    """``u_k = clip(-K_z ẑ_k)`` with ``ẑ`` filtered in the learned latent model (the encoder as the measurement):

        ẑ⁻ = A ẑ_{k-1} + B u_{k-1} (+ Σ_i u_i C_i ẑ_{k-1}),    ẑ_k = ẑ⁻ + M (E(stack_k) - ẑ⁻),

    starting from ``ẑ = E(stack)`` at the first frame. ``reset(x̂_0)`` returns ``-K_z [x̂_0 / σ; 0]`` (with the state in
    the latent; zero torques otherwise). The model's matrices are copied at construction.

    Args:
        model: a trained :class:`DeepKoopman`.
        gain: ``K_z (m, r)``: the teacher's gain on the decoded state, ``K D``, or :meth:`DeepKoopman.latent_lqr_gain`.
        filter_gain: ``M (r, r)`` (:func:`latent_filter_gain`).
        limit: ``|u| <= limit``.
    """

    def __init__(self, model: DeepKoopman, gain: torch.Tensor, filter_gain: torch.Tensor, limit: float | None = None):
        if not isinstance(model, DeepKoopman):
            raise OptionError(f"model: expected a DeepKoopman, found {type(model).__name__}")
        super().__init__(model.encoder, model.input_dim, limit)
        like = model.decoder.weight
        r = model.latent_dim
        for name, value, shape in (("K", gain, (model.input_dim, r)), ("M", filter_gain, (r, r))):
            value = torch.as_tensor(value)
            if tuple(value.shape) != shape:
                raise OptionError(f"{'gain' if name == 'K' else 'filter_gain'}: expected shape {shape}, "
                                  f"found {tuple(value.shape)}")
            self.register_buffer(name, value.detach().to(like).clone())
        self.register_buffer("A", model.A.detach().to(like).clone())
        self.register_buffer("B", model.B.detach().to(like).clone())
        self.register_buffer("C", model.C.detach().to(like).clone())
        self.state_dim, self.latent_dim = model.state_dim, r
        self.state_in_latent = model.state_in_latent
        self.register_buffer("state_scale", model.state_scale.detach().to(like).clone())
        self.register_buffer("latent", like.new_zeros(0, r), persistent=False)
        self.register_buffer("last_u", like.new_zeros(0, model.input_dim), persistent=False)

    @torch.jit.export
    def reset(self, initial_estimate: torch.Tensor) -> torch.Tensor:
        self.stack = self.stack.new_zeros(0, self.encoder.input_dim)
        self.latent = self.latent.new_zeros(0, self.latent_dim)
        batch = initial_estimate.shape[0]
        start = initial_estimate.new_zeros(batch, self.latent_dim).to(self.K.dtype)
        if self.state_in_latent:
            start[:, :self.state_dim] = initial_estimate.to(self.K.dtype) / self.state_scale
        self.last_u = (-start @ self.K.t()).clamp(-self.limit, self.limit)
        return self.last_u.to(initial_estimate.dtype)

    @torch.jit.export
    def step(self, image: torch.Tensor) -> torch.Tensor:
        measured = self.features(self.push(image, self.K))
        if self.latent.shape[0] != measured.shape[0]:
            self.latent = measured
        else:
            z, u = self.latent, self.last_u
            predicted = z @ self.A.t() + u @ self.B.t()
            if self.C.shape[0] > 0:
                predicted = predicted + torch.einsum("bi,ijk,bk->bj", u, self.C, z)
            self.latent = predicted + (measured - predicted) @ self.M.t()
        self.last_u = (-self.latent @ self.K.t()).clamp(-self.limit, self.limit)
        return self.last_u


__all__ = ["ClonedPolicy", "DeepKoopman", "DeepKoopmanObserver", "FrameStackPolicy", "LatentFilterPolicy",
           "LatentLQRPolicy", "VirtualSensor", "cloning_pairs", "latent_filter_gain"]
