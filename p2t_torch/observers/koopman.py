"""The bilinear Koopman observer of the paper's nonlinear extension, as an ``nn.Module``.

    z_k = φ(x̂_k),   z_{k+1} = A z_k + B u_k + Σ_i u_k^i C_i z_k + L y_{k+1} + d,   x̂_{k+1} = G z_{k+1}

re-lifting the estimate at every step, as the authors' code does. The fit regresses ``φ(x̂_{k+1})`` on
``[φ(x̂_k), u_k, u_k ⊗ φ(x̂_k), y_{k+1}, 1]`` with the block regression of :mod:`p2t_torch.regression`
(the same solvers and certified stopping rule as the linear observer).
"""

from __future__ import annotations

import torch
from torch import nn

from p2t_torch.errors import OptionError
from p2t_torch.lifting import Lifting, lifting_from_spec
from p2t_torch.observers.base import Observer, Regression, register_observer
from p2t_torch.regression import Penalised, RegressionProblem, Regressors
from p2t_torch.validation import check_nonnegative


@register_observer("koopman")
class KoopmanObserver(Observer):
    """A Luenberger observer in a lifted space, bilinear in the control.

    Parameters (registered, starting at zero so it runs and trains right after construction):
    ``A (z, z)``, ``B (z, m)``, ``C (m, z, z)`` (empty when ``bilinear=False`` or ``m = 0``),
    ``L (z, p)``, ``d (z,)``; the lifting's ``G = [I 0] (n, z)`` unlifts.

    Args:
        lifting: a :class:`~p2t_torch.lifting.Lifting` that holds the state first (``StateLifting(n) + ...``).
        obs_dim: ``p``, pixels per image (flattened row-major).
        input_dim: ``m``; 0 for the folded form (the teacher's feedback inside ``A``).
        bilinear: whether to learn the ``u_i C_i z`` terms.
    """

    def __init__(self, *, lifting: Lifting, obs_dim: int, input_dim: int = 0, bilinear: bool = True):
        if not isinstance(lifting, Lifting):
            raise OptionError(f"lifting: expected a Lifting (StateLifting(n) + ...), found {type(lifting).__name__}")
        if not lifting.includes_state:
            raise OptionError("lifting: must hold the state first (StateLifting(n) + ...) so that x = G z")
        if not isinstance(bilinear, bool):
            raise OptionError(f"bilinear: expected True or False, found {bilinear!r}")
        super().__init__(state_dim=lifting.state_dim, obs_dim=obs_dim, input_dim=input_dim)
        self.lifting = lifting
        self.lifted_dim = z = lifting.output_dim
        self.bilinear = bilinear
        bilinear_inputs = input_dim if bilinear else 0
        self.A = nn.Parameter(torch.zeros(z, z))
        self.B = nn.Parameter(torch.zeros(z, input_dim))
        self.C = nn.Parameter(torch.zeros(bilinear_inputs, z, z))
        self.L = nn.Parameter(torch.zeros(z, obs_dim))
        self.d = nn.Parameter(torch.zeros(z))

    def spec(self) -> dict:
        return {"kind": self.kind, "lifting": self.lifting.spec(), "obs_dim": self.obs_dim,
                "input_dim": self.input_dim, "bilinear": self.bilinear}

    @classmethod
    def build(cls, **fields) -> KoopmanObserver:
        return cls(**{**fields, "lifting": lifting_from_spec(fields["lifting"])})

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``G (A φ(x) + B u + Σ_i u_i C_i φ(x) + L y + d)`` on checked inputs."""
        z = self.lifting(x)
        z_next = z @ self.A.t() + y_next @ self.L.t() + self.d
        if self.input_dim > 0:
            z_next = z_next + u @ self.B.t()
            if self.C.shape[0] > 0:
                z_next = z_next + torch.einsum("bi,ijk,bk->bj", u, self.C, z)
        return z_next[:, :self.state_dim]

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        """The lifted dynamics ``A - B K G (z, z)`` with ``u = -K x̂ = -K G z`` (``A`` when folded or without a
        gain); the bilinear terms are second order in ``(u, z)`` and left out: this is the linearisation at
        ``z = 0`` of the policy's own dynamics, detached."""
        dynamics = self.A.detach()
        if gain is not None:
            gain = self._check_feedback_gain(gain)
            unlift = self.lifting.unlift_matrix().to(dynamics)
            dynamics = dynamics - self.B.detach() @ gain.to(dynamics) @ unlift
        return dynamics

    def fit(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor, *,
            l1: float = 0.0, l1_dynamics: float = 0.0, ridge: float = 0.0, ridge_dynamics: float = 0.0,
            solver: str = "auto", **solver_options) -> KoopmanObserver:
        """Regress ``φ(x̂_{k+1})`` on ``[φ(x̂_k), u_k, u_k ⊗ φ(x̂_k), y_{k+1}, 1]`` over every step of every trajectory.

        Minimises the plain sum of squares ``+ l1 ||L||_1 + ridge ||L||_F^2 + l1_dynamics ||[A B C d]||_1
        + ridge_dynamics ||[A B C]||_F^2`` (the authors use ``l1 = 2e-3`` and ``l1_dynamics = 1e-3``). With
        both dynamics weights 0 the dynamics blocks are free. Shrinking the dynamics makes the estimate lean
        on the pixels: on swing-up demonstrations, which all follow one reference, free dynamics learn that
        path and the observer trusts its prediction over the camera once the closed loop leaves it.
        Pixels that never change are dropped inside the solve (``L = 0`` there).

        Args:
            states: the teacher's estimates ``x̂_1..x̂_T``, shape ``(B, T, n)``, ``T >= 2``.
            inputs: its controls ``u_1..u_{T-1}``, shape ``(B, T-1, m)``; ``None`` iff ``input_dim = 0``.
            observations: images ``y_1..y_T`` flattened, shape ``(B, T, p)`` (``uint8`` codes or intensities).
            l1, ridge: the pixel gain's weights. l1_dynamics: the L1 weight on ``A, B, C, d``.
            solver: as for :meth:`LinearObserver.fit <p2t_torch.LinearObserver.fit>` (``"auto"``: the closed
                form without any L1, else ADMM).
            **solver_options: ``tol``, ``max_iter``, ... of that solver.
        """
        return self.fit_regression(states, inputs, observations, solver=solver, solver_options=solver_options,
                                   l1=l1, l1_dynamics=l1_dynamics, ridge=ridge, ridge_dynamics=ridge_dynamics)

    def load_solution(self, coefficients: dict, pixel_gain: torch.Tensor, context: dict) -> torch.Tensor:
        """``A, B, C, L, d`` from the blocks ``lifted``, ``inputs``, ``bilinear`` (``C_i`` = columns ``i z ..``),
        ``offset`` and the pixel gain (absent blocks are zero); returns the lifted ``A``."""
        z = self.lifted_dim
        empty = {"inputs": (z, self.input_dim), "bilinear": (z, self.C.shape[0] * z)}
        coefficients = {**{name: pixel_gain.new_zeros(shape) for name, shape in empty.items()}, **coefficients}
        bilinear = coefficients["bilinear"].reshape(z, self.C.shape[0], z).permute(1, 0, 2)
        for parameter, value in ((self.A, coefficients["lifted"]), (self.B, coefficients["inputs"]),
                                 (self.C, bilinear), (self.L, pixel_gain), (self.d, coefficients["offset"][:, 0])):
            parameter.copy_(value.to(parameter))
        return coefficients["lifted"]

    def pixel_gains(self) -> list[nn.Parameter]:
        return [self.L]

    def regression(self, states, inputs, observations, *, l1=0.0, l1_dynamics=0.0, ridge=0.0,
                   ridge_dynamics=0.0) -> Regression:
        """Blocks ``lifted`` (``φ(x̂_k)``), ``inputs``, ``bilinear`` (``u ⊗ φ(x̂_k)``), ``offset`` and the pixels,
        targets ``φ(x̂_{k+1})``; the dynamics blocks penalised by ``l1_dynamics`` / ``ridge_dynamics``."""
        states, inputs, observations, batch, horizon = self._check_fit_data(states, inputs, observations)
        l1 = check_nonnegative(l1, "l1")
        l1_dynamics = check_nonnegative(l1_dynamics, "l1_dynamics")
        ridge = check_nonnegative(ridge, "ridge")
        ridge_dynamics = check_nonnegative(ridge_dynamics, "ridge_dynamics")
        pixels, kept = self._pixel_block(observations, l1=l1, ridge=ridge)
        work = dict(dtype=torch.float64, device=observations.device)
        lifted = self.lifting(states.to(**work))  # (B, T, z)
        samples = batch * (horizon - 1)
        z_now = lifted[:, :-1].reshape(samples, -1)
        u_now = inputs.reshape(samples, -1).to(**work) if inputs is not None else z_now.new_zeros(samples, 0)
        products = (u_now.unsqueeze(2) * z_now.unsqueeze(1)).reshape(samples, -1)  # [u_1 z, u_2 z, ...]
        if self.C.shape[0] == 0:
            products = z_now.new_zeros(samples, 0)
        ones = z_now.new_ones(samples, 1)
        dynamics = [("lifted", z_now), ("inputs", u_now), ("bilinear", products), ("offset", ones)]
        dynamics = [(name, values) for name, values in dynamics if values.shape[1] > 0]  # no empty blocks
        if l1_dynamics > 0:  # the authors' L1 on every dynamics block and d
            blocks = []
            penalised = [Penalised(name, values, l1=l1_dynamics, ridge=0.0 if name == "offset" else ridge_dynamics)
                         for name, values in dynamics]
            if l1 == 0:
                raise OptionError("l1: with l1_dynamics > 0 the pixel gain needs an L1 weight too (the iterative "
                                  "solvers certify only problems with L1 on every penalised block)")
        elif ridge_dynamics > 0:  # ridge on A, B, C; the offset stays free
            blocks = [Regressors(name, values) for name, values in dynamics if name == "offset"]
            penalised = [Penalised(name, values, ridge=ridge_dynamics) for name, values in dynamics if name != "offset"]
        else:
            blocks, penalised = [Regressors(name, values) for name, values in dynamics], []
        problem = RegressionProblem(targets=lifted[:, 1:].reshape(samples, -1), blocks=blocks, pixels=pixels,
                                    penalised=penalised)
        return Regression(problem, kept)
