"""The closed-loop check of ``p2t train``: success on the stabilisation sweep's validation starts."""

from __future__ import annotations

import pytorch_lightning as pl
import torch
from p2t.envs.closed_loop import run_closed_loop
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.pipeline import FORCE_LIMIT, starts_and_seeds, teacher_gain

from p2t_torch import OutputFeedbackPolicy
from p2t_torch.validation import check_int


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


__all__ = ["ClosedLoopValidation"]
