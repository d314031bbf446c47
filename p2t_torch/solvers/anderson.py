"""Type-II Anderson acceleration of a fixed-point iteration ``v ↦ T(v)`` (Walker & Ni 2011; for ADMM and
Douglas-Rachford, Zhang, O'Donoghue & Boyd 2020, as in SCS 3).

With the residuals ``g_k = T(v_k) - v_k`` and the last ``m`` differences ``ΔV = [v_{i+1} - v_i]``,
``ΔG = [g_{i+1} - g_i]``, the next point is ``T(v_k) - (ΔV + ΔG) γ`` for ``γ = argmin ||g_k - ΔG γ||``
(a regularised ``m x m`` solve). Two safeguards: the memory restarts when a residual grows past ``SAFEGUARD``
times the smallest since the last restart; and, as in SCS, an extrapolated point whose residual comes out above
``REJECT`` times that of the point it came from is dropped, and the iteration goes on from that point's plain
image ``T(v_k)`` (without it, restarts alone let ADMM cycle at a residual of 2e-3 for 200,000 steps on a small
blocks problem that plain steps solve in 90).
"""

from __future__ import annotations

import torch

# Measured over seven fits (benchmarks/admm_step_profile.py, four on rendered pixels, a blocks problem): SAFEGUARD
# 10 or 2 let one of them wander (1,410 and 3,120 steps vs 1,550); REJECT 3 took up to 2.4x the steps of 10.
SAFEGUARD = 1.5
REJECT = 10.0
REGULARISATION = 1e-10  # relative to the largest diagonal entry of ΔG^T ΔG


class AndersonAcceleration:
    """Memory ``m`` of flattened iterates; :meth:`step` maps ``(v_k, T(v_k))`` to ``v_{k+1}``. The differences
    ``ΔV, ΔG`` live in two ``(d, m)`` buffers written in turn (no stacking per step)."""

    def __init__(self, memory: int):
        self.memory = memory
        self.point_steps = self.residual_steps = None  # (d, m) buffers, the first `filled` columns in use
        self.rejections = 0  # extrapolated points dropped, over the whole run
        self.reset()

    def reset(self) -> None:
        self.last_point = self.last_residual = None
        self.filled, self.next_column = 0, 0
        self.smallest = float("inf")
        self._fallback = None  # (T(v_k), ||g_k||) while v_{k+1} is an extrapolated point

    def step(self, point: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
        """``v_{k+1}`` from ``v_k = point`` and ``T(v_k) = image`` (1-d tensors of one size)."""
        residual = image - point
        norm = float(residual.norm())
        if self._fallback is not None and norm > REJECT * self._fallback[1]:
            plain = self._fallback[0]
            self.rejections += 1
            self.reset()
            return plain
        if norm > SAFEGUARD * self.smallest:
            self.reset()
        self.smallest = min(self.smallest, norm)
        if self.last_point is not None:
            if self.point_steps is None or self.point_steps.shape[0] != point.numel():
                self.point_steps = point.new_empty(point.numel(), self.memory)
                self.residual_steps = point.new_empty(point.numel(), self.memory)
            torch.sub(point, self.last_point, out=self.point_steps[:, self.next_column])
            torch.sub(residual, self.last_residual, out=self.residual_steps[:, self.next_column])
            self.next_column = (self.next_column + 1) % self.memory
            self.filled = min(self.filled + 1, self.memory)
        self.last_point, self.last_residual = point, residual
        if not self.filled:
            self._fallback = None
            return image
        point_steps, residual_steps = self.point_steps[:, :self.filled], self.residual_steps[:, :self.filled]
        system = residual_steps.mT @ residual_steps
        system.diagonal().add_(REGULARISATION * float(system.diagonal().max().clamp(min=1e-300)))
        weights = torch.linalg.solve(system, residual_steps.mT @ residual)
        self._fallback = (image, norm)
        return image - point_steps @ weights - residual_steps @ weights


__all__ = ["AndersonAcceleration"]
