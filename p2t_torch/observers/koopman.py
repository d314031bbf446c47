"""The bilinear Koopman observer of the paper's nonlinear extension, as an ``nn.Module``.

    z_k = φ(x̂_k),   x̂_{k+1} = G (A_z z_k + B_z u_k + Σ_i u_k^i C_{z,i} z_k + L_z y_{k+1} + d_z)

re-lifting the estimate at every step, as the authors' code does (``propagate="relift"``, the default). Since only
``G z_{k+1}``, the state rows of the lifted update, is ever kept, the observer holds those rows alone: ``A = G A_z
(n, z)``, ``B = G B_z (n, m)``, ``C_i = G C_{z,i} (n, z)``, ``L = G L_z (n, p)``, ``d = G d_z (n,)``, and fits them
by regressing ``x̂_{k+1}`` on ``[φ(x̂_k), u_k, u_k ⊗ φ(x̂_k), y_{k+1}, 1]``. The lifted rows the authors also fit
(44 of 48 for their lifting) never reach the output; each target row is its own regression (the penalties are
separable), so the state rows fitted alone are exactly the state rows of the every-row fit, at a
``n / z`` share of its cost.

With ``propagate="lifted"`` the observer instead carries the lifted state and never re-lifts it::

    z_0 = φ(x̂_0),   z_{k+1} = A_z z_k + B_z u_k + Σ_i u_k^i C_{z,i} z_k + L_z y_{k+1} + d_z,   x̂_k = G z_k

so every lifted row acts: it holds all ``z`` rows, fitted by regressing ``φ(x̂_{k+1})`` on the same regressors
(the authors' every-row fit), and its policy carries ``z`` (:attr:`carried_dim`).
"""

from __future__ import annotations

import torch
from torch import nn

from p2t_torch.errors import OptionError
from p2t_torch.lifting import Lifting, lifting_from_spec
from p2t_torch.linalg import project_spectral_ball, spd_power
from p2t_torch.observers.base import Observer, Regression, register_observer
from p2t_torch.regression import BallConstraint, Penalised, RegressionProblem, Regressors
from p2t_torch.validation import check_finite, check_floating, check_nonnegative, check_shape

DYNAMICS_BLOCKS = ("lifted", "inputs", "bilinear", "offset")
PROPAGATIONS = ("relift", "lifted")


