"""The regression as a cvxpy program with the paper's LMI: the exact reference solver.

    minimise   ||sum_b Z_b C_b^T + Y L^T - T||_F^2 + l1 ||L||_1 + ridge ||L||_F^2
    subject to [[r I, S], [S^T, r I]] >= 0,   S = P^{1/2} (C_c - sum_b C_b K_b) P^{-1/2}

The LMI is equivalent to ``||S||_2 <= r``. Meant for moderate sizes: cvxpy builds the full problem.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch

from p2t_torch.errors import SolverError
from p2t_torch.linalg import project_weighted_ball, spd_power
from p2t_torch.regression import RegressionProblem, RegressionSolution

ConicSolver = Literal["CLARABEL", "SCS"]


def solve_cvxpy(problem: RegressionProblem, *, backend: ConicSolver = "CLARABEL", tol: float = 1e-8,
                verbose: bool = False) -> RegressionSolution:
    """Solve with cvxpy and ``backend``; the returned coefficients satisfy the constraint exactly.

    Interior-point and splitting solutions can overshoot the ball by their tolerance, so ``M`` is
    finally projected onto it (a change of the order of ``tol``).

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
    pixels, targets = to_numpy(problem.pixels.values), to_numpy(problem.targets)
    t, q = problem.target_dim, pixels.shape[1]
    variables = {block.name: cp.Variable((t, block.values.shape[1]), name=block.name)
                 for block in problem.blocks if block.values.shape[1]}
    gain_l = cp.Variable((t, q), name="L")
    prediction = pixels @ gain_l.T
    for block in problem.blocks:
        if block.name in variables:
            prediction = prediction + to_numpy(block.values) @ variables[block.name].T
    penalised = {block.name: cp.Variable((t, block.values.shape[1]), name=block.name) for block in problem.penalised}
    for block in problem.penalised:
        prediction = prediction + to_numpy(block.values) @ penalised[block.name].T
    cost = cp.sum_squares(prediction - targets)
    weighted = [(problem.pixels, gain_l), *((block, penalised[block.name]) for block in problem.penalised)]
    for weights, variable in weighted:
        if weights.l1:
            cost = cost + weights.l1 * cp.norm1(variable)
        if weights.ridge:
            cost = cost + weights.ridge * cp.sum_squares(variable)
    constraints = []
    constraint = problem.constraint
    if constraint is not None:
        matrix = variables[constraint.block]
        for name, gain in constraint.feedback.items():
            if name in variables:
                matrix = matrix - variables[name] @ to_numpy(gain)
        if constraint.weight is not None:
            weight = constraint.weight.double().cpu()
            matrix = to_numpy(spd_power(weight, 0.5)) @ matrix @ to_numpy(spd_power(weight, -0.5))
        radius_eye = constraint.radius * np.eye(t)
        constraints.append(cp.bmat([[radius_eye, matrix], [matrix.T, radius_eye]]) >> 0)
    program = cp.Problem(cp.Minimize(cost), constraints)
    options = {"CLARABEL": {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol},
               "SCS": {"eps_abs": tol, "eps_rel": tol, "max_iters": 100_000}}[backend]
    try:
        program.solve(solver=backend, verbose=verbose, **options)
    except cp.error.SolverError as error:
        raise SolverError(f"solver 'cvxpy' ({backend}) failed: {error}") from error
    if program.status not in ("optimal", "optimal_inaccurate"):
        raise SolverError(f"solver 'cvxpy' ({backend}) ended with status '{program.status}'")
    like = problem.targets
    as_tensor = lambda v: torch.as_tensor(v, dtype=like.dtype, device=like.device)  # noqa: E731
    coefficients = {block.name: (as_tensor(variables[block.name].value) if block.name in variables
                                 else like.new_zeros(t, 0)) for block in problem.blocks}
    coefficients.update({name: as_tensor(variable.value) for name, variable in penalised.items()})
    if constraint is not None:
        coefficients[constraint.block] = _snap_to_ball(problem, coefficients)
    iterations = int(program.solver_stats.num_iters or 0)
    return RegressionSolution(coefficients=coefficients, pixels=as_tensor(gain_l.value), iterations=iterations,
                              gap=None, converged=program.status == "optimal")


def _snap_to_ball(problem: RegressionProblem, coefficients: dict[str, torch.Tensor]) -> torch.Tensor:
    """The constrained block's coefficient with ``M = C_c - sum_b C_b K_b`` projected onto the ball."""
    constraint = problem.constraint
    feedback = sum((coefficients[name] @ gain.to(coefficients[name]) for name, gain in constraint.feedback.items()),
                   torch.zeros_like(coefficients[constraint.block]))
    weight = constraint.weight.to(feedback) if constraint.weight is not None else None
    return project_weighted_ball(coefficients[constraint.block], constraint.radius, weight, offset=feedback)
