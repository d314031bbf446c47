"""Koopman liftings against hand computation: Chebyshev by cos(k arccos s), Fourier of wrapped angles,
selection, the presets' dimensions and names, G φ(x) = x, gradients, TorchScript, and bad input."""

import math

import pytest
import torch

from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.lifting import (
    ChebyshevLifting,
    FourierLifting,
    StateLifting,
    authors_lifting,
    lifting_from_spec,
    paper_lifting,
)

f64 = dict(dtype=torch.float64)


def test_chebyshev_recurrence_equals_cos_k_arccos():
    lifting = ChebyshevLifting(orders=[1, 2, 5, 6], ranges=[(-2.0, 2.0)], components=[0])
    x = torch.linspace(-2.0, 2.0, 41, **f64).unsqueeze(1)
    s = x[:, 0] / 2.0
    expected = torch.stack([torch.cos(k * torch.arccos(s)) for k in (1, 2, 5, 6)], dim=1)
    torch.testing.assert_close(lifting(x), expected, rtol=0, atol=1e-12)
    # Outside the range the state is clamped to the edge: T_k(1) = 1.
    torch.testing.assert_close(lifting(torch.tensor([[7.0]], **f64)), torch.ones(1, 4, **f64))


def test_fourier_of_an_angle_and_of_the_angle_plus_two_pi():
    lifting = FourierLifting(orders=[1, 3], periods=[2 * math.pi, 4.0], components=[1, 0])
    x = torch.tensor([[0.3, 1.1], [-0.7, 2.5]], **f64)
    wrapped = x.clone()
    wrapped[:, 1] += 2 * math.pi
    torch.testing.assert_close(lifting(wrapped), lifting(x), rtol=0, atol=1e-12)
    theta, position = x[0, 1], x[0, 0]
    by_hand = [math.sin(theta), math.sin(2 * math.pi * position / 4), math.cos(theta),
               math.cos(2 * math.pi * position / 4), math.sin(3 * theta), math.sin(6 * math.pi * position / 4),
               math.cos(3 * theta), math.cos(6 * math.pi * position / 4)]
    torch.testing.assert_close(lifting(x)[0], torch.tensor(by_hand, **f64), rtol=0, atol=1e-12)
    assert lifting.names[:4] == ["sin1(x1)", "sin1(x0)", "cos1(x1)", "cos1(x0)"]


def test_presets_dimensions_names_and_unlifting():
    authors, paper = authors_lifting(), paper_lifting()
    assert authors.output_dim == 48 and paper.output_dim == 56  # 4 + 24 + 20 and 4 + 32 + 20
    assert authors.names[:4] == ["x0", "x1", "x2", "x3"] and authors.names[-1] == "T6(x3)"
    x = torch.randn(5, 3, 4, generator=torch.Generator().manual_seed(0), **f64)
    z = authors(x)
    assert z.shape == (5, 3, 48)
    torch.testing.assert_close(z @ authors.G.mT, x, rtol=0, atol=0)  # G φ(x) = x exactly
    assert torch.equal(authors.unlift_matrix(), authors.G) and authors.G.shape == (4, 48)
    torch.testing.assert_close(authors.unlift(z), x, rtol=0, atol=0)
    again = lifting_from_spec(authors.spec())
    torch.testing.assert_close(again(x), z, rtol=0, atol=0)


def test_the_state_goes_first_and_a_lone_feature_lifting_has_no_unlifting():
    features = FourierLifting(orders=[1], periods=[2 * math.pi], components=[1])
    lifted = features + StateLifting(2)
    assert lifted.includes_state and lifted.names[:2] == ["x0", "x1"] and lifted.output_dim == 4
    with pytest.raises(OptionError, match="lifting: holds no state block"):
        features.unlift_matrix()


def test_liftings_are_differentiable_and_script():
    lifting = authors_lifting()
    x = (0.2 * torch.randn(3, 4, generator=torch.Generator().manual_seed(1), **f64)).requires_grad_()
    assert torch.autograd.gradcheck(lifting, (x,))
    scripted = torch.jit.script(lifting)
    torch.testing.assert_close(scripted(x.detach()), lifting(x.detach()), rtol=0, atol=0)


@pytest.mark.parametrize("build,message", [
    (lambda: FourierLifting(orders=[0], periods=[1.0], components=[0]), r"orders: expected an int >= 1, found 0"),
    (lambda: FourierLifting(orders=[1.5], periods=[1.0], components=[0]), r"orders: expected an int >= 1, found 1.5"),
    (lambda: FourierLifting(orders=[1], periods=[1.0], components=[]), r"components: expected a non-empty list"),
    (lambda: FourierLifting(orders=[1], periods=[1.0, 2.0], components=[0]), r"components: 1 selected, but 2"),
    (lambda: FourierLifting(orders=[1], periods=[-1.0], components=[0]), r"periods: expected a finite number > 0"),
    (lambda: ChebyshevLifting(orders=[2], ranges=[(1.0, -1.0)], components=[0]), r"ranges: expected lo < hi"),
    (lambda: ChebyshevLifting(orders=[2], ranges=[(1.0, 1.0)], components=[0]), r"inverted or empty"),
    (lambda: ChebyshevLifting(orders=[], ranges=[(0.0, 1.0)], components=[0]), r"orders: expected a non-empty"),
    (lambda: StateLifting(2) + FourierLifting(orders=[1], periods=[1.0], components=[3]),
     r"parts: a feature lifting reads component 3, but the state has 2"),
    (lambda: StateLifting(0), r"state_dim: expected an int >= 1"),
])
def test_bad_liftings_are_refused_by_name(build, message):
    with pytest.raises(OptionError, match=message):
        build()


def test_states_of_the_wrong_width_are_refused():
    with pytest.raises(ShapeError, match=r"x: expected states of width 4 for this lifting, found 3"):
        authors_lifting()(torch.zeros(2, 3, **f64))
    with pytest.raises(ShapeError, match=r"x: expected states of width >= 2 for this lifting, found 1"):
        FourierLifting(orders=[1], periods=[1.0], components=[1])(torch.zeros(2, 1, **f64))
