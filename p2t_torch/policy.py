"""The student: an output-feedback policy ``u = -K x̂`` on a learned observer's own estimate."""

from __future__ import annotations

import copy
import math
import warnings
from pathlib import Path
from typing import Protocol, runtime_checkable

import torch
from torch import nn

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.observers.base import Observer
from p2t_torch.pixels import check_pixel_values
from p2t_torch.validation import as_tensor, check_finite, check_floating, check_path, check_shape


@runtime_checkable
class Policy(Protocol):
    """What a closed loop runs, teachers and students alike: batched ``reset`` and ``step``.

    ``reset(x̂_0 (B, n)) -> u_0 (B, m)`` starts ``B`` loops; ``step(observation (B, p)) -> u (B, m)``
    reads the newest observation (pixels for a student, encoder readings for a teacher) and returns the
    next torques. A policy may expose ``estimate (B, n)``, which a closed loop then records.
    """

    def reset(self, initial_estimate: torch.Tensor) -> torch.Tensor: ...

    def step(self, observation: torch.Tensor) -> torch.Tensor: ...


class OutputFeedbackPolicy(nn.Module):
    """Pixels in, torques out: ``x̂_{k+1} = observer(x̂_k, u_k, y_{k+1})`` and ``u_{k+1} = -K x̂_{k+1}``.

    Any :class:`~p2t_torch.observers.Observer` drives it; for the linear one the update is
    ``x̂_{k+1} = A x̂_k + B u_k + L y_{k+1} + d`` (in the folded form, ``input_dim = 0``, the observer's
    ``A`` already holds ``A - B K`` and ``u`` is not fed back; ``K`` still turns the estimate into the
    torque). A whole batch of closed loops steps at once. The policy holds a frozen copy of the
    observer, so it is self-contained (later fits do not change it) and scripts with :meth:`export`.

    With a ``limit`` the torque is ``u = clip(-K x̂, -limit, limit)``, and in the unfolded form that
    clipped torque is what the observer feeds back: the actuator's saturation, modelled as the teacher's
    controller does (fit such an observer on the teacher's clipped commands). The folded form cannot
    represent saturation: its ``A - B K`` assumes the unclipped ``u``.

    An observer that was never fitted nor trained is accepted (its zero parameters hold the estimate at ``d = 0``):
    gradient training validates its policy from the first step, before any update. :func:`~p2t_torch.certify`
    refuses such an observer.

    Args:
        observer: a (fitted) observer.
        gain: ``K``, shape ``(m_u, n)``, with ``u = -K x̂``; ``m_u`` must equal ``input_dim`` unless folded.
        limit: actuator limit ``> 0`` on each torque, or ``None``.
    """

    def __init__(self, observer: Observer, gain: torch.Tensor, limit: float | None = None):
        super().__init__()
        if not isinstance(observer, Observer):
            raise OptionError(f"observer: expected an Observer (LinearObserver, ...), found {type(observer).__name__}")
        gain = as_tensor(gain, "gain")
        if gain.ndim != 2:
            raise ShapeError(f"gain: expected a matrix K of shape (m, n), found shape {tuple(gain.shape)}")
        n = observer.state_dim
        controls = gain.shape[0] if observer.folded else observer.input_dim
        gain = check_finite(check_floating(check_shape(gain, (controls, n), "gain"), "gain"), "gain")
        self.observer = copy.deepcopy(observer).requires_grad_(False)
        like = self.observer.parameter_like().detach()
        self.register_buffer("K", gain.detach().to(like).clone())
        self.folded = bool(observer.folded)
        self.obs_dim = int(observer.obs_dim)
        self.frames = int(observer.frames)  # an observer of frame stacks: the policy keeps the last `frames`
        self.frame_dim = self.obs_dim // self.frames
        self.state_dim = int(n)
        if limit is not None and not (isinstance(limit, int | float) and limit > 0):
            raise OptionError(f"limit: expected a number > 0 or None, found {limit!r}")
        self.limit = float(limit) if limit is not None else math.inf  # a float: TorchScript-friendly
        self.register_buffer("estimate", like.new_zeros(0, n), persistent=False)
        # what the observer carries between steps (the estimate itself, or a lifted state it reads x̂ from)
        self.register_buffer("carried", like.new_zeros(0, int(observer.carried_dim)), persistent=False)
        self.register_buffer("last_control", like.new_zeros(0, controls), persistent=False)
        self.register_buffer("stack", like.new_zeros(0, self.obs_dim), persistent=False)  # the last frames

    @torch.jit.export
    def reset(self, initial_estimate: torch.Tensor) -> torch.Tensor:
        """Start ``B`` closed loops at ``x̂_0``, shape ``(B, n)``; returns the first torques ``-K x̂_0 (B, m)``."""
        if not torch.jit.is_scripting():
            initial_estimate = check_floating(check_shape(initial_estimate, (None, self.state_dim),
                                                          "initial_estimate"), "initial_estimate")
            if initial_estimate.shape[0] == 0:
                raise ShapeError("initial_estimate: expected at least one closed loop, found shape "
                                 f"{tuple(initial_estimate.shape)}")
            check_finite(initial_estimate, "initial_estimate")
        self.estimate = initial_estimate.to(self.K)
        self.carried = self.observer.lift_estimate(self.estimate)
        self.stack = self.K.new_zeros(0, self.obs_dim)
        self._clock(True)
        self.last_control = self._torque(self.estimate)
        return self.last_control

    @torch.jit.export
    def step(self, image: torch.Tensor) -> torch.Tensor:
        """Read the newest images ``y_{k+1}``, shape ``(B, p)`` flattened; return the torques ``u_{k+1} (B, m)``.

        For an observer of ``C``-frame stacks, ``p`` is one frame's size and the policy passes the stack of the
        last ``C`` images (the first image repeated until ``C`` have been seen).

        Images are intensities, or ``uint8`` codes read as ``code / 255`` (as in :mod:`p2t_torch.pixels`).
        A non-finite image, or 8-bit frames passed as floats, are refused before they reach the actuator
        (in Python; the exported TorchScript policy does not check).

        Raises:
            OptionError: before :meth:`reset`, or for 8-bit frames as floats.
            NonFiniteError: for NaN or Inf pixels.
        """
        if not torch.jit.is_scripting():
            if self.estimate.shape[0] == 0:
                raise OptionError("step: no closed loop is running; call reset(initial_estimate) first")
            image = check_shape(image, (self.estimate.shape[0], self.frame_dim), "image")
            check_pixel_values(image, "image")
        # pixels.as_intensities inline: TorchScript needs it here, and .to(self.K) also moves the device
        intensities = image.to(self.K) / 255.0 if image.dtype == torch.uint8 else image.to(self.K)
        if self.frames > 1:  # the stack of the last frames, the newest last; the first image fills it
            if self.stack.shape[0] == 0:
                self.stack = intensities.repeat(1, self.frames)
            else:
                self.stack = torch.cat([self.stack[:, self.frame_dim:], intensities], dim=1)
            intensities = self.stack
        self.carried = self.observer.advance(self.carried, self.last_control, intensities)
        self.estimate = self.observer.read_estimate(self.carried)
        self._clock(False)
        self.last_control = self._torque(self.estimate)
        return self.last_control

    def _clock(self, reset: bool) -> None:
        """Steps since :meth:`reset`, for policies that follow a schedule (none here)."""
        pass

    def _torque(self, estimate: torch.Tensor) -> torch.Tensor:
        return (-estimate @ self.K.t()).clamp(-self.limit, self.limit)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`step`."""
        return self.step(image)

    def export(self, path: str | Path, extra_files: dict[str, str] | None = None) -> Path:
        """Save as TorchScript; ``torch.jit.load(path)`` runs it without this package installed.

        ``extra_files``: ``{name: text}`` stored in the same file (read back with
        ``torch.jit.load(path, _extra_files={name: ""})``): a deployment's preprocessing and metadata.
        """
        path = check_path(path, "path")
        if extra_files is not None and not (isinstance(extra_files, dict) and all(
                isinstance(k, str) and k and isinstance(v, str) for k, v in extra_files.items())):
            raise OptionError(f"extra_files: expected a mapping of names to text, found {extra_files!r:.80}")
        if path.is_dir():
            raise OptionError(f"path: {path} is a directory; give a file name, e.g. {path / 'policy.pt'}")
        if not path.parent.is_dir():
            raise OptionError(f"path: the folder {path.parent} does not exist")
        with warnings.catch_warnings():  # TorchScript is deprecated upstream but is what loads without us
            warnings.simplefilter("ignore", FutureWarning)
            scripted = torch.jit.script(self)
        try:
            scripted.save(str(path), _extra_files=dict(extra_files or {}))
        except (RuntimeError, OSError) as error:
            reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise OptionError(f"path: cannot write {path} ({reason[:120]})") from None
        return path


class TrackingPolicy(OutputFeedbackPolicy):
    """Pixels in, torques out, along a reference: ``u_k = clip(ū_k - K_k (x̂_k - x̄_k))`` for ``k < T``, then
    the stabilising ``u = clip(-K x̂)``, with ``x̂`` from any observer (the Koopman one for swing-up).

    The clipped torque is what the observer is fed (``B u``, and ``Σ u_i C_i z`` in the Koopman observer), as
    in the teacher's loop, so the observer must take inputs (``input_dim = m``; the folded form holds a
    fixed feedback and cannot track). Batched over closed loops; exports like :class:`OutputFeedbackPolicy`.

    Args:
        observer: a fitted observer with ``input_dim = m``.
        states: the reference ``x̄_0..x̄_T``, shape ``(T + 1, n)``.
        controls: ``ū_0..ū_{T-1}``, shape ``(T, m)``.
        gains: ``K_0..K_{T-1}`` (TVLQR), shape ``(T, m, n)``.
        final_gain: ``K (m, n)``, the hand-over LQR once the reference ends.
        limit: actuator limit ``> 0``, or ``None``.
    """

    def __init__(self, observer: Observer, *, states: torch.Tensor, controls: torch.Tensor, gains: torch.Tensor,
                 final_gain: torch.Tensor, limit: float | None = None):
        if isinstance(observer, Observer) and observer.folded:
            raise OptionError("observer: a tracking policy feeds its torques back to the observer, which needs "
                              "input_dim = m (the folded form has the teacher's fixed feedback inside A)")
        super().__init__(observer, final_gain, limit)
        m, n = self.K.shape
        controls = check_finite(check_floating(check_shape(controls, (None, m), "controls"), "controls"), "controls")
        horizon = controls.shape[0]
        if horizon < 1:
            raise ShapeError("controls: expected a reference of at least one step, found shape (0, m)")
        states = check_finite(check_floating(check_shape(states, (horizon + 1, n), "states"), "states"), "states")
        gains = check_finite(check_floating(check_shape(gains, (horizon, m, n), "gains"), "gains"), "gains")
        self.register_buffer("x_ref", states.detach().to(self.K).clone())
        self.register_buffer("u_ref", controls.detach().to(self.K).clone())
        self.register_buffer("gains", gains.detach().to(self.K).clone())
        self.register_buffer("time", torch.zeros((), dtype=torch.long), persistent=False)  # steps since reset

    def _clock(self, reset: bool) -> None:
        self.time = torch.zeros_like(self.time) if reset else self.time + 1

    def _torque(self, estimate: torch.Tensor) -> torch.Tensor:
        k = int(self.time)
        if k < self.u_ref.shape[0]:
            u = self.u_ref[k] - (estimate - self.x_ref[k]) @ self.gains[k].t()
        else:
            u = -estimate @ self.K.t()
        return u.clamp(-self.limit, self.limit)
