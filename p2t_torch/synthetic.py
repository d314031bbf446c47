"""Synthetic data for tests, demos and benchmarks: known observers and image-like sketches.

Nothing here is a physical simulation; the dm-control cart-pole lives in ``envs``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from p2t_torch.errors import OptionError


@dataclass
class KnownObserverSystem:
    """A plant, a wide linear camera and the exact Luenberger observer the teacher runs.

    Plant ``x_{k+1} = F x_k + G u_k + w_k``; camera ``y = C x + c + v`` (``v`` pixel noise); teacher
    ``x̂_{k+1} = A x̂_k + B u_k + L y_{k+1} + d`` with ``A = (I - L C) F``, ``B = (I - L C) G``,
    ``d = -L c``... plus a random offset; feedback ``u_k = -K x̂_k`` (+ excitation). Shapes: ``F, A (n, n)``,
    ``G, B (n, m)``, ``C (p, n)``, ``L (n, p)``, ``K (m, n)``.
    """

    F: torch.Tensor
    G: torch.Tensor
    C: torch.Tensor
    c: torch.Tensor
    K: torch.Tensor
    A: torch.Tensor
    B: torch.Tensor
    L: torch.Tensor
    d: torch.Tensor

    @property
    def folded_A(self) -> torch.Tensor:
        """``A - B K``: the observer's matrix when the feedback is folded in."""
        return self.A - self.B @ self.K


def known_observer_system(*, state_dim: int = 4, obs_dim: int = 60, input_dim: int = 1, seed: int = 0,
                          correction: float = 0.5, dtype: torch.dtype = torch.float64) -> KnownObserverSystem:
    """Random stable plant (``rho(F) = 0.95``), small gain ``K``, and ``L = correction C^+ + N`` with
    ``N C = 0``, so ``(I - L C) = (1 - correction) I`` and the observer is stable for any pixel count."""
    generator = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=generator, dtype=dtype)  # noqa: E731
    n, m, p = state_dim, input_dim, obs_dim
    f = randn(n, n)
    f = 0.95 * f / torch.linalg.eigvals(f).abs().max()
    g = randn(n, m)
    k = 0.1 * randn(m, n)
    camera = randn(p, n)
    offset = 0.5 * randn(p)
    pinv = torch.linalg.pinv(camera)  # (n, p), pinv @ camera = I
    null = randn(n, p) @ (torch.eye(p, dtype=dtype) - camera @ pinv) / p**0.5  # null @ camera = 0
    gain_l = correction * pinv + null
    contraction = torch.eye(n, dtype=dtype) - gain_l @ camera
    return KnownObserverSystem(F=f, G=g, C=camera, c=offset, K=k, A=contraction @ f, B=contraction @ g,
                               L=gain_l, d=0.1 * randn(n), )


def simulate_known_observer(system: KnownObserverSystem, *, num_trajectories: int = 8, horizon: int = 50,
                            excitation: float = 1.0, process_noise: float = 0.1, pixel_noise: float = 0.1,
                            folded: bool = False, seed: int = 1):
    """Roll the plant and the teacher's observer; the estimates follow the observer exactly.

    With ``folded=True`` the control is exactly ``u = -K x̂`` (no excitation), so the estimates obey
    ``x̂_{k+1} = (A - B K) x̂_k + L y_{k+1} + d``; otherwise ``u = -K x̂ + excitation * e``.

    Returns:
        ``(estimates (B, T, n), inputs (B, T-1, m), observations (B, T, p), true_states (B, T, n))``.
    """
    generator = torch.Generator().manual_seed(seed)
    dtype = system.A.dtype
    randn = lambda *shape: torch.randn(*shape, generator=generator, dtype=dtype)  # noqa: E731
    n, m, p = system.A.shape[0], system.B.shape[1], system.C.shape[0]
    x = randn(num_trajectories, n)
    x_hat = x + 0.1 * randn(num_trajectories, n)
    images = [x @ system.C.mT + system.c + pixel_noise * randn(num_trajectories, p)]
    states, estimates, inputs = [x], [x_hat], []
    for _ in range(horizon - 1):
        u = -x_hat @ system.K.mT
        if not folded:
            u = u + excitation * randn(num_trajectories, m)
        x = x @ system.F.mT + u @ system.G.mT + process_noise * randn(num_trajectories, n)
        y = x @ system.C.mT + system.c + pixel_noise * randn(num_trajectories, p)
        x_hat = x_hat @ system.A.mT + u @ system.B.mT + y @ system.L.mT + system.d
        states.append(x), estimates.append(x_hat), inputs.append(u), images.append(y)
    return (torch.stack(estimates, 1), torch.stack(inputs, 1), torch.stack(images, 1), torch.stack(states, 1))


