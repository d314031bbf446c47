"""The fit report names the route the solver took, decided in one place (p2t_torch.solvers.paths)."""

import pytest
import torch

from p2t_torch import KoopmanObserver, LinearObserver, SensorFilterObserver
from p2t_torch.lifting import StateLifting


@pytest.mark.parametrize("options,solver,path", [
    ({}, "auto", "lstsq"),
    ({}, "admm", "admm/closed-form"),
    ({}, "fista", "fista/closed-form"),
    ({"max_norm": 0.5}, "auto", "admm/ball-only"),
    ({"max_norm": 0.5}, "fista", "fista/ball-only"),
    ({"l1": 1e-3, "max_norm": 0.5}, "admm", "admm/pixel-space"),
    ({"l1": 1e-3, "max_norm": 0.5}, "fista", "fista/pixel-space"),
    ({"l1": 1e-3}, "cvxpy", "cvxpy-clarabel"),
])
def test_each_route_is_named(known_system, known_data, options, solver, path):
    states, inputs, images, _ = known_data  # 6 x 39 samples, 40 pixels: more samples than pixels
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double()
    gain = torch.zeros(1, 4, dtype=torch.float64) if "max_norm" in options else None
    observer.fit(states, inputs, images, solver=solver, gain=gain, **options)
    report = observer.fit_report
    assert report.path == path and report.solver == path.split("/")[0]


def test_wide_l1_problems_take_the_sample_space_or_the_eigenbasis():
    generator = torch.Generator().manual_seed(0)  # dense frames: 33 samples, 400 varying pixels
    images = torch.rand(3, 12, 400, generator=generator, dtype=torch.float64)
    states = torch.randn(3, 12, 4, generator=generator, dtype=torch.float64)
    observer = LinearObserver(state_dim=4, obs_dim=400).double()
    observer.fit(states, None, images, l1=1e-3)
    assert observer.fit_report.path == "admm/eigenbasis"  # no ridge, no ball: the eigenbasis pays
    observer.fit(states, None, images, l1=1e-3, ridge=1e-2)
    assert observer.fit_report.path == "admm/sample-space"  # a ridge: the general iteration, in the sample kernel


def test_the_koopman_fit_goes_through_the_same_template(known_data):
    states, inputs, images, _ = known_data
    observer = KoopmanObserver(lifting=StateLifting(4), obs_dim=40, input_dim=1).double()
    observer.fit(states, inputs, images, ridge=1e-3)
    assert observer.fit_report.path == "lstsq" and observer.fit_report.kept_pixels <= 40
    assert observer.pixel_gains() == [observer.L] and observer.projection() is observer
    assert observer.takes_stability_constraint and LinearObserver.takes_stability_constraint
    assert not SensorFilterObserver.takes_stability_constraint


def test_a_constrained_refit_is_refused_for_an_observer_that_takes_none(known_data):
    from p2t_torch.errors import OptionError
    from p2t_torch.stability import refit_until_certified

    states, inputs, images, _ = known_data
    observer = SensorFilterObserver(A=0.5 * torch.eye(4), B=torch.ones(4, 1), C=torch.eye(2, 4),
                                    process_cov=torch.eye(4), obs_dim=40).double()
    with pytest.raises(OptionError, match="SensorFilterObserver's fit takes no stability constraint"):
        refit_until_certified(observer, states, inputs, images)
