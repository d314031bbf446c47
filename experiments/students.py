"""Named students of an experiment: a registry from a name to the recipe that builds and fits (or trains) it.

An experiment keeps one :class:`StudentRegistry`; adding a student is one registration,

    @COMPARE_STUDENTS.register("my-student", closed_form=True)
    def my_student(context, lr):
        ...
        return Trained(policy, seconds, parameters)

and the experiment's settings, its loop and its report take the new name with no other change.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from p2t_torch.errors import OptionError


@dataclass(frozen=True)
class Student:
    """A registered student: ``recipe(context, lr) -> result`` and whether it has a learning rate to choose.

    Attributes:
        name: the name settings and reports use.
        recipe: builds the student from the experiment's ``context`` and fits or trains it at learning rate ``lr``
            (ignored when ``closed_form``).
        closed_form: fitted by one solve: no learning rate is searched for it.
    """

    name: str
    recipe: Callable[..., Any]
    closed_form: bool = False


class StudentRegistry:
    """``name -> Student``, in registration order (the order a default run and its report use)."""

    def __init__(self, experiment: str):
        self.experiment = experiment
        self._students: dict[str, Student] = {}

    def register(self, name: str, *, closed_form: bool = False) -> Callable[[Callable], Callable]:
        """Decorator: register ``recipe`` as student ``name``.

        Raises:
            OptionError: when ``name`` is taken by another recipe.
        """

        def add(recipe: Callable) -> Callable:
            if name in self._students and self._students[name].recipe is not recipe:
                raise OptionError(f"students: {name!r} is already registered in {self.experiment}")
            self._students[name] = Student(name, recipe, closed_form)
            return recipe

        return add

    def unregister(self, name: str) -> None:
        self._students.pop(name, None)

    def __getitem__(self, name: str) -> Student:
        if name not in self._students:
            raise OptionError(f"students: unknown student {name!r}; expected some of {self.names()}")
        return self._students[name]

    def __contains__(self, name: object) -> bool:
        return name in self._students

    def __iter__(self) -> Iterator[str]:
        return iter(self._students)

    def names(self) -> list[str]:
        return list(self._students)

    def check(self, names: list[str]) -> list[str]:
        """``names`` when every one is registered (else the one-line error of :meth:`__getitem__`)."""
        for name in names:
            self[name]
        return names


__all__ = ["Student", "StudentRegistry"]