def sketch_cartpole(positions: torch.Tensor, angles: torch.Tensor, *, height: int = 125, width: int = 160,
                    rail_half_width: float = 1.5, pole_length: float = 1.0, thickness: float = 1.5) -> torch.Tensor:
    """Anti-aliased line drawings of a cart-pole, ``1 - grey`` in ``[0, 1]`` on a black background.

    Args:
        positions: cart positions in metres, shape ``(...,)``.
        angles: pole angles in radians, ``0`` upright, positive clockwise, shape ``(...,)``.

    Returns:
        images, shape ``(..., height, width)``; most pixels are exactly zero.
    """
    scale = (width - 1) / (2 * rail_half_width)  # pixels per metre
    rows = torch.arange(height, dtype=positions.dtype).view(height, 1)
    cols = torch.arange(width, dtype=positions.dtype).view(1, width)
    cart_row = 0.7 * (height - 1)
    cart_col = (positions + rail_half_width) * scale
    shape = positions.shape + (1, 1)
    cart_col = cart_col.reshape(shape)
    # Cart: a filled box 0.3 m x 0.15 m, soft-edged by one pixel.
    half_w, half_h = 0.15 * scale, 0.075 * scale
    box = ((half_w - (cols - cart_col).abs()).clamp(0, 1) * (half_h - (rows - cart_row).abs()).clamp(0, 1))
    # Pole: a segment from the cart's centre, intensity falling off with the distance to it.
    tip_col = cart_col + pole_length * scale * torch.sin(angles).reshape(shape)
    tip_row = cart_row - pole_length * scale * torch.cos(angles).reshape(shape)
    direction_col, direction_row = tip_col - cart_col, tip_row - cart_row
    length_sq = direction_col**2 + direction_row**2
    along = (((cols - cart_col) * direction_col + (rows - cart_row) * direction_row) / length_sq).clamp(0, 1)
    distance = torch.hypot(cols - cart_col - along * direction_col, rows - cart_row - along * direction_row)
    pole = (thickness - distance).clamp(0, 1)
    return torch.maximum(box, pole)


