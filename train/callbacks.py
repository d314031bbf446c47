"""Training callbacks: closed-loop success on validation starts, what the experiment selects on."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable

import pytorch_lightning as pl
import torch
from torch import nn

from envs.closed_loop import run_closed_loop
from envs.pixel_cartpole import PixelCartPoleConfig
from p2t_torch import OutputFeedbackPolicy
from p2t_torch.errors import OptionError
from p2t_torch.validation import check_int
from train.config import ExperimentConfig
from train.pipeline import FORCE_LIMIT, starts_and_seeds, teacher_gain

EPOCH_TIES = ("later", "earlier")  # which of two equally scored epochs BestEpochOnValidation keeps


class ClosedLoopValidation(pl.Callback):
    """Every ``every_n_epochs`` validation epochs, close the loop on pixels from ``starts`` of the
    experiment's validation starts (the sweep's, for ``preset``) and log ``closed_loop_success`` (the
    fraction that the sweep's scoring counts as held) and ``closed_loop_error_median``.

    The camera and plant are the demonstrations' own (their stored ``env``); the torque is the teacher's
    ``u = clip(-K x̂)``. Runs on the global-zero process only.
    """

    def __init__(self, every_n_epochs: int = 5, starts: int = 10, preset: str = "paper"):
        self.every_n_epochs = check_int(every_n_epochs, "every_n_epochs", low=1)
        self.starts = check_int(starts, "starts", low=1)
        self.preset = preset
        self.history: list[tuple[int, float]] = []

    def on_validation_epoch_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        if trainer.sanity_checking or (trainer.current_epoch + 1) % self.every_n_epochs:
            return
        success, median = float("nan"), float("nan")
        if trainer.is_global_zero:
            success, median = self.evaluate(module.observer, trainer.datamodule)
            self.history.append((trainer.current_epoch, success))
        module.log("closed_loop_success", success, rank_zero_only=True)
        module.log("closed_loop_error_median", median, rank_zero_only=True)

    def evaluate(self, observer, datamodule) -> tuple[float, float]:
        """``(success rate, error median)`` of ``observer`` in closed loop."""
        stored = datamodule.demonstrations().config.get("env")
        env = PixelCartPoleConfig.from_dict(stored) if stored else PixelCartPoleConfig()
        config = ExperimentConfig.preset(self.preset)
        starts, seeds = starts_and_seeds(config, "validation", self.starts)
        folded = observer.folded
        policy = OutputFeedbackPolicy(observer, teacher_gain(env).to(observer.parameter_like()),
                                      limit=None if folded else FORCE_LIMIT)
        was_training = observer.training
        with torch.no_grad():
            loops = run_closed_loop(policy, starts, seeds, config=env, horizon=config.test_horizon, observe="pixels")
        observer.train(was_training)
        summary = loops.score.summary()
        return float(summary["success_rate"]), float(summary["error_median"])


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


__all__ = ["EPOCH_TIES", "BestEpochOnValidation", "ClosedLoopValidation"]
