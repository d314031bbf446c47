"""Which path a solver takes on a problem, decided in one place and named in the fit report.

A solver asked by name (``"admm"``, ``"fista"``) still takes the cheapest exact route the problem allows:

- ``<solver>/closed-form``: no L1 and no constraint: the exact closed form.
- ``<solver>/ball-only``: the constraint without L1: ``L`` and the free blocks eliminated, iterating on ``S (n, n)``.
- ``admm/eigenbasis``: wide, unconstrained, L1 on every column and no ridge, where rotating into the sample
  kernel's eigenbasis pays (:func:`~p2t_torch.solvers.eigen_admm.applies`): one pass over the pixels a step.
- ``<solver>/sample-space`` or ``<solver>/pixel-space``: the general iteration on the reduced problem, its linear
  algebra in the ``N x N`` sample kernel (more kept pixels than samples) or the ``q x q`` pixel Gram.
- ``lstsq``, ``cvxpy-clarabel``, ``cvxpy-scs``: one path each.
"""

from __future__ import annotations

from p2t_torch.regression import RegressionProblem
from p2t_torch.solvers.eigen_admm import applies as eigen_basis_applies
from p2t_torch.solvers.reduced import ReducedProblem

ITERATIVE_SOLVERS = ("admm", "fista")


def exact_path(solver: str, problem: RegressionProblem) -> str | None:
    """The path of ``solver`` on ``problem`` when it needs no reduced problem to decide, else ``None``."""
    if solver not in ITERATIVE_SOLVERS:
        return solver
    if not problem.has_l1 and problem.constraint is None:
        return f"{solver}/closed-form"
    if not problem.has_l1:
        return f"{solver}/ball-only"
    return None


def iterative_path(solver: str, problem: RegressionProblem, reduced: ReducedProblem) -> str:
    """The path of an iterative ``solver`` on a problem with L1, given its ``reduced`` form."""
    if solver == "admm" and eigen_basis_applies(problem, reduced):
        return "admm/eigenbasis"
    return f"{solver}/{'sample' if reduced.gram_ll is None else 'pixel'}-space"


__all__ = ["ITERATIVE_SOLVERS", "exact_path", "iterative_path"]