def image_like_demonstrations(*, num_trajectories: int = 20, horizon: int = 150, height: int = 125,
                              width: int = 160, seed: int = 0, dtype: torch.dtype = torch.float64,
                              frames_dtype: torch.dtype | None = None, sensor_noise: int = 0):
    """Stable closed-loop cart-pole-like state trajectories and sketches of them: sparse, wide data.

    States ``(x, θ, ẋ, θ̇)`` follow a damped linear oscillator per coordinate with process noise, from
    the paper's initial box; the "teacher estimates" are the states seen through a first-order lag.

    Args:
        frames_dtype: the images' dtype, default ``dtype``; ``torch.uint8`` gives 8-bit frames
            ``round(255 y)`` as a camera delivers them (filled one trajectory at a time, so no
            full-size float copy is ever held).
        sensor_noise: ``k >= 0`` grey levels of a camera's sensor noise on 8-bit frames: each code gets a
            black level ``2 k`` plus noise uniform on ``-k..k`` (seeded), so every pixel varies (dense
            pixels, as a real camera gives); 0 leaves the frames as rendered. Needs ``torch.uint8`` frames.

    Returns:
        ``(estimates (B, T, 4), images (B, T, height * width))``, images flattened row-major.
    """
    if sensor_noise and frames_dtype != torch.uint8:
        raise OptionError(f"sensor_noise: needs frames_dtype=torch.uint8, found {frames_dtype}")
    if not isinstance(sensor_noise, int) or not 0 <= sensor_noise <= 63:
        raise OptionError(f"sensor_noise: expected an int in 0..63 grey levels, found {sensor_noise!r}")
    generator = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=generator, dtype=dtype)  # noqa: E731
    dt = 1.0 / 60.0
    box = torch.tensor([1 / 3, 0.26, 0.05, 0.087], dtype=dtype)
    state = (2 * torch.rand(num_trajectories, 4, generator=generator, dtype=dtype) - 1) * box
    stiffness, damping = torch.tensor([4.0, 30.0], dtype=dtype), torch.tensor([3.0, 8.0], dtype=dtype)
    states = [state]
    for _ in range(horizon - 1):
        position, velocity = state[:, :2], state[:, 2:]
        acceleration = -stiffness * position - damping * velocity + 0.5 * randn(num_trajectories, 2)
        velocity = velocity + dt * acceleration
        position = position + dt * velocity
        state = torch.cat([position, velocity], dim=1)
        states.append(state)
    true_states = torch.stack(states, dim=1)
    estimates = true_states.clone()
    for k in range(1, horizon):
        estimates[:, k] = 0.2 * estimates[:, k - 1] + 0.8 * true_states[:, k]
    frames_dtype = dtype if frames_dtype is None else frames_dtype
    images = torch.empty(num_trajectories, horizon, height * width, dtype=frames_dtype)
    for b in range(num_trajectories):  # one trajectory at a time keeps the intermediates small
        frames = sketch_cartpole(true_states[b, :, 0], true_states[b, :, 1], height=height, width=width)
        frames = frames.reshape(horizon, height * width)
        if frames_dtype != torch.uint8:
            images[b] = frames
            continue
        codes = frames.mul(255).round_()
        if sensor_noise:
            noise = torch.randint(-sensor_noise, sensor_noise + 1, codes.shape, generator=generator)
            codes = codes.add_(noise + 2 * sensor_noise).clamp_(0, 255)
        images[b] = codes
    return estimates, images


def random_sparse_demonstrations(*, num_trajectories: int = 20, horizon: int = 151, obs_dim: int = 2000,
                                 state_dim: int = 4, density: float = 0.05, seed: int = 0):
    """A random sparse camera on a stable linear plant, every pixel varying; 8-bit frames.

    Plant ``x_{k+1} = F x_k + w_k`` (``rho(F) = 0.95``); pixel ``j`` sees ``clamp(c_j x + b_j + v, 0, 1)``
    with ``b_j`` set so that it is lit in about ``density`` of the frames (so the frames are sparse, but
    no pixel is constant); the teacher's estimates follow a stable observer
    ``x̂_{k+1} = 0.5 F x̂_k + L y_{k+1}`` with a sparse ``L`` (10% of the pixels).

    Returns:
        ``(estimates (B, T, n) float64, frames (B, T, p) uint8)``.
    """
    generator = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=generator, dtype=torch.float64)  # noqa: E731
    f = randn(state_dim, state_dim)
    f = 0.95 * f / torch.linalg.eigvals(f).abs().max()
    x = randn(num_trajectories, state_dim)
    states = [x]
    for _ in range(horizon - 1):
        x = x @ f.mT + 0.3 * randn(num_trajectories, state_dim)
        states.append(x)
    states = torch.stack(states, dim=1)  # (B, T, n)
    camera = randn(state_dim, obs_dim)
    signal = states @ camera  # (B, T, p), each pixel's drive ~ N(0, var_j)
    spread = signal.flatten(0, 1).std(dim=0)
    threshold = spread * float(torch.distributions.Normal(0.0, 1.0).icdf(torch.tensor(1.0 - density)))
    lit = (signal - threshold + 0.2 * spread * randn(*signal.shape)) / (2.0 * spread)
    frames = lit.clamp(0, 1).mul(255).round().to(torch.uint8)
    mask = torch.rand(state_dim, obs_dim, generator=generator) < 0.1
    gain_l = torch.where(mask, randn(state_dim, obs_dim), torch.zeros(state_dim, obs_dim, dtype=torch.float64))
    gain_l = gain_l / (gain_l.abs().sum(dim=1, keepdim=True) + 1e-12)
    images = frames.to(torch.float64) / 255
    estimates = [states[:, 0] + 0.1 * randn(num_trajectories, state_dim)]
    for k in range(horizon - 1):
        estimates.append(estimates[-1] @ (0.5 * f).mT + images[:, k + 1] @ gain_l.mT)
    return torch.stack(estimates, dim=1), frames
