"""Every bad input gives a clear error from p2t_torch.errors."""

import math
import warnings

import pytest
import torch

from p2t_torch import KoopmanObserver, LinearObserver
from p2t_torch.copies import Copy
from p2t_torch.errors import (
    BlindFitWarning,
    NonFiniteError,
    NotFittedError,
    OptionError,
    P2TError,
    ShapeError,
    SolverError,
)
from p2t_torch.lifting import authors_lifting
from p2t_torch.validation import check_shape


@pytest.fixture
def observer():
    return LinearObserver(state_dim=2, obs_dim=6, input_dim=1).double()


@pytest.fixture
def data():
    generator = torch.Generator().manual_seed(0)
    draw = lambda *s: torch.rand(*s, generator=generator, dtype=torch.float64)  # noqa: E731
    return draw(3, 10, 2), draw(3, 9, 1), draw(3, 10, 6)


def test_error_hierarchy():
    for error in (ShapeError, NonFiniteError, OptionError):
        assert issubclass(error, P2TError) and issubclass(error, ValueError)
    assert issubclass(NotFittedError, P2TError) and issubclass(SolverError, P2TError)


def test_check_shape_names_argument_expected_and_found():
    with pytest.raises(ShapeError, match=r"states: expected shape \(3, \*, 2\), found \(3, 10\)"):
        check_shape(torch.zeros(3, 10), (3, None, 2), "states")
    with pytest.raises(ShapeError, match="x: expected a torch.Tensor"):
        check_shape([1, 2], (2,), "x")


@pytest.mark.parametrize("which,bad,message", [
    (0, torch.zeros(3, 10, 3), r"states: expected shape \(3, 10, 2\), found \(3, 10, 3\)"),
    (1, torch.zeros(3, 10, 1), r"inputs: expected shape \(3, 9, 1\), found \(3, 10, 1\)"),
    (2, torch.zeros(3, 10, 5), r"observations: expected shape \(\*, \*, 6\), found \(3, 10, 5\)"),
])
def test_wrong_shapes(observer, data, which, bad, message):
    args = list(data)
    args[which] = bad.double()
    with pytest.raises(ShapeError, match=message):
        observer.fit(*args)


@pytest.mark.parametrize("which,name", [(0, "states"), (1, "inputs"), (2, "observations")])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("step", [0, 2])  # the first image is checked apart from the pixel scan of the others
def test_non_finite_values_name_the_array(observer, data, which, name, value, step):
    args = [t.clone() for t in data]
    args[which][1, step, 0] = value
    message = rf"{name}: 1 non-finite value\(s\) \(NaN or Inf\), first at index \(1, {step}, 0\)"
    with pytest.raises(NonFiniteError, match=message):
        observer.fit(*args)


def test_short_trajectories(observer, data):
    states, inputs, images = data
    with pytest.raises(OptionError, match="T >= 2 steps, found T=1"):
        observer.fit(states[:, :1], inputs[:, :0], images[:, :1])


def test_fit_report_before_fit(observer):
    with pytest.raises(NotFittedError, match="has not been fitted yet"):
        _ = observer.fit_report


def test_max_norm_without_gain(observer, data):
    with pytest.raises(OptionError, match="needs the teacher's gain K of shape \\(1, 2\\)"):
        observer.fit(*data, max_norm=1.0)


def test_unknown_solver_and_options(observer, data):
    with pytest.raises(OptionError, match=r"solver: unknown option 'cosmo'"):
        observer.fit(*data, solver="cosmo")
    with pytest.raises(OptionError, match=r"solver 'lstsq' does not take option\(s\) \['tol'\]"):
        observer.fit(*data, tol=1e-3)
    with pytest.raises(OptionError, match="solves only l1=0 without max_norm"):
        observer.fit(*data, l1=0.1, solver="lstsq")
    with pytest.raises(OptionError, match=r"solver 'fista' does not take option\(s\) \['lambda_'\]"):
        observer.fit(*data, lambda_=0.1, solver="fista")


@pytest.mark.parametrize("options,message", [
    (dict(l1=-1.0), "l1: expected a finite number >= 0"),
    (dict(ridge=math.nan), "ridge: expected a finite number >= 0"),
    (dict(max_norm=0.0, gain=torch.zeros(1, 2)), "max_norm: expected a finite number > 0"),
    (dict(weight=torch.eye(2)), "weight: only used with max_norm"),
    (dict(max_norm=1.0, gain=torch.zeros(1, 2), weight=-torch.eye(2)), "weight: expected a positive-definite"),
    (dict(max_norm=1.0, gain=torch.zeros(1, 2), weight=torch.tensor([[1.0, 0.5], [0.0, 1.0]])), "asymmetric"),
    (dict(max_norm=1.0, gain=torch.zeros(2, 2)), r"gain: expected shape \(1, 2\), found \(2, 2\)"),
])
def test_bad_options(observer, data, options, message):
    with pytest.raises((OptionError, ShapeError), match=message):
        observer.fit(*data, **options)


def test_folded_observer_refuses_inputs_and_gain(data):
    folded = LinearObserver(state_dim=2, obs_dim=6).double()
    states, inputs, images = data
    with pytest.raises(OptionError, match="takes no inputs"):
        folded.fit(states, inputs, images)
    with pytest.raises(OptionError, match="already holds A - B K"):
        folded.fit(states, None, images, max_norm=1.0, gain=torch.zeros(1, 2))