@register_observer("koopman")
class KoopmanObserver(Observer):
    """A Luenberger observer in a lifted space, bilinear in the control, holding the rows that act.

    Parameters (registered, starting at zero so it runs and trains right after construction), ``n`` the
    state, ``z`` the lifting's width, ``m`` the controls: ``A (n, z)``, ``B (n, m)``, ``C (n, m z)`` (the
    bilinear gains side by side, ``C[:, i z:(i+1) z] = C_i``; empty when ``bilinear=False`` or ``m = 0``),
    ``L (n, p)``, ``d (n,)``. Parameter count: ``n (z + m + m z + p + 1)`` (``z (...)`` propagated in the lifted
    space: every row).

    Args:
        lifting: a :class:`~p2t_torch.lifting.Lifting` that holds the state first (``StateLifting(n) + ...``).
        obs_dim: ``p``, pixels per image (flattened row-major).
        input_dim: ``m``; 0 for the folded form (the teacher's feedback inside ``A``).
        bilinear: whether to learn the ``u_i C_i φ(x)`` terms.
        propagate: ``"relift"`` (re-lift the estimate every step; the ``n`` state rows) or ``"lifted"`` (carry
            ``z`` and read ``x̂ = G z``; all ``z`` rows, the parameters above with ``z`` rows instead of ``n``).
    """

    takes_stability_constraint = True
    propagate, lifted = "relift", False  # what observers pickled before the option read

    def __init__(self, *, lifting: Lifting, obs_dim: int, input_dim: int = 0, bilinear: bool = True,
                 propagate: str = "relift"):
        if not isinstance(lifting, Lifting):
            raise OptionError(f"lifting: expected a Lifting (StateLifting(n) + ...), found {type(lifting).__name__}")
        if not lifting.includes_state:
            raise OptionError("lifting: must hold the state first (StateLifting(n) + ...) so that x = G z")
        if not isinstance(bilinear, bool):
            raise OptionError(f"bilinear: expected True or False, found {bilinear!r}")
        if propagate not in PROPAGATIONS:
            raise OptionError(f"propagate: expected one of {list(PROPAGATIONS)}, found {propagate!r}")
        super().__init__(state_dim=lifting.state_dim, obs_dim=obs_dim, input_dim=input_dim)
        self.lifting = lifting
        self.lifted_dim = z = lifting.output_dim
        self.bilinear = bilinear
        self.propagate = propagate
        self.lifted = propagate == "lifted"
        rows = z if self.lifted else self.state_dim
        self.bilinear_inputs = input_dim if bilinear else 0
        self.A = nn.Parameter(torch.zeros(rows, z))
        self.B = nn.Parameter(torch.zeros(rows, input_dim))
        self.C = nn.Parameter(torch.zeros(rows, self.bilinear_inputs * z))
        self.L = nn.Parameter(torch.zeros(rows, obs_dim))
        self.d = nn.Parameter(torch.zeros(rows))

    def spec(self) -> dict:
        spec = {"kind": self.kind, "lifting": self.lifting.spec(), "obs_dim": self.obs_dim,
                "input_dim": self.input_dim, "bilinear": self.bilinear}
        return spec if not self.lifted else {**spec, "propagate": self.propagate}

    @classmethod
    def build(cls, **fields) -> KoopmanObserver:
        return cls(**{**fields, "lifting": lifting_from_spec(fields["lifting"])})

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Reads observers saved with every lifted row (``A (z, z)``, ``C (m, z, z)``, ...): their state rows are
        the whole of what they ran."""
        n, z = self.state_dim, self.lifted_dim
        if self.lifted:
            n = z  # every row runs
        for name in ("A", "B", "L", "d"):
            value = state_dict.get(prefix + name)
            if value is not None and value.ndim >= 1 and value.shape[0] == z != n:
                state_dict[prefix + name] = value[:n]
        value = state_dict.get(prefix + "C")
        if value is not None and value.ndim == 3:  # (m, z, z) -> its state rows side by side, (n, m z)
            state_dict[prefix + "C"] = value[:, :n].permute(1, 0, 2).reshape(n, -1)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def bilinear_gains(self) -> torch.Tensor:
        """``C_i`` stacked, shape ``(m', rows, z)`` (``m' = 0`` without bilinear terms), detached."""
        return self.C.detach().reshape(self.A.shape[0], self.bilinear_inputs, self.lifted_dim).permute(1, 0, 2)

    @property
    def carried_dim(self) -> int:
        return self.lifted_dim if self.lifted else self.state_dim

    @torch.jit.export
    def lift_estimate(self, x: torch.Tensor) -> torch.Tensor:
        """``φ(x̂)`` when propagated in the lifted space, else ``x̂``."""
        return self.lifting(x) if self.lifted else x

    @torch.jit.export
    def read_estimate(self, carried: torch.Tensor) -> torch.Tensor:
        """``G z``, the state rows, when propagated in the lifted space, else the carried estimate."""
        return carried[:, :self.state_dim] if self.lifted else carried

    @torch.jit.export
    def advance(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``A φ(x) + B u + Σ_i u_i C_i φ(x) + L y + d`` on checked inputs (``A z + ...`` on a carried ``z`` when
        propagated in the lifted space)."""
        z = x if self.lifted else self.lifting(x)
        x_next = z @ self.A.t() + y_next @ self.L.t() + self.d
        if self.input_dim > 0:
            x_next = x_next + u @ self.B.t()
            if self.bilinear_inputs > 0:
                x_next = x_next + (u.unsqueeze(2) * z.unsqueeze(1)).reshape(z.shape[0], -1) @ self.C.t()
        return x_next

    def linear_head(self) -> list[nn.Parameter]:
        """``[A, B, C, L, d]``: ``advance = [φ(x), u, u ⊗ φ(x), y, 1] @ [A B C L d]ᵀ`` (empty blocks dropped)."""
        return [block for block in (self.A, self.B, self.C, self.L, self.d) if block.numel() > 0]

    def dynamics_regressors(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``[φ(x), u, u ⊗ φ(x), 1] (N, z + m + m' z + 1)`` of ``x (N, n)``, ``u (N, m)``, in ``x``'s dtype."""
        z = self.lifting(x)
        products = (u.unsqueeze(2) * z.unsqueeze(1)).reshape(z.shape[0], -1) if self.bilinear_inputs else u[:, :0]
        return torch.cat([z, u, products, x.new_ones(x.shape[0], 1)], dim=1)

    def regressors(self, x: torch.Tensor, u: torch.Tensor, y_next: torch.Tensor) -> torch.Tensor:
        """``[φ(x), u, u ⊗ φ(x), y, 1]`` in :meth:`linear_head`'s order, shape ``(B, z + m + m' z + p + 1)``."""
        z = self.lifting(x)
        parts = [z]
        if self.input_dim > 0:
            parts.append(u)
            if self.bilinear_inputs > 0:
                parts.append((u.unsqueeze(2) * z.unsqueeze(1)).reshape(z.shape[0], -1))
        return torch.cat([*parts, y_next, x.new_ones(x.shape[0], 1)], dim=1)

    def dynamics_gains(self) -> list[nn.Parameter]:
        """The dynamics blocks ``[A, B, C, d]`` that the authors' ``l1_dynamics`` weighs (empty ones dropped)."""
        return [block for block in (self.A, self.B, self.C, self.d) if block.numel() > 0]

    def jacobian_maps(self, gain: torch.Tensor | None = None, goal: torch.Tensor | None = None
                      ) -> dict[str, torch.Tensor]:
        """``J = Σ_b θ_b E_b`` over the head's blocks, ``A = [A_x A_f]`` split into its state and feature columns:
        ``E_x = I``, ``E_f = Φ_f'(x*) (z - n, n)``, ``E_B = -K``, ``E_C = -[φ(x*) K_1; ...] (m z, n)`` (rows
        ``i z + j``: ``-φ_j(x*) K_i``). Linear in the parameters: ``||J||_2 <= r`` is a convex constraint. Float64.

        ``goal``: ``x* (n,)``, default 0; ``gain``: ``K (m, n)``, or ``None`` (no feedback: ``E_B, E_C`` absent).
        """
        n, z = self.state_dim, self.lifted_dim
        work = dict(dtype=torch.float64, device=self.A.device)
        goal = torch.zeros(n, **work) if goal is None else check_floating(
            check_finite(check_shape(goal, (n,), "goal"), "goal"), "goal").to(**work)
        lift = lambda x: self.lifting(x.unsqueeze(0).to(self.A.dtype))[0].to(torch.float64)  # noqa: E731
        maps = {"states": torch.eye(n, **work), "features": torch.autograd.functional.jacobian(lift, goal)[n:]}
        if gain is not None:
            gain = self._check_feedback_gain(gain).to(**work)
            maps["inputs"] = -gain
            if self.bilinear_inputs > 0:
                lifted = lift(goal).detach()
                maps["bilinear"] = -(gain.unsqueeze(1) * lifted.view(1, z, 1)).reshape(self.bilinear_inputs * z, n)
        return maps

    def goal_jacobian(self, gain: torch.Tensor | None = None, goal: torch.Tensor | None = None) -> torch.Tensor:
        """``J = ∂x̂_{k+1}/∂x̂_k (n, n)`` of the running map at ``goal`` with ``u = -K (x̂ - goal)`` (zero there)::

            J = A Φ'(x*) - B K - Σ_i C_i φ(x*) K_i

        ``Φ'`` the lifting's Jacobian ``(z, n)`` (:meth:`jacobian_maps`). Without a gain (or folded), ``A Φ'(x*)``.
        Detached, in the parameters' dtype.
        """
        maps = self.jacobian_maps(gain, goal)
        n = self.state_dim
        blocks = {"states": self.A[:, :n], "features": self.A[:, n:], "inputs": self.B, "bilinear": self.C}
        jacobian = sum(blocks[name].detach().to(torch.float64) @ value for name, value in maps.items())
        return jacobian.to(self.A.dtype)

    @torch.no_grad()
    def project_(self, max_norm: float, gain: torch.Tensor | None = None,
                 weight: torch.Tensor | None = None) -> KoopmanObserver:
        """Project in place onto ``||P^{1/2} J P^{-1/2}||_2 <= max_norm`` (for projected gradient) by moving the
        state columns of ``A`` alone: ``A_x ← A_x + (Π(J) - J)``, ``Π`` the clip of the weighted singular values."""
        if self.lifted:
            raise OptionError("max_norm: the ball is on the re-lifted map's goal Jacobian; an observer propagated in "
                              "the lifted space takes none")
        gain, weight = self._check_constraint(max_norm, gain, weight)
        jacobian = self.goal_jacobian(gain).to(torch.float64)
        eye = torch.eye(self.state_dim, dtype=torch.float64, device=self.A.device)
        weight = weight.to(jacobian) if weight is not None else eye
        sqrt_w, inv_sqrt_w = spd_power(weight, 0.5), spd_power(weight, -0.5)
        projected = inv_sqrt_w @ project_spectral_ball(sqrt_w @ jacobian @ inv_sqrt_w, float(max_norm)) @ sqrt_w
        self.A[:, :self.state_dim] += (projected - jacobian).to(self.A)
        return self

    def projection(self) -> KoopmanObserver:
        return self

    def lifted_goal_jacobian(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        """``∂z_{k+1}/∂z_k (z, z)`` of the lifted-space map at the goal ``z* = φ(0)`` with ``u = -K G z``::

            J_z = A - B K G - [C_1 z*, ..., C_m z*] K G

        (``A`` alone without a gain). Detached, in the parameters' dtype; propagated in the lifted space only."""
        z = self.lifted_dim
        a = self.A.detach().to(torch.float64)
        if gain is None or self.input_dim == 0:
            return a.to(self.A.dtype)
        gain = self._check_feedback_gain(gain).to(a)
        read = gain @ torch.eye(self.state_dim, z, dtype=torch.float64, device=a.device)  # K G (m, z)
        jacobian = a - self.B.detach().to(a) @ read
        if self.bilinear_inputs > 0:
            goal = self.lifting(torch.zeros(1, self.state_dim, dtype=self.A.dtype, device=self.A.device))[0]
            at_goal = torch.einsum("irj,j->ri", self.bilinear_gains().to(a), goal.detach().to(a))  # (z, m)
            jacobian = jacobian - at_goal @ read
        return jacobian.to(self.A.dtype)

    def internal_dynamics(self, gain: torch.Tensor | None = None) -> torch.Tensor:
        """The Jacobian of the policy's own step at the goal ``x̂ = 0``, ``u = 0``: what ``certify`` judges (the
        local stability of what the policy carries). ``(n, n)`` re-lifted (:meth:`goal_jacobian`), ``(z, z)``
        propagated in the lifted space (:meth:`lifted_goal_jacobian`)."""
        return self.lifted_goal_jacobian(gain) if self.lifted else self.goal_jacobian(gain)

    def fit(self, states: torch.Tensor, inputs: torch.Tensor | None, observations: torch.Tensor, *,
            l1: float = 0.0, l1_dynamics: float = 0.0, ridge: float = 0.0, ridge_dynamics: float = 0.0,
            max_norm: float | None = None, gain: torch.Tensor | None = None, weight: torch.Tensor | None = None,
            copies=None, solver: str = "auto", **solver_options) -> KoopmanObserver:
        """Regress ``x̂_{k+1}`` on ``[φ(x̂_k), u_k, u_k ⊗ φ(x̂_k), y_{k+1}, 1]`` over every step of every trajectory.

        Minimises the plain sum of squares ``+ l1 ||L||_1 + ridge ||L||_F^2 + l1_dynamics ||[A B C d]||_1
        + ridge_dynamics ||[A B C]||_F^2`` (the authors use ``l1 = 2e-3`` and ``l1_dynamics = 1e-3``) over the
        state rows, the rows that run (their regression of ``φ(x̂_{k+1})`` has the same state rows). With
        both dynamics weights 0 the dynamics blocks are free. Shrinking the dynamics makes the estimate lean
        on the pixels: on swing-up demonstrations, which all follow one reference, free dynamics learn that
        path and the observer trusts its prediction over the camera once the closed loop leaves it.
        Pixels that never change are dropped inside the solve (``L = 0`` there).

        Args:
            states: the teacher's estimates ``x̂_1..x̂_T``, shape ``(B, T, n)``, ``T >= 2``.
            inputs: its controls ``u_1..u_{T-1}``, shape ``(B, T-1, m)``; ``None`` iff ``input_dim = 0``.
            observations: images ``y_1..y_T`` flattened, shape ``(B, T, p)`` (``uint8`` codes or intensities).
            l1, ridge: the pixel gain's weights. l1_dynamics: the L1 weight on ``A, B, C, d``.
            max_norm: radius of ``||P^{1/2} J P^{-1/2}||_2 <= max_norm`` on the goal Jacobian ``J`` (the policy's
                own dynamics at ``x̂ = 0``, :meth:`goal_jacobian`, linear in the parameters); with free dynamics
                blocks (no ``l1_dynamics`` / ``ridge_dynamics``). gain: the teacher's ``K (m, n)`` (needed when
                ``m > 0``); weight: ``P (n, n)``, default ``I``.
            copies: fit on the union of these transformed copies of the data (:class:`~p2t_torch.copies.Copy`:
                moves along the rail, mirrors), from their sufficient statistics: each copy's lifted regressors
                ``φ(M x̂ + c)`` are its own, its frames a gather of the plain pixel Gram, formed once on the
                distinct frames (:func:`~p2t_torch.copies.copy_statistics`). The closed form only: no L1, no
                ``max_norm``, solver ``"auto"`` or ``"lstsq"``.
            solver: as for :meth:`LinearObserver.fit <p2t_torch.LinearObserver.fit>` (``"auto"``: the closed
                form without any L1, else ADMM).
            **solver_options: ``tol``, ``max_iter``, ... of that solver.
        """
        if copies is not None:
            if l1 != 0 or l1_dynamics != 0 or max_norm is not None or solver not in ("auto", "lstsq") or solver_options:
                raise OptionError("copies: the fit on the copies' sufficient statistics is the closed form only "
                                  "(l1 = l1_dynamics = 0, no max_norm, solver 'auto' or 'lstsq', no solver options)")
            shrink = check_nonnegative(ridge_dynamics, "ridge_dynamics")
            blocks = [("lifted", self.lifted_dim, shrink), ("inputs", self.input_dim, shrink),
                      ("bilinear", self.bilinear_inputs * self.lifted_dim, shrink), ("offset", 1, 0.0)]
            return self.fit_on_copies(states, inputs, observations, copies, ridge=check_nonnegative(ridge, "ridge"),
                                      gain=gain, features=self.dynamics_regressors, free_blocks=blocks,
                                      targets=self.lift_estimate)
        return self.fit_regression(states, inputs, observations, solver=solver, solver_options=solver_options,
                                   l1=l1, l1_dynamics=l1_dynamics, ridge=ridge, ridge_dynamics=ridge_dynamics,
                                   max_norm=max_norm, gain=gain, weight=weight)

    def load_solution(self, coefficients: dict, pixel_gain: torch.Tensor, context: dict) -> torch.Tensor:
        """``A, B, C, L, d`` from the blocks ``lifted``, ``inputs``, ``bilinear``, ``offset`` and the pixel gain
        (absent blocks are zero); returns the goal Jacobian without feedback, ``A Φ'(0)``."""
        n = self.state_dim
        if "states" in coefficients:  # the constrained fit splits A into its state and feature columns
            coefficients = {**coefficients, "lifted": torch.cat([coefficients["states"], coefficients["features"]],
                                                                dim=1)}
        shapes = {"lifted": self.A.shape, "inputs": self.B.shape, "bilinear": self.C.shape}
        coefficients = {**{name: pixel_gain.new_zeros(shape) for name, shape in shapes.items()}, **coefficients}
        offset = coefficients.get("offset", pixel_gain.new_zeros(n, 1))
        for parameter, value in ((self.A, coefficients["lifted"]), (self.B, coefficients["inputs"]),
                                 (self.C, coefficients["bilinear"]), (self.L, pixel_gain), (self.d, offset[:, 0])):
            parameter.copy_(value.to(parameter))
        return self.internal_dynamics(context.get("gain")).to(pixel_gain)

    def pixel_gains(self) -> list[nn.Parameter]:
        return [self.L]

    def regression(self, states, inputs, observations, *, l1=0.0, l1_dynamics=0.0, ridge=0.0,
                   ridge_dynamics=0.0, max_norm=None, gain=None, weight=None) -> Regression:
        """Blocks ``lifted`` (``φ(x̂_k)``), ``inputs``, ``bilinear`` (``u ⊗ φ(x̂_k)``), ``offset`` and the pixels,
        targets ``x̂_{k+1}``; the dynamics blocks penalised by ``l1_dynamics`` / ``ridge_dynamics``. With
        ``max_norm`` the block ``lifted`` is split into ``states`` (``x̂_k``) and ``features``, and the ball is on
        ``states`` less the feedback of the others (:meth:`jacobian_maps`: ``J = θ_x - Σ_b θ_b K_b``,
        ``K_b = -E_b``)."""
        states, inputs, observations, batch, horizon = self._check_fit_data(states, inputs, observations)
        l1 = check_nonnegative(l1, "l1")
        l1_dynamics = check_nonnegative(l1_dynamics, "l1_dynamics")
        ridge = check_nonnegative(ridge, "ridge")
        ridge_dynamics = check_nonnegative(ridge_dynamics, "ridge_dynamics")
        if l1_dynamics > 0 and l1 == 0:
            raise OptionError("l1: with l1_dynamics > 0 the pixel gain needs an L1 weight too (the iterative "
                              "solvers certify only problems with L1 on every penalised block)")
        if max_norm is not None and self.lifted:
            raise OptionError("max_norm: the ball is on the re-lifted map's goal Jacobian; an observer propagated in "
                              "the lifted space takes none")
        gain, weight = self._check_constraint(max_norm, gain, weight)
        if max_norm is not None and (l1_dynamics > 0 or ridge_dynamics > 0):
            raise OptionError("max_norm: the ball on the goal Jacobian takes free dynamics blocks (l1_dynamics = 0, "
                              "ridge_dynamics = 0): the solvers constrain free blocks")
        pixels, kept = self._pixel_block(observations, l1=l1, ridge=ridge)
        work = dict(dtype=torch.float64, device=observations.device)
        states = states.to(**work)
        samples = batch * (horizon - 1)
        z_now = self.lifting(states[:, :-1]).reshape(samples, -1)
        u_now = inputs.reshape(samples, -1).to(**work) if inputs is not None else z_now.new_zeros(samples, 0)
        products = (u_now.unsqueeze(2) * z_now.unsqueeze(1)).reshape(samples, -1)  # [u_1 z, u_2 z, ...]
        if self.bilinear_inputs == 0:
            products = z_now.new_zeros(samples, 0)
        ones = z_now.new_ones(samples, 1)
        dynamics = [("lifted", z_now), ("inputs", u_now), ("bilinear", products), ("offset", ones)]
        dynamics = [(name, values) for name, values in dynamics if values.shape[1] > 0]  # no empty blocks
        if l1_dynamics > 0:  # the authors' L1 on every dynamics block and d
            blocks = []
            penalised = [Penalised(name, values, l1=l1_dynamics, ridge=0.0 if name == "offset" else ridge_dynamics)
                         for name, values in dynamics]
        elif ridge_dynamics > 0:  # ridge on A, B, C; the offset stays free
            blocks = [Regressors(name, values) for name, values in dynamics if name == "offset"]
            penalised = [Penalised(name, values, ridge=ridge_dynamics) for name, values in dynamics if name != "offset"]
        else:
            blocks, penalised = [Regressors(name, values) for name, values in dynamics], []
        constraint = None
        if max_norm is not None:
            n = self.state_dim
            blocks = [Regressors("states", z_now[:, :n]), Regressors("features", z_now[:, n:]),
                      *(block for block in blocks if block.name != "lifted")]
            maps = self.jacobian_maps(gain)
            constraint = BallConstraint(block="states", radius=float(max_norm),
                                        weight=weight.to(**work) if weight is not None else None,
                                        feedback={name: -value.to(**work) for name, value in maps.items()
                                                  if name != "states" and value.shape[0] > 0})
        targets = self.lift_estimate(states[:, 1:].reshape(samples, -1))  # φ(x̂_{k+1}) when every row runs
        problem = RegressionProblem(targets=targets, blocks=blocks, pixels=pixels,
                                    penalised=penalised, constraint=constraint)
        return Regression(problem, kept, {"gain": None if gain is None else gain.to(**work), "max_norm": max_norm})
