"""Training callbacks: keep the epoch a caller's closed-loop score likes best, or the step of the lowest held-out
error (early stopping that keeps the best weights instead of stopping)."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass

import pytorch_lightning as pl
import torch
from torch import nn

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int

EPOCH_TIES = ("later", "earlier")  # which of two equally scored epochs BestEpochOnValidation keeps


class BestEpochOnValidation(pl.Callback):
    """Keep, for each controller, the weights of the epoch it closed the loop best on the validation starts.

    Every ``every_n_epochs`` training epochs and after the last one, each controller is built from ``model``'s
    current weights, ``controllers[name](model) -> policy``, and scored, ``score(policy) -> float`` (the
    fraction of validation starts held). A copy of the weights is kept at each controller's best score; ties
    keep the ``"later"`` epoch (the default: among equals, the longer-trained model, so a run whose checks all
    tie keeps what a run without checks would) or the ``"earlier"`` one. :meth:`best_model` returns a copy of
    ``model`` with them.

    Attributes:
        history: ``{name: [(epoch, score), ...]}``, epochs counted from 1.
        seconds: wall-clock spent building and scoring, to subtract from the training time.
    """

    def __init__(self, model: nn.Module, controllers: dict[str, Callable[[nn.Module], object]],
                 score: Callable[[object], float], every_n_epochs: int, ties: str = "later"):
        if not controllers:
            raise OptionError("controllers: expected at least one controller to score")
        if ties not in EPOCH_TIES:
            raise OptionError(f"ties: expected one of {list(EPOCH_TIES)}, found {ties!r}")
        self.ties = ties
        self.model, self.controllers, self.score = model, dict(controllers), score
        self.every_n_epochs = check_int(every_n_epochs, "every_n_epochs", low=1)
        self.history: dict[str, list[tuple[int, float]]] = {name: [] for name in self.controllers}
        self.best: dict[str, tuple[int, float, dict]] = {}
        self.seconds = 0.0

    def on_train_epoch_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        epoch = trainer.current_epoch + 1
        if epoch % self.every_n_epochs and epoch != trainer.max_epochs:
            return
        started = time.perf_counter()
        was_training = self.model.training
        self.model.eval()
        with torch.no_grad():
            for name, build in self.controllers.items():
                value = float(self.score(build(self.model)))
                self.history[name].append((epoch, value))
                kept = self.best[name][1] if name in self.best else float("-inf")
                if value > kept or (value == kept and self.ties == "later"):
                    self.best[name] = (epoch, value, copy.deepcopy(self.model.state_dict()))
        self.model.train(was_training)
        self.seconds += time.perf_counter() - started

    def best_epoch(self, name: str) -> tuple[int, float]:
        """``(epoch, score)`` of controller ``name``'s best check."""
        if name not in self.best:
            raise OptionError(f"name: no check of controller {name!r} yet; scored: {sorted(self.best)}")
        epoch, value, _ = self.best[name]
        return epoch, value

    def best_model(self, name: str) -> nn.Module:
        """A copy of ``model`` holding the weights of controller ``name``'s best epoch."""
        self.best_epoch(name)
        model = copy.deepcopy(self.model)
        model.load_state_dict(self.best[name][2])
        return model


@dataclass
class HeldOutOutcome:
    """What a :class:`BestStepOnHeldOut` run leaves: the best check's ``step`` and ``error``, its ``details``
    (the error function's mapping), the training curve ``history`` ``[(step, details), ...]`` and ``model`` holding
    the best weights. Plain data: it pickles (unlike the callback, which holds its error function)."""

    step: int
    error: float
    details: dict
    history: list
    model: nn.Module


class BestStepOnHeldOut(pl.Callback):
    """Every ``every_n_steps`` optimizer steps and after the last, ``error(model) -> dict`` with a key ``"error"``
    (lower is better: a held-out per-state RMSE, say) is evaluated (on a CPU copy of a model trained elsewhere),
    recorded, and the weights of the lowest are kept (ties keep the later step).
    :meth:`best_model` returns a copy of ``model`` holding them.

    Attributes:
        history: ``[(step, {"error": ..., ...}), ...]``, the training curve.
        seconds: wall-clock spent in the checks, to subtract from the training time.
    """

    def __init__(self, model: nn.Module, error: Callable[[nn.Module], dict], every_n_steps: int):
        self.model, self.error = model, error
        self.every_n_steps = check_int(every_n_steps, "every_n_steps", low=1)
        self.history: list[tuple[int, dict]] = []
        self.best: tuple[int, float, dict] | None = None
        self.seconds = 0.0

    def check(self, step: int) -> None:
        if self.history and self.history[-1][0] == step:
            return
        started = time.perf_counter()
        was_training = self.model.training
        self.model.eval()
        on_cpu = all(t.device.type == "cpu" for t in [*self.model.parameters(), *self.model.buffers()])
        with torch.no_grad():  # the error functions hold their data on the CPU
            found = dict(self.error(self.model if on_cpu else copy.deepcopy(self.model).cpu()))
        self.model.train(was_training)
        if "error" not in found:
            raise OptionError(f"error: expected a mapping with an 'error' entry, found keys {sorted(found)}")
        value = float(found["error"])
        self.history.append((step, found))
        if self.best is None or value <= self.best[1]:
            self.best = (step, value, copy.deepcopy(self.model.state_dict()))
        self.seconds += time.perf_counter() - started

    def on_train_batch_end(self, trainer: pl.Trainer, module: pl.LightningModule, outputs, batch, index) -> None:
        if trainer.global_step % self.every_n_steps == 0:
            self.check(trainer.global_step)

    def on_train_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        self.check(trainer.global_step)

    def best_step(self) -> tuple[int, float]:
        """``(step, error)`` of the best check."""
        if self.best is None:
            raise OptionError("best_step: no check has run yet")
        return self.best[0], self.best[1]

    def best_model(self) -> nn.Module:
        """A copy of ``model`` holding the weights of the best check."""
        self.best_step()
        model = copy.deepcopy(self.model)
        model.load_state_dict(self.best[2])
        return model

    def outcome(self) -> HeldOutOutcome:
        """The best check, its curve and a copy of the model at it (:class:`HeldOutOutcome`)."""
        step, error = self.best_step()
        details = dict(self.history[[s for s, _ in self.history].index(step)][1])
        return HeldOutOutcome(step, error, details, list(self.history), self.best_model())


__all__ = ["EPOCH_TIES", "BestEpochOnValidation", "BestStepOnHeldOut", "HeldOutOutcome"]
