"""The analytic cart-pole as a differentiable torch function, with the paper's and dm-control's parameters.

State ``x = (p, θ, ṗ, θ̇)``: cart position (m), pole angle (rad, ``θ = 0`` upright, positive tilts the tip
towards ``+p``, as dm-control's hinge), and their rates; input ``u = (F,)``, the force on the cart (N).
With the pole's centre of mass at distance ``l`` from the pivot, mass ``m_p`` and inertia ``I`` about
its centre of mass (Lagrange)::

    (m_c + m_p) p̈ + m_p l cos θ θ̈ - m_p l sin θ θ̇^2 = F - b_p ṗ
    m_p l cos θ p̈ + (I + m_p l^2) θ̈ - m_p g l sin θ  = -b_θ θ̇
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from p2t_torch.control.dynamics import Dynamics, rk4


@dataclass(frozen=True)
class CartPoleParameters:
    """Physical parameters (SI units).

    Attributes:
        cart_mass: ``m_c``.
        pole_mass: ``m_p``.
        pole_length: pivot to tip (for images and for the success test "half a pole length").
        com_distance: ``l``, pivot to the pole's centre of mass.
        pole_inertia: ``I`` about the centre of mass (0 for a point mass).
        cart_damping: ``b_p`` (N s/m); pole_damping: ``b_θ`` (N m s).
        force_limit: ``|F| <= force_limit`` (actuator saturation).
        gravity: ``g``.
    """

    cart_mass: float
    pole_mass: float
    pole_length: float
    com_distance: float
    pole_inertia: float = 0.0
    cart_damping: float = 0.0
    pole_damping: float = 0.0
    force_limit: float = math.inf
    gravity: float = 9.81

    @classmethod
    def paper_robot(cls) -> CartPoleParameters:
        """The paper's hardware: cart 0.4 kg, pole 0.307 kg at 0.352 m, as a point mass at the tip's distance
        (the authors' model, RobotZoo's cart-pole, puts the pole mass at ``l``)."""
        return cls(cart_mass=0.4, pole_mass=0.307, pole_length=0.352, com_distance=0.352)

    @classmethod
    def dm_control(cls) -> CartPoleParameters:
        """dm-control's ``cartpole.xml``: 1 kg box cart; 0.1 kg capsule pole from 0 to 1 m, radius 0.045;
        slider damping 5e-4, hinge damping 2e-6; motor gear 10 on ctrl in [-1, 1] (±10 N); g = 9.81.

        The capsule's inertia about its centre follows MuJoCo's formula (cylinder + two hemispheres of
        equal density).
        """
        radius, half_length, mass = 0.045, 0.5, 0.1
        cylinder_volume = math.pi * radius**2 * 2 * half_length
        sphere_volume = 4.0 / 3.0 * math.pi * radius**3
        density = mass / (cylinder_volume + sphere_volume)
        cylinder, sphere = density * cylinder_volume, density * sphere_volume
        height = 2 * half_length
        inertia = (cylinder * (height**2 / 12 + radius**2 / 4)
                   + sphere * (2 * radius**2 / 5 + height**2 / 4 + 3 * height * radius / 8))
        return cls(cart_mass=1.0, pole_mass=mass, pole_length=1.0, com_distance=half_length, pole_inertia=inertia,
                   cart_damping=5e-4, pole_damping=2e-6, force_limit=10.0)

    def with_mass_scale(self, factor: float) -> CartPoleParameters:
        """The same robot with cart and pole masses (and the pole's inertia) scaled by ``factor``.

        The paper's true plant has masses 5% above the nominal model the teacher is designed on:
        ``true = nominal.with_mass_scale(1.05)``.
        """
        return dataclasses.replace(self, cart_mass=self.cart_mass * factor, pole_mass=self.pole_mass * factor,
                                   pole_inertia=self.pole_inertia * factor)


def cartpole_dynamics(params: CartPoleParameters) -> Dynamics:
    """Continuous dynamics ``f(x, u) -> dx/dt`` on ``x (..., 4)``, ``u (..., 1)``; differentiable, batched.

    The force is clipped to ``±force_limit`` (the actuator's saturation).
    """
    mc, mp, arm, inertia = params.cart_mass, params.pole_mass, params.com_distance, params.pole_inertia
    g, bp, bt, limit = params.gravity, params.cart_damping, params.pole_damping, params.force_limit

    def f(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        theta, velocity, rate = x[..., 1], x[..., 2], x[..., 3]
        force = u[..., 0].clamp(-limit, limit) if math.isfinite(limit) else u[..., 0]
        sin, cos = torch.sin(theta), torch.cos(theta)
        # M [p̈, θ̈] = rhs with M = [[mc + mp, mp l cos], [mp l cos, I + mp l^2]]
        m11, m12, m22 = mc + mp, mp * arm * cos, inertia + mp * arm * arm
        rhs1 = force - bp * velocity + mp * arm * sin * rate**2
        rhs2 = mp * g * arm * sin - bt * rate
        determinant = m11 * m22 - m12 * m12
        accel = (m22 * rhs1 - m12 * rhs2) / determinant
        angular = (m11 * rhs2 - m12 * rhs1) / determinant
        return torch.stack([velocity, rate, accel, angular], dim=-1)

    return f


def discrete_cartpole(params: CartPoleParameters, dt: float, substeps: int = 1) -> Dynamics:
    """``x_{k+1} = F(x_k, u_k)``: RK4 over ``dt`` in ``substeps`` (dm-control: 0.01 s RK4 physics steps)."""
    return rk4(cartpole_dynamics(params), dt, substeps)


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Angle wrapped to ``[-π, π)``."""
    return torch.remainder(theta + math.pi, 2 * math.pi) - math.pi