def test_inputs_required_and_integer_images_other_than_uint8_refused(observer, data):
    states, _, images = data
    with pytest.raises(OptionError, match=r"inputs: required, shape \(3, 9, 1\)"):
        observer.fit(states, None, images)
    for dtype in (torch.int64, torch.int16, torch.bool):
        with pytest.raises(ShapeError, match=f"observations: expected floating-point intensities or uint8 codes "
                                             rf"\(read as code / 255\), found dtype {dtype}"):
            observer.fit(states, data[1], (images * 255).to(dtype))


def test_bad_constructor_sizes():
    with pytest.raises(OptionError, match="state_dim: expected an int >= 1, found 0"):
        LinearObserver(state_dim=0, obs_dim=3)
    with pytest.raises(TypeError):
        LinearObserver(2, 3)  # keyword-only


def test_cvxpy_reports_a_missing_backend(observer, data, monkeypatch):
    import cvxpy

    monkeypatch.setattr(cvxpy, "installed_solvers", lambda: ["OSQP"])
    with pytest.raises(SolverError, match="backend CLARABEL is not installed"):
        observer.fit(*data, l1=0.1, solver="cvxpy")


def test_forward_checks_its_shapes(observer):
    x, u, y = torch.zeros(3, 2, dtype=torch.float64), torch.zeros(3, 1, dtype=torch.float64), torch.zeros(3, 6)
    with pytest.raises(ShapeError, match=r"x: expected shape \(\*, 2\), found \(3, 5\)"):
        observer(torch.zeros(3, 5), u, y)
    with pytest.raises(ShapeError, match=r"y_next: expected shape \(3, 6\), found \(3, 7\)"):
        observer(x, u, torch.zeros(3, 7))
    with pytest.raises(ShapeError, match=r"u: expected shape \(3, 1\), found \(3, 2\)"):
        observer(x, torch.zeros(3, 2), y)
    with pytest.raises(OptionError, match=r"u: required, shape \(3, 1\)"):
        observer(x, None, y)


def test_certify_refuses_an_observer_that_was_never_fitted_or_trained(observer, data):
    from p2t_torch import certify

    with pytest.raises(NotFittedError, match="observer: still holds its initial values"):
        certify(observer, gain=torch.zeros(1, 2, dtype=torch.float64))
    trained = LinearObserver(state_dim=2, obs_dim=6)
    with torch.no_grad():
        trained.A.copy_(0.5 * torch.eye(2))  # as gradient training would leave it: no fit report, but not zero
    assert certify(trained).certified
    observer.fit(*data, ridge=1e-3)
    assert certify(observer, gain=torch.zeros(1, 2, dtype=torch.float64)).spectral_radius >= 0


def test_policy_refuses_what_must_not_reach_the_actuator(tmp_path):
    from p2t_torch import OutputFeedbackPolicy

    observer = LinearObserver(state_dim=2, obs_dim=6)
    policy = OutputFeedbackPolicy(observer, torch.ones(1, 2), limit=10.0)
    with pytest.raises(OptionError, match=r"step: no closed loop is running; call reset\(initial_estimate\) first"):
        policy.step(torch.zeros(2, 6))
    with pytest.raises(NonFiniteError, match="initial_estimate"):
        policy.reset(torch.full((2, 2), math.nan))
    policy.reset(torch.zeros(2, 2))
    with pytest.raises(NonFiniteError, match="image"):
        policy.step(torch.full((2, 6), math.nan))
    frames = torch.randint(0, 256, (2, 6)).float()
    frames[0, 0] = 200.0
    with pytest.raises(OptionError, match="image: looks like 8-bit frames .* pass them as uint8"):
        policy.step(frames)
    assert torch.isfinite(policy.step(frames.to(torch.uint8))).all()  # the same frames as uint8 are fine
    assert torch.isfinite(policy.step(torch.randn(2, 6))).all()  # real-valued features are fine too
    with pytest.raises(OptionError, match="path: .* is a directory; give a file name"):
        policy.export(tmp_path)
    with pytest.raises(OptionError, match="path: the folder .* does not exist"):
        policy.export(tmp_path / "missing" / "policy.pt")


@pytest.mark.parametrize("make", [lambda: LinearObserver(state_dim=2, obs_dim=6, input_dim=1),
                                  lambda: KoopmanObserver(lifting=authors_lifting(), obs_dim=6, input_dim=1)],
                         ids=["linear", "koopman"])
def test_a_fit_on_images_that_never_change_warns_that_the_camera_is_ignored(make, data):
    generator = torch.Generator().manual_seed(1)
    states = torch.rand(3, 10, 4, generator=generator, dtype=torch.float64)[..., :make().state_dim]
    _, inputs, images = data
    still = images[:1, :1].expand_as(images).contiguous()  # every frame the first one: no pixel varies
    observer = make().double()
    with pytest.warns(BlindFitWarning, match=r"observations: no pixel varies over the 27 frames fitted"):
        observer.fit(states, inputs, still)
    assert observer.fit_report.kept_pixels == 0 and not bool(observer.L.any())
    identity = Copy(torch.arange(6), torch.eye(states.shape[-1], dtype=torch.float64),
                    torch.zeros(states.shape[-1], dtype=torch.float64), torch.eye(1, dtype=torch.float64))
    with pytest.warns(BlindFitWarning, match="ignores the camera"):  # the sufficient-statistics path too
        make().double().fit(states, inputs, still, copies=[identity])
    with warnings.catch_warnings():
        warnings.simplefilter("error", BlindFitWarning)
        make().double().fit(states, inputs, images)  # images that vary: no warning
