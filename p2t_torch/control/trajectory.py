"""Trajectory optimisation and tracking: iLQR, finite-horizon (time-varying) LQR and a tracking policy.

Costs are ``sum_{k<T} ½ (x_k - r_k)^T Q (x_k - r_k) + ½ u_k^T R u_k + ½ (x_T - r_T)^T Q_f (x_T - r_T)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn
from torch.func import jacrev, vmap

from p2t_torch.errors import OptionError, ShapeError, SolverError
from p2t_torch.validation import (
    as_matrices,
    as_tensor,
    check_finite,
    check_int,
    check_number,
    check_shape,
    check_system,
    check_weight,
)


@dataclass(frozen=True)
class TVLQRSolution:
    """``u_k = -K_k x_k`` for ``x_{k+1} = A_k x_k + B_k u_k``; ``S_k`` the cost-to-go ``x^T S_k x``."""

    K: torch.Tensor  # (T, m, n)
    S: torch.Tensor  # (T + 1, n, n)


def tvlqr(a: torch.Tensor, b: torch.Tensor, q: torch.Tensor, r: torch.Tensor, qf: torch.Tensor) -> TVLQRSolution:
    """Finite-horizon discrete LQR along ``A_k (T, n, n)``, ``B_k (T, n, m)`` by the backward Riccati recursion

    ``K_k = (R + B_k^T S_{k+1} B_k)^{-1} B_k^T S_{k+1} A_k``, ``S_k = Q + A_k^T S_{k+1} (A_k - B_k K_k)``,
    ``S_T = Q_f``.
    """
    a, b, q, r, qf = as_matrices(A=a, B=b, Q=q, R=r, Qf=qf)
    if a.ndim != 3:
        raise ShapeError(f"A: expected shape (T, n, n), found {tuple(a.shape)}")
    n, m = check_system(a, b)
    check_weight(q, n, "Q", definite=False)
    check_weight(r, m, "R", definite=True)
    check_weight(qf, n, "Qf", definite=False)
    horizon = a.shape[0]
    gains, costs = [], [qf]
    s = qf
    for k in reversed(range(horizon)):
        gain = torch.linalg.solve(r + b[k].mT @ s @ b[k], b[k].mT @ s @ a[k])
        s = q + a[k].mT @ s @ (a[k] - b[k] @ gain)
        s = 0.5 * (s + s.mT)
        gains.append(gain)
        costs.append(s)
    return TVLQRSolution(K=torch.stack(gains[::-1]), S=torch.stack(costs[::-1]))


@dataclass(frozen=True)
class ILQRResult:
    """A locally optimal trajectory: ``states (T+1, n)``, ``controls (T, m)``, feedback ``gains (T, m, n)``
    (``u = u_k + K_k (x - x_k)`` in the physical control), ``cost``, ``iterations``, ``converged``."""

    states: torch.Tensor
    controls: torch.Tensor
    gains: torch.Tensor
    cost: float
    iterations: int
    converged: bool


def _squash(v: torch.Tensor, limit: float | None) -> torch.Tensor:
    return v if limit is None else limit * torch.tanh(v / limit)


def ilqr(dynamics: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x0: torch.Tensor, U0: torch.Tensor,
         Q: torch.Tensor, R: torch.Tensor, Qf: torch.Tensor, x_ref: torch.Tensor, *, control_limit: float | None = None,
         state_penalty: Callable[[torch.Tensor], torch.Tensor] | None = None, max_iter: int = 200, tol: float = 1e-7,
         regularisation: float = 1e-6) -> ILQRResult:
    """Iterative LQR (Gauss-Newton DDP) with backtracking line search and Levenberg-Marquardt regularisation.

    Control bounds ``|u| <= control_limit`` are handled by squashing, ``u = c tanh(v / c)``: the solver
    optimises the unbounded ``v`` (so every iterate is feasible) and the cost is on the physical ``u``.

    Args:
        dynamics: discrete ``F(x, u)``, differentiable, on single vectors ``(n,), (m,)`` and on batches
            ``(S, n), (S, m)`` (the line search rolls out all step sizes as one batch).
        x0: ``(n,)``. U0: initial controls ``(T, m)``.
        Q, R, Qf: weights ``(n, n)``, ``(m, m)``, ``(n, n)``.
        x_ref: reference ``(n,)`` (a goal) or ``(T + 1, n)``.
        state_penalty: an extra running cost ``c(x (n,)) -> ()`` on ``x_1..x_T`` (for instance a soft rail
            limit), convex or not; its gradient and Gauss-Newton-safe Hessian (eigenvalues clipped at 0)
            come from autograd.

    Raises:
        SolverError: when no decrease can be found from the first iterate (non-finite rollouts).
    """
    x0 = check_shape(x0, (None,), "x0")
    U0 = check_shape(U0, (None, None), "U0").to(x0)  # noqa: N806
    x_ref = as_tensor(x_ref, "x_ref").to(x0)
    Q, R, Qf = (w.to(x0) for w in as_matrices(Q=Q, R=R, Qf=Qf))  # noqa: N806
    check_int(max_iter, "max_iter", low=1)
    check_number(tol, "tol", low=0.0, strict=True)
    n = x0.shape[0]
    horizon, m = U0.shape
    check_weight(Q, n, "Q", definite=False)
    check_weight(R, m, "R", definite=True)
    check_weight(Qf, n, "Qf", definite=False)
    for tensor, name in ((x0, "x0"), (U0, "U0")):
        check_finite(tensor, name)
    if control_limit is not None and not control_limit > 0:
        raise OptionError(f"control_limit: expected a number > 0, found {control_limit!r}")
    if horizon == 0 or m == 0:
        raise ShapeError(f"U0: expected controls of at least one step and one input, found shape {tuple(U0.shape)}")
    reference = (check_shape(x_ref, (n,), "x_ref").expand(horizon + 1, n) if x_ref.ndim == 1
                 else check_shape(x_ref, (horizon + 1, n), "x_ref"))
    probe = dynamics(x0, U0[0])  # one step, so a wrong shape or dtype is named here, not deep in autograd
    if not isinstance(probe, torch.Tensor) or probe.shape != x0.shape or probe.dtype != x0.dtype:
        found = (f"shape {tuple(probe.shape)}, {probe.dtype}" if isinstance(probe, torch.Tensor)
                 else type(probe).__name__)
        raise ShapeError(f"dynamics: expected x_next of shape {tuple(x0.shape)} and x0's dtype {x0.dtype}, found "
                         f"{found}")
    if control_limit is not None:
        inner = (U0 / control_limit).clamp(-0.999, 0.999)
        V = control_limit * torch.atanh(inner)
    else:
        V = U0.clone()

    def step(x, v):
        return dynamics(x, _squash(v, control_limit))

    jacobians = vmap(jacrev(step, argnums=(0, 1)))

    step_sizes = torch.tensor([1.0, 0.5, 0.25, 0.1, 0.05, 0.01, 0.001], dtype=x0.dtype)

    def rollout(v_nominal, x_nominal=None, k_ff=None, k_fb=None):
        """Rollouts for every step size at once: states ``(S, T+1, n)``, controls ``(S, T, m)``."""
        count = 1 if k_ff is None else step_sizes.shape[0]
        x = x0.expand(count, n)
        xs, vs = [x], []
        for k in range(horizon):
            v = v_nominal[k].expand(count, m)
            if k_ff is not None:
                v = v + step_sizes.unsqueeze(1) * k_ff[k] + (x - x_nominal[k]) @ k_fb[k].mT
            x = step(x, v)
            vs.append(v)
            xs.append(x)
        return torch.stack(xs, 1), torch.stack(vs, 1)

    def total_cost(xs, vs):
        """Costs of rollouts ``(S, T+1, n)``, ``(S, T, m)``: shape ``(S,)``."""
        error = xs - reference
        u = _squash(vs, control_limit)
        running = 0.5 * ((error[:, :-1] @ Q) * error[:, :-1]).sum((1, 2)) + 0.5 * ((u @ R) * u).sum((1, 2))
        if state_penalty is not None:
            running = running + vmap(vmap(state_penalty))(xs[:, 1:]).sum(1)
        return running + 0.5 * ((error[:, -1] @ Qf) * error[:, -1]).sum(1)

    if state_penalty is not None:
        penalty_gradient = vmap(torch.func.grad(state_penalty))
        penalty_hessian = vmap(torch.func.hessian(state_penalty))

    X, V = (t[0] for t in rollout(V))
    cost = float(total_cost(X[None], V[None])[0])
    if not math.isfinite(cost):
        raise SolverError("ilqr: the initial rollout is not finite")
    mu = regularisation
    converged = False
    iterations = 0
    gains_v = torch.zeros(horizon, m, n, dtype=x0.dtype)
    for iterations in range(1, max_iter + 1):  # noqa: B007 - the count is reported
        a, b = jacobians(X[:-1], V)
        # Derivatives of the cost in (x, v): Gauss-Newton on the squashed control.
        du_dv = torch.ones_like(V) if control_limit is None else 1.0 - torch.tanh(V / control_limit) ** 2
        u = _squash(V, control_limit)
        lx = (X - reference) @ Q.mT
        lxx = Q.expand(horizon + 1, n, n)
        if state_penalty is not None:  # on x_1..x_T, the states that the controls reach
            values, vectors = torch.linalg.eigh(penalty_hessian(X[1:]))
            lx = lx + torch.cat([torch.zeros_like(X[:1]), penalty_gradient(X[1:])])
            convexified = (vectors * values.clamp(min=0).unsqueeze(-2)) @ vectors.mT
            lxx = lxx + torch.cat([torch.zeros_like(Q)[None], convexified])
        lu = (u @ R.mT) * du_dv
        luu = du_dv.unsqueeze(-1) * R * du_dv.unsqueeze(-2)
        vx, vxx = (X[-1] - reference[-1]) @ Qf.mT, Qf
        if state_penalty is not None:
            vx, vxx = vx + lx[-1] - (X[-1] - reference[-1]) @ Q.mT, vxx + lxx[-1] - Q
        k_ff, k_fb = torch.zeros_like(V), torch.zeros(horizon, m, n, dtype=x0.dtype)
        failed = False
        for k in reversed(range(horizon)):
            qx = lx[k] + a[k].mT @ vx
            qu = lu[k] + b[k].mT @ vx
            qxx = lxx[k] + a[k].mT @ vxx @ a[k]
            quu = luu[k] + b[k].mT @ vxx @ b[k] + mu * torch.eye(m, dtype=x0.dtype)
            qux = b[k].mT @ vxx @ a[k]
            factor, info = torch.linalg.cholesky_ex(quu)
            if int(info) != 0:
                failed = True
                break
            k_ff[k] = -torch.cholesky_solve(qu.unsqueeze(-1), factor).squeeze(-1)
            k_fb[k] = -torch.cholesky_solve(qux, factor)
            vx = qx + k_fb[k].mT @ quu @ k_ff[k] + k_fb[k].mT @ qu + qux.mT @ k_ff[k]
            vxx = qxx + k_fb[k].mT @ quu @ k_fb[k] + k_fb[k].mT @ qux + qux.mT @ k_fb[k]
            vxx = 0.5 * (vxx + vxx.mT)
        if failed:
            mu = max(mu * 10.0, 1e-6)
            continue
        # Line search over all step sizes in one batched rollout; keep the best that decreases the cost.
        candidates_x, candidates_v = rollout(V, X, k_ff, k_fb)
        costs = total_cost(candidates_x, candidates_v)
        costs = torch.where(torch.isfinite(costs), costs, torch.full_like(costs, math.inf))
        best = int(costs.argmin())
        new_cost = float(costs[best])
        X_new, V_new = candidates_x[best], candidates_v[best]
        if not new_cost < cost:
            mu = max(mu * 10.0, 1e-6)
            if mu > 1e10:
                break
            continue
        improvement = cost - new_cost
        X, V, cost, gains_v = X_new, V_new, new_cost, k_fb
        mu = max(mu / 3.0, regularisation)
        if improvement <= tol * max(cost, 1.0):
            converged = True
            break
    du_dv = torch.ones_like(V) if control_limit is None else 1.0 - torch.tanh(V / control_limit) ** 2
    return ILQRResult(states=X, controls=_squash(V, control_limit), gains=du_dv.unsqueeze(-1) * gains_v,
                      cost=cost, iterations=iterations, converged=converged)


class TrajectoryTracker(nn.Module):
    """``u_k = clip(u_ref_k - K_k (x̂_k - x_ref_k))`` with ``x̂`` from a filter (an EKF for swing-up).

    Interface as :class:`~p2t_torch.control.LQGPolicy`: ``reset(x̂_0) -> u_0``, ``step(y_{k+1}) -> u_{k+1}``;
    after the reference ends it hands over to ``u = clip(-K x̂)`` when ``final_gain`` is given (the policy
    :class:`~p2t_torch.TrackingPolicy` does the same), else it keeps the last gain and reference.

    Args:
        filter: a Kalman filter or EKF with ``reset``/``step(u, y)``.
        states: ``x_ref (T + 1, n)``; controls: ``u_ref (T, m)``; gains: ``K_k (T, m, n)``.
        limit: ``|u| <= limit`` or ``None``.
        final_gain: ``K (m, n)`` of the stabilising LQR at the reference's end, or ``None``.
    """

    def __init__(self, filter: nn.Module, states: torch.Tensor, controls: torch.Tensor, gains: torch.Tensor,
                 limit: float | None = None, final_gain: torch.Tensor | None = None):
        super().__init__()
        controls = check_shape(controls, (None, None), "controls")
        horizon, m = controls.shape
        states = check_shape(states, (horizon + 1, None), "states")
        gains = check_shape(gains, (horizon, m, states.shape[1]), "gains")
        self.filter, self.limit = filter, limit
        self.register_buffer("x_ref", states.clone())
        self.register_buffer("u_ref", controls.clone())
        self.register_buffer("K", gains.clone())
        self.final_gain = None if final_gain is None else check_shape(final_gain, (m, states.shape[1]),
                                                                      "final_gain").clone()
        self.time = 0
        self.register_buffer("last_control", controls.new_zeros(0, m), persistent=False)

    @property
    def estimate(self) -> torch.Tensor:
        return self.filter.mean

    def _control(self) -> torch.Tensor:
        if self.final_gain is not None and self.time >= self.u_ref.shape[0]:
            u = -self.filter.mean @ self.final_gain.mT
        else:
            k = min(self.time, self.u_ref.shape[0] - 1)
            u = self.u_ref[k] - (self.filter.mean - self.x_ref[min(self.time, self.x_ref.shape[0] - 1)]) @ self.K[k].mT
        if self.limit is not None:
            u = u.clamp(-self.limit, self.limit)
        self.last_control = u
        return u

    def reset(self, initial_estimate: torch.Tensor, cov: torch.Tensor | None = None) -> torch.Tensor:
        self.time = 0
        self.filter.reset(initial_estimate, cov)
        return self._control()

    def step(self, measurement: torch.Tensor) -> torch.Tensor:
        self.filter.step(self.last_control, measurement)
        self.time += 1
        return self._control()
