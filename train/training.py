"""Gradient-descent training of any observer (raw pixels or encoded) on demonstrations, as a LightningModule.

The objective is the closed form's, divided by the number of training transitions ``N`` so that a batch
mean estimates it::

    J = (1/N) [ sum_k ||x̂_{k+1} - observer(x̂_k, u_k, y_{k+1})||^2 + ridge ||L||_F^2 + l1 ||L||_1 ]

(``x̂`` the teacher's estimates; ``L`` every pixel gain of the observer, e.g. an encoded observer's inner
``L``), or with ``rollout=True`` the ``k``-step loss of the observer run on its own estimates from the
window's first teacher estimate. The L1 term is not differentiated: after each optimiser step ``L`` is
soft-thresholded (the proximal step, in the optimiser's own metric: ``lr l1 / N`` for SGD, per
coordinate ``lr l1 / (N (sqrt(v̂) + eps))`` for Adam), so gains come out exactly sparse. With
``max_norm`` the observer's internal dynamics are then projected onto the spectral-norm ball (plain or
Lyapunov-weighted, the observer's ``project_``), so every checkpoint satisfies the constraint.

``optimizer="gauss-newton"`` preconditions the linear head's gradient with a rank-``r`` sketch of the
Gauss-Newton matrix, built from five passes over the training data at the start of training
(:mod:`p2t.train.preconditioning`): ``lr = 1`` is the Newton step on what the sketch holds. With L1 (on ``L``,
and by ``l1_dynamics`` on a Koopman observer's ``A, B, C, d``, as its closed form) or the unweighted ball
its step is the proximal Newton step, the scaled proximal subproblem solved in the sketched metric
(:mod:`p2t.train.proximal`): every iterate exactly sparse and feasible, and the fixed point the optimum of
the closed form's own objective. A Lyapunov-weighted ball is projected after that step instead (lands near
the constrained optimum, not at it).
"""

from __future__ import annotations

import time

import pytorch_lightning as pl
import torch
from p2t.train.optimisation import adamw_cosine
from p2t.train.preconditioning import (
    FeedbackCoordinates,
    PreconditionedGradientDescent,
    SketchedPreconditioner,
    exact_preconditioner,
    head_blocks,
    sketched_preconditioner,
)
from p2t.train.proximal import ProximalTerm
from torch import nn

from p2t_torch.errors import OptionError
from p2t_torch.linalg import transposed_product
from p2t_torch.observers import Observer
from p2t_torch.pixels import as_intensities
from p2t_torch.validation import check_choice, check_int, check_nonnegative, check_number

OPTIMIZERS = ("sgd", "adam", "adamw", "lbfgs", "gauss-newton")


