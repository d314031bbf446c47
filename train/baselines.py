"""Lightning training of the deep baselines on the same windows of demonstrations as the observers.

- :class:`DeepKoopmanTraining`: ``w_r reconstruction + w_p prediction + w_l linearity`` of
  :meth:`~p2t.models.baselines.DeepKoopman.losses` on windows of ``k + 1`` steps (frames stacked by the data module).
- :class:`CloningTraining`: ``||π(stack_t) - u_t||^2`` over the window's ``k`` steps (the teacher's command
  at ``t`` from the frames up to ``y_t``).

Both take Adam at ``lr``, or with ``max_steps`` AdamW with ``weight_decay`` and a cosine decay over that budget.

The :class:`~p2t.train.training.ObserverTraining` module trains :class:`~p2t.models.baselines.VirtualSensor` as any
observer (its one-step loss is the sensor's regression, since it ignores ``x̂_k`` and ``u_k``).
"""

from __future__ import annotations

import pytorch_lightning as pl
import torch
from p2t.models.baselines import ClonedPolicy, DeepKoopman
from p2t.train.optimisation import adamw_cosine

from p2t_torch.errors import OptionError
from p2t_torch.validation import check_nonnegative, check_number


def _intensities(images: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return images.to(like.dtype) / 255.0 if images.dtype == torch.uint8 else images.to(like.dtype)


class DeepKoopmanTraining(pl.LightningModule):
    """Adam on the weighted deep Koopman losses; logs each loss and their sum."""

    def __init__(self, model: DeepKoopman, *, reconstruction: float = 1.0, prediction: float = 1.0,
                 linearity: float = 0.1, lr: float = 1e-3, weight_decay: float = 0.0, max_steps: int | None = None):
        super().__init__()
        if not isinstance(model, DeepKoopman):
            raise OptionError(f"model: expected a DeepKoopman, found {type(model).__name__}")
        self.model = model
        self.weights = {"reconstruction": check_nonnegative(reconstruction, "reconstruction"),
                        "prediction": check_nonnegative(prediction, "prediction"),
                        "linearity": check_nonnegative(linearity, "linearity")}
        self.lr = check_number(lr, "lr", low=0.0, strict=True)
        self.weight_decay, self.max_steps = weight_decay, max_steps

    def total(self, batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if "inputs" not in batch:
            raise OptionError("inputs: the deep Koopman model needs the teacher's commands (a data module "
                              "with folded=False)")
        like = self.model.decoder.weight
        losses = self.model.losses(_intensities(batch["images"], like), batch["inputs"].to(like.dtype),
                                   batch["states"].to(like.dtype))
        return sum(self.weights[name] * value for name, value in losses.items()), losses

    def training_step(self, batch, batch_index):
        loss, parts = self.total(batch)
        for name, value in parts.items():
            self.log(f"train_{name}", value.detach(), on_epoch=True, batch_size=batch["states"].shape[0])
        self.log("train_loss", loss.detach(), prog_bar=True, on_epoch=True, batch_size=batch["states"].shape[0])
        return loss

    def validation_step(self, batch, batch_index):
        loss, _ = self.total(batch)
        self.log("val_loss", loss, prog_bar=True, batch_size=batch["states"].shape[0])

    def configure_optimizers(self):
        return _optimiser(self)


class CloningTraining(pl.LightningModule):
    """Adam on the cloning loss ``mean_t ||π(stack_t) - u_t||^2``."""

    def __init__(self, policy: ClonedPolicy, *, lr: float = 1e-3, weight_decay: float = 0.0,
                 max_steps: int | None = None):
        super().__init__()
        if not isinstance(policy, ClonedPolicy):
            raise OptionError(f"policy: expected a ClonedPolicy, found {type(policy).__name__}")
        self.policy = policy
        self.lr = check_number(lr, "lr", low=0.0, strict=True)
        self.weight_decay, self.max_steps = weight_decay, max_steps

    def loss(self, batch) -> torch.Tensor:
        if "inputs" not in batch:
            raise OptionError("inputs: cloning needs the teacher's commands (a data module with folded=False)")
        like = self.policy.head.weight
        stacks = _intensities(batch["images"][:, :-1], like)  # frames up to y_t for t = s..s+k-1
        commands = batch["inputs"].to(like.dtype)
        predicted = self.policy.command(stacks.reshape(-1, stacks.shape[-1]))
        return (predicted - commands.reshape(-1, commands.shape[-1])).square().sum(-1).mean()

    def training_step(self, batch, batch_index):
        loss = self.loss(batch)
        self.log("train_loss", loss.detach(), prog_bar=True, on_epoch=True, batch_size=batch["states"].shape[0])
        return loss

    def validation_step(self, batch, batch_index):
        self.log("val_loss", self.loss(batch), prog_bar=True, batch_size=batch["states"].shape[0])

    def configure_optimizers(self):
        return _optimiser(self)


def _optimiser(module: pl.LightningModule):
    """Adam at ``module.lr``; with ``module.max_steps``, AdamW with ``module.weight_decay`` and a cosine decay."""
    if module.max_steps is None:
        return torch.optim.Adam(module.parameters(), lr=module.lr)
    return adamw_cosine([p for p in module.parameters() if p.requires_grad], lr=module.lr,
                        weight_decay=module.weight_decay, max_steps=module.max_steps)


__all__ = ["CloningTraining", "DeepKoopmanTraining"]
