"""Solvers of :class:`~p2t_torch.regression.ObserverProblem`; the choice is resolved here only.

- ``"lstsq"``: exact closed form, for ``l1 = 0`` without a constraint.
- ``"fista"``: accelerated proximal gradient with exact projection, stopped on the duality gap.
- ``"admm"``: ADMM with an exact linear solve per step, the same projection and the same gap stop;
  robust to the near-singular pixel Grams of rendered images.
- ``"cvxpy"``: the SDP with the paper's LMI (Clarabel by default, or ``"cvxpy-scs"``).
- ``"auto"``: ``"lstsq"`` when it applies, else ``"admm"`` (measured faster than FISTA on image data).
"""

from __future__ import annotations

from typing import Literal

from p2t_torch.errors import OptionError
from p2t_torch.regression import ObserverProblem, ObserverSolution
from p2t_torch.solvers.admm import solve_admm
from p2t_torch.solvers.closed_form import solve_closed_form
from p2t_torch.solvers.conic import solve_cvxpy
from p2t_torch.solvers.fista import solve_fista
from p2t_torch.validation import check_choice, check_int, check_number

SolverName = Literal["auto", "lstsq", "fista", "admm", "cvxpy", "cvxpy-scs", "cvxpy-clarabel"]
SOLVERS: tuple[str, ...] = ("auto", "lstsq", "fista", "admm", "cvxpy", "cvxpy-scs", "cvxpy-clarabel")


def resolve_solver(solver: str, problem: ObserverProblem) -> str:
    """The concrete solver that ``solver`` names for ``problem`` (``"auto"`` resolved)."""
    check_choice(solver, SOLVERS, "solver")
    if solver == "auto":
        return "lstsq" if problem.l1 == 0 and problem.max_norm is None else "admm"
    return "cvxpy-clarabel" if solver == "cvxpy" else solver


def solve(problem: ObserverProblem, solver: str = "auto", **options) -> tuple[ObserverSolution, str]:
    """Solve ``problem`` with ``solver``; returns the solution and the concrete solver's name.

    ``options`` go to the solver: ``tol``, ``max_iter``, ``check_every`` for FISTA and ADMM (plus
    ``rho``, ``relaxation``); ``tol``, ``verbose`` for cvxpy; none for the closed form.
    """
    name = resolve_solver(solver, problem)
    check_options(options)
    if name == "lstsq":
        raise_unknown(options, name)
        return solve_closed_form(problem), name
    if name == "fista":
        allowed = {"tol", "max_iter", "check_every"}
        raise_unknown({k: v for k, v in options.items() if k not in allowed}, name)
        return solve_fista(problem, **options), name
    if name == "admm":
        allowed = {"tol", "max_iter", "check_every", "rho", "relaxation"}
        raise_unknown({k: v for k, v in options.items() if k not in allowed}, name)
        return solve_admm(problem, **options), name
    allowed = {"tol", "verbose"}
    raise_unknown({k: v for k, v in options.items() if k not in allowed}, name)
    backend = "SCS" if name == "cvxpy-scs" else "CLARABEL"
    return solve_cvxpy(problem, backend=backend, **options), name


def check_options(options: dict) -> None:
    """Refuse out-of-range values of the options that any solver takes, naming the option."""
    for key in ("max_iter", "check_every"):
        if key in options:
            check_int(options[key], key, low=1)
    for key in ("tol", "rho"):
        if options.get(key) is not None:  # rho=None: ADMM's own starting rule
            check_number(options[key], key, low=0.0, strict=True)
    if "relaxation" in options:
        relaxation = check_number(options["relaxation"], "relaxation", low=0.0, strict=True)
        if relaxation >= 2.0:
            raise OptionError(f"relaxation: expected a number in (0, 2), found {relaxation!r}")
    if "verbose" in options and not isinstance(options["verbose"], bool):
        raise OptionError(f"verbose: expected True or False, found {options['verbose']!r}")


def raise_unknown(options: dict, name: str) -> None:
    """Refuse solver options that ``name`` does not take."""
    if options:
        raise OptionError(f"solver '{name}' does not take option(s) {sorted(options)}")


__all__ = ["SOLVERS", "SolverName", "resolve_solver", "solve", "solve_admm", "solve_closed_form", "solve_cvxpy",
           "solve_fista"]
