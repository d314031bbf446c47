"""The observer regression as a cvxpy program with the paper's LMI: the exact reference solver.

    minimise   ||X A^T + U B^T + Y L^T + 1 d^T - X_next||_F^2 + l1 ||L||_1 + ridge ||L||_F^2
    subject to [[r I, S], [S^T, r I]] >= 0,   S = P^{1/2} (A - B K) P^{-1/2}

The LMI is equivalent to ``||S||_2 <= r``. Meant for moderate sizes: cvxpy builds the full problem.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from p2t_torch.errors import SolverError
from p2t_torch.linalg import project_spectral_ball, spd_power
from p2t_torch.regression import ObserverProblem, ObserverSolution

ConicSolver = Literal["CLARABEL", "SCS"]


def solve_cvxpy(problem: ObserverProblem, *, backend: ConicSolver = "CLARABEL", tol: float = 1e-8,
                verbose: bool = False) -> ObserverSolution:
    """Solve with cvxpy and ``backend``; the returned ``A`` satisfies the constraint exactly.

    Interior-point and splitting solutions can overshoot the ball by their tolerance, so ``A - B K``
    is finally projected onto it (a change of the order of ``tol``).

    Raises:
        SolverError: when cvxpy or the backend is missing, or the solve is not optimal.
    """
    try:
        import cvxpy as cp
    except ImportError as error:  # pragma: no cover - cvxpy is a dependency
        raise SolverError("solver 'cvxpy': cvxpy is not installed") from error
    if backend not in cp.installed_solvers():
        raise SolverError(f"solver 'cvxpy': backend {backend} is not installed "
                          f"(installed: {cp.installed_solvers()})")
    to_numpy = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
    states, inputs, pixels, targets = (to_numpy(t) for t in
                                       (problem.states, problem.inputs, problem.pixels, problem.targets))
    n, m, q = problem.state_dim, problem.input_dim, pixels.shape[1]
    a = cp.Variable((n, n), name="A")
    b = cp.Variable((n, m), name="B") if m else None
    gain_l = cp.Variable((n, q), name="L")
    d = cp.Variable(n, name="d")
    prediction = states @ a.T + pixels @ gain_l.T + np.ones((states.shape[0], 1)) @ cp.reshape(d, (1, n), order="C")
    if b is not None:
        prediction = prediction + inputs @ b.T
    cost = cp.sum_squares(prediction - targets)
    if problem.l1:
        cost = cost + problem.l1 * cp.norm1(gain_l)
    if problem.ridge:
        cost = cost + problem.ridge * cp.sum_squares(gain_l)
    constraints = []
    if problem.max_norm is not None:
        dynamics = a - b @ to_numpy(problem.gain_or_zero()) if b is not None else a
        if problem.weight is not None:
            weight = problem.weight.double().cpu()
            dynamics = to_numpy(spd_power(weight, 0.5)) @ dynamics @ to_numpy(spd_power(weight, -0.5))
        radius_eye = problem.max_norm * np.eye(n)
        constraints.append(cp.bmat([[radius_eye, dynamics], [dynamics.T, radius_eye]]) >> 0)
    program = cp.Problem(cp.Minimize(cost), constraints)
    options = {"CLARABEL": {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol},
               "SCS": {"eps_abs": tol, "eps_rel": tol, "max_iters": 100_000}}[backend]
    try:
        program.solve(solver=backend, verbose=verbose, **options)
    except cp.error.SolverError as error:
        raise SolverError(f"solver 'cvxpy' ({backend}) failed: {error}") from error
    if program.status not in ("optimal", "optimal_inaccurate"):
        raise SolverError(f"solver 'cvxpy' ({backend}) ended with status '{program.status}'")
    like = problem.states
    as_tensor = lambda v: torch.as_tensor(v, dtype=like.dtype, device=like.device)  # noqa: E731
    a_value = as_tensor(a.value)
    b_value = as_tensor(b.value) if b is not None else like.new_zeros(n, 0)
    if problem.max_norm is not None:
        a_value = _snap_to_ball(problem, a_value, b_value)
    iterations = int(program.solver_stats.num_iters or 0)
    return ObserverSolution(A=a_value, B=b_value, L=as_tensor(gain_l.value), d=as_tensor(d.value),
                            iterations=iterations, gap=None, converged=program.status == "optimal")


def _snap_to_ball(problem: ObserverProblem, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Project ``S = P^{1/2}(A - B K)P^{-1/2}`` onto ``||S||_2 <= r`` and map back to ``A``."""
    gain = problem.gain_or_zero()
    weight = problem.weight if problem.weight is not None else torch.eye(a.shape[0], dtype=a.dtype)
    sqrt_w, inv_sqrt_w = spd_power(weight.to(a), 0.5), spd_power(weight.to(a), -0.5)
    scaled = project_spectral_ball(sqrt_w @ (a - b @ gain) @ inv_sqrt_w, problem.max_norm)
    return inv_sqrt_w @ scaled @ sqrt_w + b @ gain
