"""The deep rows' optimiser: AdamW with decoupled weight decay and a cosine learning-rate decay over a budget
counted in optimizer steps (Loshchilov & Hutter 2017, 2019), with a short linear warm-up."""

from __future__ import annotations

import math

import torch

from p2t_torch.validation import check_int, check_nonnegative, check_number


def adamw_cosine(parameters, *, lr: float, weight_decay: float, max_steps: int, warmup: int = 0) -> dict:
    """What ``configure_optimizers`` returns: AdamW at ``lr`` and ``weight_decay``, the rate
    ``lr · min(1, s / warmup) · (1 + cos(π s / max_steps)) / 2`` at step ``s``, stepped every optimizer step."""
    lr = check_number(lr, "lr", low=0.0, strict=True)
    weight_decay = check_nonnegative(weight_decay, "weight_decay")
    max_steps = check_int(max_steps, "max_steps", low=1)
    warmup = check_int(warmup, "warmup", low=0)
    optimizer = torch.optim.AdamW(parameters, lr=lr, weight_decay=weight_decay)

    def factor(step: int) -> float:
        ramp = min(1.0, (step + 1) / warmup) if warmup else 1.0
        return ramp * 0.5 * (1.0 + math.cos(math.pi * min(step, max_steps) / max_steps))

    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "step"}}


__all__ = ["adamw_cosine"]
