"""The tracking policy: equal to a hand-written loop, handing over to the LQR, exported without the package."""


import pytest
import torch

from p2t_torch import KoopmanObserver, LinearObserver
from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.lifting import ChebyshevLifting, StateLifting
from p2t_torch.policy import TrackingPolicy
from tests.exported_policy import torques_without_the_package

f64 = dict(dtype=torch.float64)


def _fitted_koopman():
    g = torch.Generator().manual_seed(0)
    states = torch.randn(4, 20, 2, generator=g, **f64)
    inputs = torch.randn(4, 19, 1, generator=g, **f64)
    images = torch.rand(4, 20, 6, generator=g, **f64)
    lifting = StateLifting(2) + ChebyshevLifting(orders=[2], ranges=[(-3.0, 3.0)], components=[0])
    return KoopmanObserver(lifting=lifting, obs_dim=6, input_dim=1).double().fit(states, inputs, images, ridge=0.1)


def _reference(horizon=5):
    g = torch.Generator().manual_seed(1)
    return dict(states=torch.randn(horizon + 1, 2, generator=g, **f64),
                controls=torch.randn(horizon, 1, generator=g, **f64),
                gains=torch.randn(horizon, 1, 2, generator=g, **f64), final_gain=torch.tensor([[1.5, 0.4]], **f64))


def test_tracking_equals_a_hand_written_loop_and_hands_over_to_the_lqr():
    observer, reference = _fitted_koopman(), _reference()
    policy = TrackingPolicy(observer, **reference, limit=2.0)
    x0 = torch.tensor([[0.1, -0.2], [0.5, 0.3]], **f64)
    images = torch.rand(2, 9, 6, generator=torch.Generator().manual_seed(2), **f64)
    torques = [policy.reset(x0)] + [policy.step(images[:, k]) for k in range(1, 9)]

    def control(x, k):
        if k < 5:
            u = reference["controls"][k] - (x - reference["states"][k]) @ reference["gains"][k].T
        else:
            u = -x @ reference["final_gain"].T
        return u.clamp(-2.0, 2.0)

    x, expected = x0, [control(x0, 0)]
    for k in range(1, 9):
        x = observer(x, expected[-1], images[:, k])  # the clipped torque is what the observer is fed
        expected.append(control(x, k))
    torch.testing.assert_close(torch.stack(torques), torch.stack(expected), rtol=0, atol=1e-12)


def test_the_exported_tracking_policy_runs_without_the_package(tmp_path):
    policy = TrackingPolicy(_fitted_koopman(), **_reference(), limit=2.0)
    x0 = torch.zeros(3, 2, **f64)
    images = torch.rand(3, 8, 6, generator=torch.Generator().manual_seed(3), **f64)
    torques = [policy.reset(x0)] + [policy.step(images[:, k]) for k in range(1, 8)]
    exported = torques_without_the_package(policy.export(tmp_path / "tracking.pt"), x0, images, tmp_path)
    torch.testing.assert_close(exported, torch.stack(torques), rtol=0, atol=1e-12)


def test_bad_references_are_refused_by_name():
    observer, reference = _fitted_koopman(), _reference()
    with pytest.raises(ShapeError, match=r"gains: expected shape \(5, 1, 2\), found \(4, 1, 2\)"):
        TrackingPolicy(observer, **{**reference, "gains": reference["gains"][:4]})
    with pytest.raises(ShapeError, match=r"states: expected shape \(6, 2\), found \(5, 2\)"):
        TrackingPolicy(observer, **{**reference, "states": reference["states"][:5]})
    with pytest.raises(OptionError, match="observer: a tracking policy feeds its torques back"):
        TrackingPolicy(LinearObserver(state_dim=2, obs_dim=6), **reference)