class ObserverTraining(pl.LightningModule):
    """Trains ``observer`` by (projected, proximal) gradient descent on windows of demonstrations.

    Args:
        observer: any :class:`~p2t_torch.observers.Observer` (trained in place).
        l1, ridge: the closed form's weights on ``L`` (the plain-sum objective's, not rescaled).
        l1_dynamics, ridge_dynamics: the same on the observer's dynamics blocks (``dynamics_gains()``: the
            Koopman observer's ``A, B, C, d``; no ridge on ``d``), as its closed form takes them.
        max_norm: radius of ``||P^{1/2}(A - B K)P^{-1/2}||_2 <= max_norm`` (``None``: unconstrained);
            gain: the teacher's ``K (m, n)``; weight: ``P (n, n)`` or ``None`` for ``I``.
        rollout: the multi-step loss over each window (else one step per transition, teacher forced).
        optimizer: ``"sgd"`` (with ``momentum``), ``"adam"``, ``"adamw"`` (decoupled ``weight_decay`` and a cosine
            decay of the rate over ``max_steps``: :func:`~p2t.train.optimisation.adamw_cosine`), ``"lbfgs"``
            (smooth objectives only, best with full batches: 20 iterations with a strong-Wolfe line search per step,
            ``lr = 1``), or
            ``"gauss-newton"``: gradient descent on the observer's linear head preconditioned by a sketch of the
            Gauss-Newton matrix (``lr = 1`` the Gauss-Newton step, with heavy-ball ``momentum``; the head's
            parameters only); L1 and the unweighted ball are taken in its metric (the proximal Newton step),
            a weighted ball by projection after it. lr: its learning rate, multiplied by ``lr_decay`` after
            every epoch (1: constant).
        rank: the sketch's rank ``r`` (``"gauss-newton"`` only); damping: ``μ`` added to its eigenvalues.
        inner_tol, inner_max_iter: the proximal subproblem's inner ADMM (``"gauss-newton"`` with L1 or the ball):
            its relative residual tolerance and step cap per outer step.
        num_samples: ``N``; ``None``: the data module's number of training transitions.
    """

    def __init__(self, observer: Observer, *, l1: float = 0.0, ridge: float = 0.0, l1_dynamics: float = 0.0,
                 ridge_dynamics: float = 0.0, max_norm: float | None = None,
                 gain: torch.Tensor | list[list[float]] | str | None = None,
                 weight: torch.Tensor | list[list[float]] | None = None, rollout: bool = False,
                 optimizer: str = "adam", lr: float = 1e-3, momentum: float = 0.0, lr_decay: float = 1.0,
                 num_samples: int | None = None, rank: int = 512, damping: float = 0.0, weight_decay: float = 0.0,
                 max_steps: int | None = None, inner_tol: float = 1e-6, inner_max_iter: int = 500):
        super().__init__()
        if not isinstance(observer, Observer):
            raise OptionError(f"observer: expected an Observer (LinearObserver, ...), found {type(observer).__name__}")
        self.observer = observer
        self.l1 = check_nonnegative(l1, "l1")
        self.ridge = check_nonnegative(ridge, "ridge")
        self.gains = observer.pixel_gains()
        if (self.l1 > 0 or self.ridge > 0) and not self.gains:
            raise OptionError(f"l1: {type(observer).__name__} has no pixel gain L to penalise")
        self.l1_dynamics = check_nonnegative(l1_dynamics, "l1_dynamics")
        self.ridge_dynamics = check_nonnegative(ridge_dynamics, "ridge_dynamics")
        dynamics = observer.dynamics_gains()
        if (self.l1_dynamics > 0 or self.ridge_dynamics > 0) and not dynamics:
            raise OptionError(f"l1_dynamics: {type(observer).__name__} declares no dynamics blocks to penalise "
                              "(dynamics_gains())")
        # (block, l1, ridge) of every penalised block: the closed form's weights (the offset takes no ridge).
        offset = getattr(observer, "d", None)
        self.penalties = [(gain, self.l1, self.ridge) for gain in self.gains] + [
            (block, self.l1_dynamics, 0.0 if block is offset else self.ridge_dynamics) for block in dynamics]
        self.penalties = [entry for entry in self.penalties if entry[1] > 0 or entry[2] > 0]
        self.max_norm = None if max_norm is None else check_number(max_norm, "max_norm", low=0.0, strict=True)
        self.projected = None
        if isinstance(gain, str) and gain != "teacher":
            raise OptionError(f"gain: expected a matrix K, 'teacher' or None, found {gain!r}")
        gain = torch.as_tensor(gain, dtype=torch.float64) if isinstance(gain, list) else gain
        weight = torch.as_tensor(weight, dtype=torch.float64) if isinstance(weight, list) else weight
        self.constraint = (gain, weight)
        if self.max_norm is not None:
            self.projected = observer.projection()
            if self.projected is None:
                raise OptionError(f"max_norm: {type(observer).__name__} has no projection onto the spectral-norm ball")
            if not isinstance(gain, str):
                self.projected.project_(self.max_norm, gain, weight)  # refuses a bad gain/weight now, starts feasible
        if not isinstance(rollout, bool):
            raise OptionError(f"rollout: expected True or False, found {rollout!r}")
        self.rollout = rollout
        self.optimizer_name = check_choice(optimizer, OPTIMIZERS, "optimizer")
        if self.optimizer_name == "lbfgs" and (self.l1 > 0 or self.l1_dynamics > 0 or self.max_norm is not None):
            raise OptionError("optimizer: 'lbfgs' is for smooth objectives (l1 = 0, no max_norm); its line search "
                              "cannot take a proximal step or a projection: use 'sgd' or 'adam'")
        self.rank = check_int(rank, "rank", low=1)
        self.damping = check_nonnegative(damping, "damping")
        self.inner_tol = check_number(inner_tol, "inner_tol", low=0.0, strict=True)
        self.inner_max_iter = check_int(inner_max_iter, "inner_max_iter", low=1)
        self.sketch_seconds: float | None = None  # the Gauss-Newton sketch's share of the wall-clock
        self.live: torch.Tensor | None = None  # the head's columns the Gauss-Newton step holds (None: all)
        if self.optimizer_name == "gauss-newton":
            head = head_blocks(observer)
            others = [name for name, parameter in observer.named_parameters()
                      if parameter.requires_grad and not any(parameter is block for block in head)]
            if others:
                raise OptionError(f"optimizer: 'gauss-newton' trains the observer's linear head only; "
                                  f"{len(others)} other trainable parameters ({others[0]}, ...) need 'sgd' or "
                                  "'adam', or freeze them (requires_grad_(False))")
        self.lr = check_number(lr, "lr", low=0.0, strict=True)
        self.momentum = check_number(momentum, "momentum", low=0.0)
        self.lr_decay = check_number(lr_decay, "lr_decay", low=0.0, strict=True)
        self.weight_decay = check_nonnegative(weight_decay, "weight_decay")
        self.max_steps = None if max_steps is None else check_int(max_steps, "max_steps", low=1)
        if self.optimizer_name == "adamw" and self.max_steps is None:
            raise OptionError("max_steps: 'adamw' decays its rate over a budget of optimizer steps; give max_steps")
        if self.lr_decay > 1.0:
            raise OptionError(f"lr_decay: expected a factor in (0, 1], found {lr_decay!r}")
        self.num_samples = None if num_samples is None else check_int(num_samples, "num_samples", low=1)

    def setup(self, stage: str) -> None:
        """Resolve ``gain="teacher"`` from the demonstrations' camera and plant, and check the data's frame size."""
        datamodule = getattr(self.trainer, "datamodule", None)
        if datamodule is None or not hasattr(datamodule, "demonstrations"):
            if isinstance(self.constraint[0], str):
                raise OptionError("gain: 'teacher' needs a DemonstrationsDataModule (its camera and plant)")
            return
        demos = datamodule.demonstrations()
        pixels = int(demos.images.shape[2] * demos.images.shape[3])
        frames = self.observer.frames
        if self.observer.obs_dim != frames * pixels:
            stack = f" x {frames} frames" if frames > 1 else ""
            raise OptionError(f"observer: obs_dim={self.observer.obs_dim}, but the demonstrations' frames are "
                              f"{demos.images.shape[2]}x{demos.images.shape[3]} = {pixels} pixels{stack}")
        if getattr(datamodule, "frames", frames) != frames:
            raise OptionError(f"frames: the data module serves {datamodule.frames}-frame stacks, the observer "
                              f"reads {frames}")
        if isinstance(self.constraint[0], str):
            self.constraint = (self.teacher_gain(demos), self.constraint[1])
            if self.projected is not None:
                self.projected.project_(self.max_norm, *self.constraint)

    def teacher_gain(self, demonstrations) -> torch.Tensor:
        """``K (m, n)`` of the teacher that recorded ``demonstrations``, for ``gain="teacher"``: a task's subclass
        knows it (``p2t.experiments.gradient.CartPoleTraining``); this class knows no task and refuses."""
        raise OptionError(f"gain: 'teacher' needs a task that knows its teacher; {type(self).__name__} knows none: "
                          "pass the gain K, or train with a task's subclass")

    # -- loss -----------------------------------------------------------------------------------

    def squared_errors(self, batch: dict[str, torch.Tensor], *,
                       rollout: bool | None = None) -> tuple[torch.Tensor, int]:
        """Sum of squared estimate errors over the batch, and the number of transitions it covers."""
        rollout = self.rollout if rollout is None else rollout
        states, images = batch["states"], batch["images"]
        inputs = batch.get("inputs")
        like = self.observer.parameter_like()
        states = states.to(like.dtype)
        inputs = None if inputs is None else inputs.to(like.dtype)
        size, steps = states.shape[0], states.shape[1] - 1
        if rollout:
            estimate, total = states[:, 0], states.new_zeros(())
            for k in range(steps):
                estimate = self.observer(estimate, None if inputs is None else inputs[:, k], images[:, k + 1])
                total = total + (estimate - states[:, k + 1]).square().sum()
            return total, size * steps
        n = states.shape[2]
        now = states[:, :-1].reshape(-1, n)
        controls = None if inputs is None else inputs.reshape(size * steps, -1)
        predicted = self.observer(now, controls, images[:, 1:].reshape(size * steps, -1))
        return (predicted - states[:, 1:].reshape(-1, n)).square().sum(), size * steps

    def ridge_term(self) -> torch.Tensor:
        """``Σ_b ridge_b ||θ_b||_F^2`` over the penalised blocks (differentiable)."""
        return sum((ridge * block.square().sum() for block, _, ridge in self.penalties if ridge > 0),
                   self.observer.parameter_like().new_zeros(()))

    def l1_term(self) -> float:
        """``Σ_b l1_b ||θ_b||_1`` (not differentiated: the proximal steps take it)."""
        return float(sum(l1 * float(block.detach().abs().sum()) for block, l1, _ in self.penalties if l1 > 0))

    def training_step(self, batch, batch_index):
        total, count = self.squared_errors(batch)
        loss = total / count + self.ridge_term() / self.samples
        # The closed form's objective, estimated from this batch: N * mean + penalties.
        penalties = self.ridge_term().detach() + self.l1_term()
        objective = self.samples * total.detach() / count + penalties
        self.log("train_loss", loss.detach(), prog_bar=True, on_epoch=True, batch_size=count)
        self.log("train_objective", objective, on_step=False, on_epoch=True, batch_size=count)
        return loss

    def validation_step(self, batch, batch_index):
        total, count = self.squared_errors(batch, rollout=False)
        self.log("val_loss", total / count, prog_bar=True, batch_size=count)
        if self.rollout:
            total, count = self.squared_errors(batch, rollout=True)
            self.log("val_rollout_loss", total / count, batch_size=count)

    @property
    def samples(self) -> int:
        if self.num_samples is None:
            datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
            if datamodule is None or not hasattr(datamodule, "num_train_samples"):
                raise OptionError("num_samples: give N, or train with a DemonstrationsDataModule that knows it")
            self.num_samples = int(datamodule.num_train_samples)
        return self.num_samples

    # -- optimisation -----------------------------------------------------------------------------

    def configure_optimizers(self):
        if self.optimizer_name == "sgd":
            optimizer = torch.optim.SGD(self.parameters(), lr=self.lr, momentum=self.momentum)
        elif self.optimizer_name == "lbfgs":  # full-batch quasi-Newton: lr 1 with a strong-Wolfe line search
            optimizer = torch.optim.LBFGS(self.parameters(), lr=self.lr, max_iter=20, history_size=50,
                                          line_search_fn="strong_wolfe", tolerance_grad=1e-12,
                                          tolerance_change=1e-15)
        elif self.optimizer_name == "adamw":
            return adamw_cosine(self.parameters(), lr=self.lr, weight_decay=self.weight_decay, max_steps=self.max_steps)
        elif self.optimizer_name == "gauss-newton":
            optimizer = PreconditionedGradientDescent(
                head_blocks(self.observer), lr=self.lr, momentum=self.momentum, proximal=self.proximal_term(),
                feedback=self.feedback_coordinates(), inner_tol=self.inner_tol, inner_max_iter=self.inner_max_iter)
        else:
            optimizer = torch.optim.Adam(self.parameters(), lr=self.lr)
        if self.lr_decay == 1.0:
            return optimizer
        schedule = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=self.lr_decay)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": schedule, "interval": "epoch"}}

    def on_train_epoch_start(self) -> None:
        if self.optimizer_name != "gauss-newton":
            return
        optimizer = self.optimizers(use_pl_optimizer=False)
        if optimizer.preconditioner is None:  # once per run (and after a resume): the head's regressors are fixed
            started = time.perf_counter()
            self.live = self.live_columns()
            optimizer.restrict(self.live)
            optimizer.preconditioner = self.gauss_newton_sketch()
            self.sketch_seconds = time.perf_counter() - started

    @torch.no_grad()
    def live_columns(self) -> torch.Tensor | None:
        """The head's columns whose regressor is non-zero on some training sample (one pass; ``None``: all of them).

        The loss does not depend on the others (a pixel that stays black), so the Gauss-Newton step leaves them
        out of its sketch and its prox; where they are penalised their optimum is 0, and they are set to it. The
        ball's blocks are always kept."""
        like = self.observer.parameter_like()
        columns = self.head_columns()
        magnitude = torch.zeros(columns[-1][1].stop, dtype=like.dtype, device=like.device)
        for regressors in self._training_regressors():
            magnitude += regressors.abs().sum(0)
        magnitude = self.trainer.strategy.reduce(magnitude, reduce_op="sum")
        live = magnitude > 0
        ball = self.exact_ball()
        for index in () if ball is None else [i for i in ball if i is not None]:
            live[columns[index][1]] = True
        if bool(live.all()):
            return None
        penalised = (self.column_weights("l1") > 0) | (self.column_weights("ridge") > 0)
        dead = ~live & penalised
        for block, where in columns:
            view = block.view(block.shape[0], -1)
            view[:, dead[where]] = 0.0
        return live.nonzero().squeeze(1)

    def _training_regressors(self):
        """The head's regressors ``(b, m)`` of each training batch (one-step transitions, as the loss counts them),
        in the ball's feedback coordinates when the step runs in them."""
        like = self.observer.parameter_like()
        feedback = self.feedback_coordinates()
        for batch in self.trainer.train_dataloader:
            states = batch["states"].to(like.device, like.dtype)
            inputs = batch.get("inputs")
            size, steps, n = states.shape[0], states.shape[1] - 1, states.shape[2]
            now = states[:, :-1].reshape(-1, n)
            controls = (now.new_zeros(now.shape[0], 0) if inputs is None
                        else inputs.to(like.device, like.dtype).reshape(size * steps, -1))
            images = as_intensities(batch["images"][:, 1:].reshape(size * steps, -1).to(like.device), like.dtype)
            regressors = self.observer.regressors(now, controls, images)
            yield regressors if feedback is None else feedback.regressors(regressors)

    def head_columns(self) -> list[tuple[nn.Parameter, slice]]:
        """Each block of the linear head and its columns in ``θ = [θ_1 ... θ_j]``."""
        columns, start = [], 0
        for block in head_blocks(self.observer):
            width = 1 if block.ndim == 1 else block.shape[1]
            columns.append((block, slice(start, start + width)))
            start += width
        return columns

    def column_weights(self, kind: str) -> torch.Tensor:
        """The ``l1`` or ``ridge`` weight of every column of the head, ``(m,)`` (the plain-sum objective's)."""
        columns = self.head_columns()
        like = self.observer.parameter_like()
        weights = torch.zeros(columns[-1][1].stop, dtype=like.dtype, device=like.device)
        for block, l1, ridge in self.penalties:
            for head_block, where in columns:
                if head_block is block:
                    weights[where] = l1 if kind == "l1" else ridge
        return weights

    def exact_ball(self) -> tuple[int, int | None] | None:
        """The head blocks of the ball when the Gauss-Newton prox can take it exactly (``P = I``), else ``None``."""
        if self.max_norm is None or self.constraint[1] is not None:
            return None
        return self.observer.constrained_head()

    def proximal_term(self) -> ProximalTerm | None:
        """``h`` of the Gauss-Newton step (loss units: the weights over ``N``): L1 per column, and the ball where
        it is exact; ``None`` for a smooth objective."""
        l1 = self.column_weights("l1") / self.samples
        ball = self.exact_ball()
        if not bool((l1 > 0).any()) and ball is None:
            return None
        where = None if ball is None else self.head_columns()[ball[0]][1]
        return ProximalTerm(l1=l1, ball=where, radius=self.max_norm or 1.0)

    def feedback_coordinates(self) -> FeedbackCoordinates | None:
        """The coordinates where the ball's block is ``A - B K`` (an exact ball with feedback and a gain)."""
        ball = self.exact_ball()
        gain = self.constraint[0]
        if ball is None or ball[1] is None or gain is None:
            return None
        columns = self.head_columns()
        return FeedbackCoordinates(columns[ball[0]][1], columns[ball[1]][1], gain.to(self.observer.parameter_like()))

    @torch.no_grad()
    def gauss_newton_product(self, vectors: torch.Tensor) -> torch.Tensor:
        """``H V`` for ``V (m', s)``, ``H = (1/b) Σ w wᵀ + D/N`` on the live columns (:meth:`live_columns`), by one
        pass over the training loader.

        ``w`` the head's regressors of every one-step transition the loader serves (each window's, once per
        occurrence, as the loss counts them; in the ball's feedback coordinates when the step runs in them),
        ``D`` the diagonal of each column's ridge weight; summed over the processes under DDP, so every rank
        gets the same product.
        """
        live = self.live
        product = torch.zeros_like(vectors)
        count = torch.zeros((), dtype=vectors.dtype, device=vectors.device)
        for regressors in self._training_regressors():
            regressors = (regressors if live is None else regressors[:, live]).to(vectors)
            product += transposed_product(regressors, regressors @ vectors)
            count += regressors.shape[0]
        product = self.trainer.strategy.reduce(product, reduce_op="sum")
        product = product / self.trainer.strategy.reduce(count, reduce_op="sum")
        ridge = self.column_weights("ridge").to(vectors)
        ridge = ridge if live is None else ridge[live]
        if bool((ridge > 0).any()):
            product = product + (ridge / self.samples)[:, None] * vectors
        return product

    @torch.no_grad()
    def gauss_newton_matrix(self) -> torch.Tensor:
        """``H (m', m')`` itself on the live columns (what :meth:`gauss_newton_product` applies), by one pass over
        the training loader: ``(1/b) Σ w wᵀ + D/N``, summed over the processes under DDP."""
        live, like = self.live, self.observer.parameter_like()
        size = self.head_columns()[-1][1].stop if live is None else len(live)
        matrix = torch.zeros(size, size, dtype=torch.float64, device=like.device)
        count = torch.zeros((), dtype=torch.float64, device=like.device)
        for regressors in self._training_regressors():
            regressors = (regressors if live is None else regressors[:, live]).to(matrix)
            matrix += regressors.mT @ regressors
            count += regressors.shape[0]
        matrix = self.trainer.strategy.reduce(matrix, reduce_op="sum")
        matrix = matrix / self.trainer.strategy.reduce(count, reduce_op="sum")
        ridge = self.column_weights("ridge").to(matrix)
        ridge = ridge if live is None else ridge[live]
        return matrix + torch.diag(ridge / self.samples)

    def gauss_newton_sketch(self) -> SketchedPreconditioner:
        """The rank-``r`` preconditioner of ``H`` (:meth:`gauss_newton_product`): five passes over the data
        (:func:`~p2t.train.preconditioning.sketched_preconditioner`); at a rank of every live column, ``H`` itself
        from one pass (:meth:`gauss_newton_matrix`, :func:`~p2t.train.preconditioning.exact_preconditioner`)."""
        live = self.live
        columns = self.head_columns()[-1][1].stop if live is None else len(live)
        if self.rank >= columns:
            return exact_preconditioner(self.gauss_newton_matrix(), damping=self.damping)
        return sketched_preconditioner(self.gauss_newton_product, columns, self.rank, damping=self.damping,
                                       device=self.observer.parameter_like().device)

    def optimizer_step(self, epoch, batch_idx, optimizer, optimizer_closure=None):
        super().optimizer_step(epoch, batch_idx, optimizer, optimizer_closure)
        self.proximal_and_projection(optimizer)

    @torch.no_grad()
    def proximal_and_projection(self, optimizer) -> None:
        """Soft-threshold every penalised block by the step's L1 weight (in the optimiser's metric), then project.
        The Gauss-Newton step has taken both already (its prox), except a Lyapunov-weighted ball: projected here."""
        if self.optimizer_name != "gauss-newton":
            for block, l1, _ in self.penalties:
                if l1 > 0:
                    threshold = l1 / self.samples * self._step_size(optimizer, block)
                    block.copy_(block.sign() * (block.abs() - threshold).clamp(min=0.0))
        if self.projected is not None and (self.optimizer_name != "gauss-newton" or self.exact_ball() is None):
            self.projected.project_(self.max_norm, *self.constraint)

    @staticmethod
    def _step_size(optimizer, parameter: nn.Parameter) -> float | torch.Tensor:
        """The step the optimiser just took per unit gradient: ``lr`` (SGD), ``lr / (sqrt(v̂) + eps)`` (Adam)."""
        group = next(group for group in optimizer.param_groups if any(p is parameter for p in group["params"]))
        if isinstance(optimizer, torch.optim.Adam):
            state = optimizer.state.get(parameter, {})
            if "exp_avg_sq" not in state:
                return group["lr"]
            step = float(state["step"])
            corrected = state["exp_avg_sq"] / (1.0 - group["betas"][1] ** step)
            return group["lr"] / (corrected.sqrt() + group["eps"])
        return group["lr"]


def full_objective(module: ObserverTraining, states: torch.Tensor, inputs: torch.Tensor | None,
                   images: torch.Tensor) -> float:
    """The closed form's objective of ``module.observer`` on whole trajectories (one-step, plain sum)."""
    with torch.no_grad():
        batch = {"states": states, "images": images, **({} if inputs is None else {"inputs": inputs})}
        total, _ = module.squared_errors(batch, rollout=False)
        return float(total) + float(module.ridge_term()) + module.l1_term()


__all__ = ["OPTIMIZERS", "ObserverTraining", "full_objective"]
