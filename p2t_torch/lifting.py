"""Koopman liftings ``z = φ(x)``: the state, Fourier and Chebyshev features, and their concatenation.

Every lifting is an ``nn.Module`` mapping states ``(..., n)`` to lifted states ``(..., z)``, batched,
differentiable and on any device, with ``output_dim`` known at construction. A lone Fourier or
Chebyshev lifting returns its features only; a concatenation that holds a :class:`StateLifting` puts the
state first, so the unlifting is the slice ``x = G z`` with ``G = [I 0]`` (:attr:`Lifting.unlift_matrix`).

Feature layout (the authors' code's): per order ``k``, Fourier gives ``sin(2π k x_c / P_c)`` of every
selected component ``c`` and then ``cos(...)`` of every component; Chebyshev gives ``T_k(s_c)`` of every
component, ``s_c = 2 (x_c - lo_c) / (hi_c - lo_c) - 1`` clamped to ``[-1, 1]`` (a state outside the
range lifts like the range's edge: the polynomials grow fast outside it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.validation import check_int, check_number


def _check_orders(orders, name: str = "orders", low: int = 1) -> list[int]:
    if isinstance(orders, int | str) or not isinstance(orders, Sequence) or len(orders) == 0:
        raise OptionError(f"{name}: expected a non-empty list of ints >= {low}, found {orders!r}")
    checked = [check_int(order, name, low=low) for order in orders]
    if len(set(checked)) != len(checked):
        raise OptionError(f"{name}: expected distinct orders, found {list(orders)}")
    return checked


def _check_components(components, count: int) -> list[int]:
    if isinstance(components, int | str) or not isinstance(components, Sequence) or len(components) == 0:
        raise OptionError(f"components: expected a non-empty list of state indices, found {components!r}")
    checked = [check_int(component, "components", low=0) for component in components]
    if len(set(checked)) != len(checked):
        raise OptionError(f"components: expected distinct indices, found {list(components)}")
    if count != len(checked):
        raise OptionError(f"components: {len(checked)} selected, but {count} periods/ranges given (one each)")
    return checked


class Lifting(nn.Module):
    """Base of the liftings: ``forward(x (..., n)) -> z (..., output_dim)``.

    Attributes:
        output_dim: ``z``, known at construction.
        state_dim: the state width it requires, or ``None`` when any width that holds its components will do.
        min_state_dim: the narrowest state it can read (``1 + `` its largest component).
        names: one name per output feature.
    """

    # (Set by each subclass; no class-level annotations: TorchScript would try to compile them.)
    __jit_unused_properties__ = ["includes_state"]

    @property
    def includes_state(self) -> bool:
        """Whether the state is the first block of the output (then ``x = z[..., :n]``, and the buffer
        ``G = [I 0] (n, z)`` holds the unlifting ``x = G z``)."""
        return False

    def _register_unlifting(self) -> None:
        """The buffer ``G = [I 0] (n, z)`` of a lifting that holds the state."""
        self.register_buffer("G", torch.eye(self.state_dim, self.output_dim, dtype=torch.float64), persistent=False)

    def unlift_matrix(self) -> torch.Tensor:
        """``G = [I 0] (n, z)`` with ``x = G z``.

        Raises:
            OptionError: for a lifting that does not hold the state (add ``StateLifting(n) + ...``).
        """
        if not self.includes_state:
            raise OptionError("lifting: holds no state block, so there is no unlifting; use StateLifting(n) + ...")
        return self.G

    def unlift(self, z: torch.Tensor) -> torch.Tensor:
        """``x = G z = z[..., :n]``."""
        self.unlift_matrix()  # refuses a lifting without the state
        return z[..., :self.state_dim]

    def check_input(self, x: torch.Tensor, name: str = "x") -> torch.Tensor:
        if not isinstance(x, torch.Tensor) or x.ndim < 1:
            raise ShapeError(f"{name}: expected a tensor of states (..., n), found {type(x).__name__}")
        width = x.shape[-1]
        if (self.state_dim is not None and width != self.state_dim) or width < self.min_state_dim:
            expected = self.state_dim if self.state_dim is not None else f">= {self.min_state_dim}"
            raise ShapeError(f"{name}: expected states of width {expected} for this lifting, found {width}")
        if not x.is_floating_point():
            raise ShapeError(f"{name}: expected a floating-point tensor, found dtype {x.dtype}")
        return x

    def __add__(self, other: Lifting) -> ConcatenatedLifting:
        if not isinstance(other, Lifting):
            return NotImplemented
        return ConcatenatedLifting([self, other])

    def spec(self) -> dict:
        raise NotImplementedError


class StateLifting(Lifting):
    """The identity, ``φ(x) = x``: the state block."""

    def __init__(self, state_dim: int):
        super().__init__()
        self.state_dim = self.output_dim = self.min_state_dim = check_int(state_dim, "state_dim", low=1)
        self.names = [f"x{i}" for i in range(self.state_dim)]
        self._register_unlifting()

    @property
    def includes_state(self) -> bool:
        return True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_scripting():
            self.check_input(x)
        return x

    def spec(self) -> dict:
        return {"kind": "state", "state_dim": self.state_dim}


class FourierLifting(Lifting):
    """``sin(2π k x_c / P_c)`` and ``cos(2π k x_c / P_c)`` for each order ``k`` and selected component ``c``.

    Args:
        orders: the ``k``, ints ``>= 1``.
        periods: ``P_c > 0``, one per selected component (``2π`` for an angle: an unwrapped angle lifts
            like its wrapped value).
        components: the selected state indices.
    """

    def __init__(self, *, orders: Sequence[int], periods: Sequence[float], components: Sequence[int]):
        super().__init__()
        self.orders = _check_orders(orders)
        if isinstance(periods, int | float) or not isinstance(periods, Sequence):
            raise OptionError(f"periods: expected one period per component, found {periods!r}")
        self.periods = [check_number(period, "periods", low=0.0, strict=True) for period in periods]
        self.components = _check_components(components, len(self.periods))
        self.state_dim = None
        self.min_state_dim = max(self.components) + 1
        self.output_dim = 2 * len(self.orders) * len(self.components)
        self.names = [f"{wave}{k}(x{c})" for k in self.orders for wave in ("sin", "cos") for c in self.components]
        self.register_buffer("index", torch.tensor(self.components, dtype=torch.long), persistent=False)
        frequencies = [[2.0 * math.pi * k / period for period in self.periods] for k in self.orders]
        self.register_buffer("frequency", torch.tensor(frequencies, dtype=torch.float64), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_scripting():
            self.check_input(x)
        selected = x.index_select(-1, self.index)  # (..., c)
        phase = selected.unsqueeze(-2) * self.frequency.to(x.dtype)  # (..., k, c)
        features = torch.stack([torch.sin(phase), torch.cos(phase)], dim=-2)  # (..., k, 2, c)
        return features.flatten(-3)

    def spec(self) -> dict:
        return {"kind": "fourier", "orders": self.orders, "periods": self.periods, "components": self.components}


class ChebyshevLifting(Lifting):
    """``T_k(s_c)`` for each order ``k`` and selected component ``c``, ``s_c`` the component scaled from its
    range to ``[-1, 1]`` and clamped there; ``T_0 = 1``, ``T_1 = s``, ``T_{k+1} = 2 s T_k - T_{k-1}``.

    Args:
        orders: the ``k``, ints ``>= 1`` (``T_0`` is a constant: the offset ``d`` already is one).
        ranges: ``(lo, hi)`` with ``lo < hi``, one per selected component.
        components: the selected state indices.
    """

    def __init__(self, *, orders: Sequence[int], ranges: Sequence[tuple[float, float]], components: Sequence[int]):
        super().__init__()
        self.orders = _check_orders(orders)
        if not isinstance(ranges, Sequence) or isinstance(ranges, str):
            raise OptionError(f"ranges: expected one (lo, hi) per component, found {ranges!r}")
        checked = []
        for bounds in ranges:
            if not isinstance(bounds, Sequence) or len(bounds) != 2:
                raise OptionError(f"ranges: expected (lo, hi) pairs, found {bounds!r}")
            low = check_number(bounds[0], "ranges", low=-math.inf)
            high = check_number(bounds[1], "ranges", low=-math.inf)
            if not high > low:
                raise OptionError(f"ranges: expected lo < hi, found {tuple(bounds)!r} (inverted or empty)")
            checked.append((low, high))
        self.ranges = checked
        self.components = _check_components(components, len(self.ranges))
        self.state_dim = None
        self.min_state_dim = max(self.components) + 1
        self.output_dim = len(self.orders) * len(self.components)
        self.highest = max(self.orders)
        self.names = [f"T{k}(x{c})" for k in self.orders for c in self.components]
        self.register_buffer("index", torch.tensor(self.components, dtype=torch.long), persistent=False)
        self.register_buffer("low", torch.tensor([lo for lo, _ in checked], dtype=torch.float64), persistent=False)
        self.register_buffer("width", torch.tensor([hi - lo for lo, hi in checked], dtype=torch.float64),
                             persistent=False)
        self.register_buffer("order_index", torch.tensor(self.orders, dtype=torch.long), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_scripting():
            self.check_input(x)
        selected = x.index_select(-1, self.index)
        scaled = (2.0 * (selected - self.low.to(x.dtype)) / self.width.to(x.dtype) - 1.0).clamp(-1.0, 1.0)
        polynomials = [torch.ones_like(scaled), scaled]
        for _ in range(2, self.highest + 1):
            polynomials.append(2.0 * scaled * polynomials[-1] - polynomials[-2])
        stacked = torch.stack(polynomials, dim=-2)  # (..., K + 1, c)
        return stacked.index_select(-2, self.order_index).flatten(-2)

    def spec(self) -> dict:
        return {"kind": "chebyshev", "orders": self.orders, "ranges": [list(r) for r in self.ranges],
                "components": self.components}


class ConcatenatedLifting(Lifting):
    """Liftings side by side; a :class:`StateLifting` among them goes first (so ``x = z[..., :n]``)."""

    def __init__(self, parts: Sequence[Lifting]):
        super().__init__()
        flat: list[Lifting] = []
        for part in parts:
            if not isinstance(part, Lifting):
                raise OptionError(f"parts: expected liftings, found {type(part).__name__}")
            flat.extend(part.parts if isinstance(part, ConcatenatedLifting) else [part])
        states = [part for part in flat if isinstance(part, StateLifting)]
        if len(states) > 1:
            raise OptionError("parts: at most one StateLifting (the state block) in a concatenation")
        ordered = states + [part for part in flat if not isinstance(part, StateLifting)]
        widths = {part.state_dim for part in ordered if part.state_dim is not None}
        self.state_dim = widths.pop() if widths else None
        self.min_state_dim = max(part.min_state_dim for part in ordered)
        if self.state_dim is not None and self.min_state_dim > self.state_dim:
            raise OptionError(f"parts: a feature lifting reads component {self.min_state_dim - 1}, but the state "
                              f"has {self.state_dim} components")
        self.parts = nn.ModuleList(ordered)
        self.output_dim = sum(part.output_dim for part in ordered)
        self.names = [name for part in ordered for name in part.names]
        self._has_state = bool(states)
        if self._has_state:
            self._register_unlifting()

    @property
    def includes_state(self) -> bool:
        return self._has_state

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_scripting():
            self.check_input(x)
        return torch.cat([part(x) for part in self.parts], dim=-1)

    def spec(self) -> dict:
        return {"kind": "concatenation", "parts": [part.spec() for part in self.parts]}


def lifting_from_spec(spec: dict) -> Lifting:
    """The lifting of a :meth:`Lifting.spec` description."""
    if not isinstance(spec, dict) or "kind" not in spec:
        raise OptionError(f"spec: expected a lifting description with a 'kind', found {spec!r}")
    fields = {key: value for key, value in spec.items() if key != "kind"}
    kind = spec["kind"]
    if kind == "state":
        return StateLifting(**fields)
    if kind == "fourier":
        return FourierLifting(**fields)
    if kind == "chebyshev":
        return ChebyshevLifting(ranges=[tuple(r) for r in fields.pop("ranges")], **fields)
    if kind == "concatenation":
        return ConcatenatedLifting([lifting_from_spec(part) for part in fields["parts"]])
    raise OptionError(f"spec: unknown lifting kind {kind!r}")


# The cart-pole state (x, θ, ẋ, θ̇) and the authors' scaling domain: x in [-1, 1] m, θ in [0, 2π],
# ẋ in [-10, 10] m/s, θ̇ in [-20, 20] rad/s; their Fourier periods are the domain's widths.
CARTPOLE_RANGES = [(-1.0, 1.0), (0.0, 2.0 * math.pi), (-10.0, 10.0), (-20.0, 20.0)]


def authors_lifting(ranges: list[tuple[float, float]] | None = None) -> ConcatenatedLifting:
    """The authors' code's 48 dimensions: the state (4), Fourier orders 1..3 of every component (24) and
    Chebyshev ``T_2..T_6`` of every component (20), on ``ranges`` (default :data:`CARTPOLE_RANGES`; the
    Fourier periods are the ranges' widths)."""
    return _cartpole_lifting(fourier_orders=[1, 2, 3], ranges=ranges)


def paper_lifting(ranges: list[tuple[float, float]] | None = None) -> ConcatenatedLifting:
    """The paper's text: 4th-order Fourier and 6th-order Chebyshev, on ``ranges`` (as :func:`authors_lifting`).

    The text says 76 dimensions, but these features count 4 (state) + 32 (Fourier orders 1..4, sin and
    cos of 4 components) + 20 (Chebyshev ``T_2..T_6`` of 4 components) = 56; this is what is built (no
    padding to reach a number).
    """
    return _cartpole_lifting(fourier_orders=[1, 2, 3, 4], ranges=ranges)


def _cartpole_lifting(*, fourier_orders: list[int], ranges: list[tuple[float, float]] | None) -> ConcatenatedLifting:
    components = [0, 1, 2, 3]
    ranges = CARTPOLE_RANGES if ranges is None else [tuple(r) for r in ranges]
    if len(ranges) != 4:
        raise OptionError(f"ranges: expected one (low, high) per cart-pole component (4), found {len(ranges)}")
    periods = [high - low for low, high in ranges]
    return (StateLifting(4) + FourierLifting(orders=fourier_orders, periods=periods, components=components)
            + ChebyshevLifting(orders=[2, 3, 4, 5, 6], ranges=ranges, components=components))


__all__ = ["CARTPOLE_RANGES", "ChebyshevLifting", "ConcatenatedLifting", "FourierLifting", "Lifting", "StateLifting",
           "authors_lifting", "lifting_from_spec", "paper_lifting"]
