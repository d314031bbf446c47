"""An encoder trained *through* the closed-form fit of its observer head (variable projection).

For an :class:`~p2t.models.EncodedObserver` whose inner observer is fitted by one ridge regression (the linear
observer, the sensor-filter's read-out, ...), the head is not a parameter: on every batch of one-step windows
its regression on the encoder's features ``f = E(y)`` is solved exactly,

    θ*(f) = argmin_θ ||Z θ - T||² + ridge ||θ_f||²,      loss = ||Z θ*(f) - T||² / N,

and the gradient flows through the solve into the encoder (Golub & Pereyra's variable projection; the head's
normal equations are differentiated by autograd through the Cholesky solve). So the encoder is trained on the
objective the closed form minimises, and after training the head is refitted on every demonstration
(:meth:`EncodedObserver.fit <p2t.models.EncodedObserver.fit>`). The batch must hold many more samples than
the encoder has features (a solve on fewer samples than unknowns interpolates the batch).
"""

from __future__ import annotations

import pytorch_lightning as pl
import torch
from p2t.models import EncodedObserver
from p2t.train.optimisation import adamw_cosine

from p2t_torch.errors import OptionError
from p2t_torch.regression import partial_ridge_lstsq
from p2t_torch.validation import check_int, check_nonnegative, check_number


class ClosedFormHeadTraining(pl.LightningModule):
    """AdamW (cosine decay over ``max_steps``) on the encoder of ``observer``, its head solved on each batch.

    Args:
        observer: an :class:`~p2t.models.EncodedObserver` whose inner observer implements ``regression``.
        ridge: the head's ridge on the feature coefficients (``> 0``: the per-batch solve stays definite).
        lr, weight_decay, max_steps, warmup: :func:`~p2t.train.optimisation.adamw_cosine`.
        head_options: further options of the inner observer's regression (``measurements`` come from the batch).
    """

    def __init__(self, observer: EncodedObserver, *, ridge: float = 1e-3, lr: float = 1e-3, weight_decay: float = 0.0,
                 max_steps: int = 1000, warmup: int = 0, head_options: dict | None = None):
        super().__init__()
        if not isinstance(observer, EncodedObserver):
            raise OptionError(f"observer: expected an EncodedObserver, found {type(observer).__name__}")
        self.observer = observer
        self.ridge = check_number(ridge, "ridge", low=0.0, strict=True)
        self.lr = check_number(lr, "lr", low=0.0, strict=True)
        self.weight_decay = check_nonnegative(weight_decay, "weight_decay")
        self.max_steps = check_int(max_steps, "max_steps", low=1)
        self.warmup = check_int(warmup, "warmup", low=0)
        self.head_options = dict(head_options or {})

    def head_residuals(self, batch: dict) -> torch.Tensor:
        """Mean squared residual of the head solved on this batch, per target component, ``(t,)``."""
        images, states = batch["images"], batch["states"]
        windows, steps = images.shape[:2]
        encoder = self.observer.encoder
        later = encoder(images[:, 1:].reshape(windows * (steps - 1), -1)).reshape(windows, steps - 1, -1)
        # the regression reads y_2..y_T only: the first frame of each window is not encoded
        features = torch.cat([later.new_zeros(windows, 1, later.shape[-1]), later], dim=1).to(torch.float64)
        options = dict(self.head_options)
        if "measurements" in batch:
            options["measurements"] = batch["measurements"].to(torch.float64)
        inputs = batch.get("inputs")
        regression = self.observer.observer.regression(states.to(torch.float64),
                                                       None if inputs is None else inputs.to(torch.float64),
                                                       features, ridge=self.ridge, **options)
        problem = regression.problem
        if problem.num_samples <= encoder.output_dim:
            raise OptionError(f"batch_size: {problem.num_samples} samples per batch for {encoder.output_dim} "
                              "features interpolate the batch; use larger batches")
        fit = partial_ridge_lstsq(problem.free_regressors(), problem.pixels.values, problem.targets, ridge=self.ridge)
        return fit.residual.square().mean(0)

    def training_step(self, batch, batch_index):
        residuals = self.head_residuals(batch)
        loss = residuals.sum()
        self.log("train_loss", loss.detach(), prog_bar=True, batch_size=batch["states"].shape[0])
        return loss

    def configure_optimizers(self):
        return adamw_cosine(self.observer.encoder.parameters(), lr=self.lr, weight_decay=self.weight_decay,
                            max_steps=self.max_steps, warmup=self.warmup)


__all__ = ["ClosedFormHeadTraining"]
