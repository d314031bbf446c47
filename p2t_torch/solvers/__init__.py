"""Solvers of :class:`~p2t_torch.regression.RegressionProblem`, registered as data; the choice is resolved here only.

- ``"lstsq"``: exact closed form, for ``l1 = 0`` without a constraint.
- ``"fista"``: accelerated proximal gradient with exact projection, stopped on the duality gap.
- ``"admm"``: ADMM with an exact linear solve per step, the same projection and the same gap stop;
  robust to the near-singular pixel Grams of rendered images.
- ``"cvxpy"``: the SDP with the paper's LMI (Clarabel by default, or ``"cvxpy-scs"``).
- ``"auto"``: ``"lstsq"`` when it applies, else ``"admm"`` (measured faster than FISTA on image data).

Within a solver, the route it takes on a problem (closed form, ball only, eigenbasis, sample or pixel space)
is decided in :mod:`p2t_torch.solvers.paths` and returned as ``RegressionSolution.path``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from p2t_torch.errors import OptionError
from p2t_torch.regression import RegressionProblem, RegressionSolution
from p2t_torch.solvers.admm import solve_admm
from p2t_torch.solvers.closed_form import solve_closed_form
from p2t_torch.solvers.conic import solve_cvxpy
from p2t_torch.solvers.fista import solve_fista
from p2t_torch.solvers.paths import exact_path
from p2t_torch.validation import check_choice, check_int, check_number


@dataclass(frozen=True)
class Solver:
    """A registered solver: the function and the options it accepts (anything else is refused)."""

    run: Callable[..., RegressionSolution]
    options: frozenset[str]


ITERATIVE = frozenset({"tol", "max_iter", "check_every"})
REGISTRY: dict[str, Solver] = {
    "lstsq": Solver(solve_closed_form, frozenset()),
    "fista": Solver(solve_fista, ITERATIVE),
    "admm": Solver(solve_admm, ITERATIVE | {"rho", "relaxation", "acceleration"}),
    "cvxpy-scs": Solver(lambda problem, **options: solve_cvxpy(problem, backend="SCS", **options),
                        frozenset({"tol", "verbose"})),
    "cvxpy-clarabel": Solver(lambda problem, **options: solve_cvxpy(problem, backend="CLARABEL", **options),
                             frozenset({"tol", "verbose"})),
}
ALIASES = {"cvxpy": "cvxpy-clarabel"}
SolverName = Literal["auto", "lstsq", "fista", "admm", "cvxpy", "cvxpy-scs", "cvxpy-clarabel"]
SOLVERS: tuple[str, ...] = ("auto", "lstsq", "fista", "admm", *ALIASES, "cvxpy-scs", "cvxpy-clarabel")


def resolve_solver(solver: str, problem: RegressionProblem) -> str:
    """The concrete solver that ``solver`` names for ``problem`` (``"auto"`` resolved)."""
    check_choice(solver, SOLVERS, "solver")
    if solver == "auto":
        return "lstsq" if not problem.has_l1 and problem.constraint is None else "admm"
    return ALIASES.get(solver, solver)


def solve(problem: RegressionProblem, solver: str = "auto", **options) -> tuple[RegressionSolution, str]:
    """Solve ``problem`` with ``solver``; returns the solution and the concrete solver's name.

    ``options`` go to the solver: ``tol``, ``max_iter``, ``check_every`` for FISTA and ADMM (plus
    ``rho``, ``relaxation``, ``acceleration``); ``tol``, ``verbose`` for cvxpy; none for the closed form.
    """
    name = resolve_solver(solver, problem)
    if problem.pixels.penalty is not None and name != "lstsq":
        raise OptionError(f"disturbances: the marginalised (robust) fit is solved in closed form only (l1 = 0, no "
                          f"max_norm, solver 'auto' or 'lstsq'); {name!r} was asked")
    check_options(options)
    entry = REGISTRY[name]
    raise_unknown({key: value for key, value in options.items() if key not in entry.options}, name)
    solution = entry.run(problem, **options)
    if not solution.path:  # a one-path solver (lstsq, cvxpy): the path is its name
        solution = dataclasses.replace(solution, path=exact_path(name, problem))
    return solution, name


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
    if "acceleration" in options:
        check_int(options["acceleration"], "acceleration", low=0)
    if "verbose" in options and not isinstance(options["verbose"], bool):
        raise OptionError(f"verbose: expected True or False, found {options['verbose']!r}")


def raise_unknown(options: dict, name: str) -> None:
    """Refuse solver options that ``name`` does not take."""
    if options:
        raise OptionError(f"solver '{name}' does not take option(s) {sorted(options)}")


__all__ = ["REGISTRY", "SOLVERS", "Solver", "SolverName", "resolve_solver", "solve", "solve_admm",
           "solve_closed_form", "solve_cvxpy", "solve_fista"]
