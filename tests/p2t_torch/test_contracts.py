"""Contracts every observer class keeps: shapes, dtypes, devices, state_dict, determinism, export."""

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from p2t.models import EncodedObserver, FlattenEncoder, PreprocessEncoder

from p2t_torch import KoopmanObserver, LinearObserver, OutputFeedbackPolicy, SensorFilterObserver, certify
from p2t_torch.errors import NotFittedError
from p2t_torch.lifting import ChebyshevLifting, StateLifting
from p2t_torch.observers import Observer
from tests.exported_policy import many_torques_without_the_package
from tests.observer_for_tests import PixelSubsetObserver, StaticReadoutObserver

OBSERVER_FACTORIES = {
    "linear": lambda: LinearObserver(state_dim=4, obs_dim=30, input_dim=1),
    "linear-folded": lambda: LinearObserver(state_dim=4, obs_dim=30),
    "test-pixel-subset": lambda: PixelSubsetObserver(state_dim=4, obs_dim=30, input_dim=1,
                                                     pixels=list(range(0, 30, 3))),
    "test-static-readout": lambda: StaticReadoutObserver(state_dim=4, obs_dim=30, input_dim=1),
    "koopman": lambda: KoopmanObserver(obs_dim=30, input_dim=1, lifting=StateLifting(4) + ChebyshevLifting(
        orders=[2, 3], ranges=[(-2.0, 2.0)] * 2, components=[0, 1])),
    "encoded-flatten": lambda: EncodedObserver(FlattenEncoder(height=5, width=6),
                                               LinearObserver(state_dim=4, obs_dim=30, input_dim=1)),
    "encoded-preprocess": lambda: EncodedObserver(PreprocessEncoder(height=5, width=6, blur_kernel=3),
                                                  LinearObserver(state_dim=4, obs_dim=30, input_dim=1)),
    "sensor-filter": lambda: SensorFilterObserver(A=0.9 * torch.eye(4), B=torch.ones(4, 1), C=torch.eye(2, 4),
                                                  process_cov=torch.eye(4), obs_dim=30),
    "encoded-sensor-filter": lambda: EncodedObserver(
        PreprocessEncoder(height=5, width=6, blur_kernel=3),
        SensorFilterObserver(A=0.9 * torch.eye(4), B=torch.ones(4, 1), C=torch.eye(2, 4), process_cov=torch.eye(4),
                             obs_dim=30)),
}
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _inputs(observer, batch=3, horizon=5, dtype=torch.float32, device="cpu"):
    generator = torch.Generator().manual_seed(0)
    draw = lambda *shape: torch.rand(*shape, generator=generator).to(dtype=dtype, device=device)  # noqa: E731
    inputs = draw(batch, horizon - 1, observer.input_dim) if observer.input_dim else None
    return draw(batch, horizon, 4), inputs, draw(batch, horizon, 30)


def _fitted(name, dtype=torch.float64):
    observer = OBSERVER_FACTORIES[name]().to(dtype)
    states, inputs, images = _inputs(observer, batch=4, horizon=20, dtype=dtype)
    return observer.fit(states, inputs, images, ridge=0.1)


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("device", DEVICES)
def test_shapes_dtype_and_device(name, dtype, device):
    observer = OBSERVER_FACTORIES[name]().to(dtype=dtype, device=device)
    states, inputs, images = _inputs(observer, dtype=dtype, device=device)
    rolled = observer.rollout(states[:, 0], inputs, images)
    assert rolled.shape == (3, 5, 4) and rolled.dtype == dtype and rolled.device.type == device
    observer.fit(states, inputs, images, ridge=0.1)
    assert observer.parameter_like().dtype == dtype and observer.parameter_like().device.type == device
    step = observer(states[:, 0], inputs[:, 0] if inputs is not None else None, images[:, 1])
    assert step.shape == (3, 4)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("fit", [dict(ridge=0.1), dict(l1=1e-3, ridge=0.1), dict(ridge=0.1, max_norm=0.8)],
                         ids=["closed-form", "admm", "ball"])
def test_fits_and_policies_run_where_the_data_are(device, fit, tmp_path):
    """The closed form, ADMM and the ball fit on the data's device, uint8 frames included (the Gram path chosen
    there); the policy steps there, and its TorchScript export loads onto it. The same observer as the CPU's."""
    observers = {}
    for where in dict.fromkeys(["cpu", device]):
        observer = LinearObserver(state_dim=4, obs_dim=30, input_dim=1).double().to(where)
        states, inputs, images = _inputs(observer, batch=4, horizon=20, dtype=torch.float64, device=where)
        codes = (images * 255).round().to(torch.uint8)
        gain = torch.ones(1, 4, dtype=torch.float64, device=where) if "max_norm" in fit else None
        observer.fit(states, inputs, codes, **fit, **({"gain": gain} if gain is not None else {}))
        assert observer.A.device.type == torch.device(where).type
        observers[where] = observer
    for name in "ABLd":
        torch.testing.assert_close(getattr(observers[device], name).cpu(), getattr(observers["cpu"], name),
                                   rtol=1e-6, atol=1e-8, msg=name)
    policy = OutputFeedbackPolicy(observers[device], torch.ones(1, 4, dtype=torch.float64), limit=10.0)
    x0 = torch.zeros(2, 4, dtype=torch.float64, device=device)
    frames = torch.randint(0, 256, (2, 30), dtype=torch.uint8, device=device)
    policy.reset(x0)
    here = policy.step(frames)
    loaded = torch.jit.load(str(policy.export(tmp_path / "policy.pt")), map_location=device)
    loaded.reset(x0)
    torch.testing.assert_close(loaded.step(frames), here)
    assert here.device.type == torch.device(device).type


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_runs_before_any_fit_from_documented_zeros(name):
    """Zero parameters: a regressed observer outputs 0; a sensor-filter (read-out 0) runs its model's filter on
    zero readings, ``x̂' = (I - M C)(A x̂ + B u)``."""
    observer = OBSERVER_FACTORIES[name]()
    states, inputs, images = _inputs(observer)
    rolled = observer.rollout(states[:, 0], inputs, images)
    inner = getattr(observer, "observer", observer)
    if isinstance(inner, SensorFilterObserver):
        blind = (torch.eye(4) - inner.filter_gain.float() @ inner.C.float())
        expected = (rolled[:, :-1] @ inner.A.float().mT + inputs @ inner.B.float().mT) @ blind.mT
        torch.testing.assert_close(rolled[:, 1:], expected)
    else:
        assert torch.equal(rolled[:, 1:], torch.zeros_like(rolled[:, 1:]))


@pytest.fixture(scope="module")
def rolled_out_in_a_new_process(tmp_path_factory) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``name -> (rollout in a new process from the saved spec and state_dict, rollout here)`` of every observer,
    all in one new interpreter."""
    folder = tmp_path_factory.mktemp("round_trip")
    jobs, expected = {}, {}
    for name in OBSERVER_FACTORIES:
        observer = _fitted(name)
        states, inputs, images = _inputs(observer, dtype=torch.float64)
        jobs[name] = {"spec": observer.spec(), "state": observer.state_dict(), "states": states, "inputs": inputs,
                      "images": images}
        expected[name] = observer.rollout(states[:, 0], inputs, images)
    torch.save(jobs, folder / "jobs.pt")
    script = textwrap.dedent(f"""
        import sys
        import torch
        sys.path.insert(0, "{Path(__file__).resolve().parents[2]}")
        import tests.observer_for_tests  # registers the test observers' kinds
        import p2t.models  # registers the encoded observer's kind
        from p2t_torch.observers import Observer
        results = {{}}
        for name, job in torch.load("{folder}/jobs.pt").items():
            observer = Observer.from_spec(job["spec"]).double()
            observer.load_state_dict(job["state"])
            results[name] = observer.rollout(job["states"][:, 0], job["inputs"], job["images"])
        torch.save(results, "{folder}/out.pt")
    """)
    subprocess.run([sys.executable, "-c", script], check=True)
    rolled = torch.load(folder / "out.pt")
    return {name: (rolled[name], expected[name]) for name in OBSERVER_FACTORIES}


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_state_dict_round_trip_in_a_new_process(name, rolled_out_in_a_new_process):
    there, here = rolled_out_in_a_new_process[name]
    assert torch.equal(there, here)


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_fit_is_deterministic(name):
    first, second = _fitted(name), _fitted(name)
    for key, value in first.state_dict().items():
        assert torch.equal(value, second.state_dict()[key]), key


@pytest.fixture(scope="module")
def exported_torques(tmp_path_factory) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``name -> (torques of the exported policy without the package, torques here)`` of every observer's policy,
    all in one new interpreter."""
    folder = tmp_path_factory.mktemp("exported")
    jobs, expected = {}, {}
    for name in OBSERVER_FACTORIES:
        observer = _fitted(name)
        policy = OutputFeedbackPolicy(observer, torch.tensor([[0.5, -1.0, 0.2, 0.3]], dtype=torch.float64))
        states, _, images = _inputs(observer, batch=6, horizon=8, dtype=torch.float64)
        expected[name] = torch.stack([policy.reset(states[:, 0])] + [policy.step(images[:, k]) for k in range(1, 8)])
        jobs[name] = (policy.export(folder / f"{name}.pt"), states[:, 0], images)
    exported = many_torques_without_the_package(jobs, folder)
    return {name: (exported[name], expected[name]) for name in OBSERVER_FACTORIES}


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_exported_policy_gives_the_same_torques_without_the_package(name, exported_torques):
    exported, here = exported_torques[name]
    torch.testing.assert_close(exported, here, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_certify_saving_and_closed_loops_take_any_observer(name, tmp_path):
    import numpy as np
    from p2t.envs.closed_loop import run_closed_loop
    from p2t.envs.pixel_cartpole import PixelCartPoleConfig

    from p2t_torch.saving import SavedObserver

    observer = _fitted(name)
    gain = torch.tensor([[0.5, -1.0, 0.2, 0.3]], dtype=torch.float64)
    certificate = certify(observer, None if observer.folded else gain)
    expected = float(torch.linalg.eigvals(observer.internal_dynamics(None if observer.folded else gain)).abs().max())
    assert certificate.spectral_radius == pytest.approx(expected, rel=1e-12)
    student = SavedObserver(observer=observer, gain=gain, image_shape=(5, 6), info={"size": 4})
    loaded = SavedObserver.load(student.save(tmp_path / "student.pt"))
    assert type(loaded.observer) is type(observer) and loaded.observer.spec() == observer.spec()
    for key, value in observer.state_dict().items():
        assert torch.equal(loaded.observer.state_dict()[key], value), key
    loops = run_closed_loop(loaded.policy(), np.zeros((2, 4)), [0, 1], config=PixelCartPoleConfig(height=5, width=6),
                            horizon=31, stop_outside=False)
    again = run_closed_loop(student.policy(), np.zeros((2, 4)), [0, 1], config=PixelCartPoleConfig(height=5, width=6),
                            horizon=31, stop_outside=False)
    assert loops.states.shape == (2, 31, 4) and np.array_equal(loops.states, again.states)


def test_an_unknown_kind_is_refused_by_name():
    from p2t_torch.errors import OptionError

    with pytest.raises(OptionError, match=r"spec: unknown observer kind 'koopman-v9'; registered: \[.*'linear'"):
        Observer.from_spec({"kind": "koopman-v9", "state_dim": 4})


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_a_policy_on_an_observer_never_fitted_exports(name, tmp_path):
    # Trained by gradient descent (here: set by hand), an observer has no fit report; export must still work.
    observer = OBSERVER_FACTORIES[name]().double()
    with torch.no_grad():
        for parameter in observer.parameters():
            parameter.fill_(0.01)
    with pytest.raises(NotFittedError):
        _ = observer.fit_report
    policy = OutputFeedbackPolicy(observer, torch.ones(1, 4, dtype=torch.float64))
    loaded = torch.jit.load(str(policy.export(tmp_path / "policy.pt")))
    torch.testing.assert_close(loaded.reset(torch.ones(2, 4, dtype=torch.float64)),
                               policy.reset(torch.ones(2, 4, dtype=torch.float64)))


@pytest.mark.parametrize("name", OBSERVER_FACTORIES)
def test_internal_dynamics_is_the_jacobian_of_the_policys_own_step_at_the_goal(name):
    """What ``certify`` judges, for every observer: ``∂x̂_{k+1}/∂x̂_k`` of the policy's step at ``x̂ = 0``."""
    observer = _fitted(name)
    gain = None if observer.folded else torch.tensor([[-1.0, 20.0, -2.0, 3.0]], dtype=torch.float64)
    policy = OutputFeedbackPolicy(observer, torch.zeros(1, 4, dtype=torch.float64) if gain is None else gain,
                                  limit=10.0)
    image = _inputs(observer, dtype=torch.float64)[2][:1, 2]
    step = lambda x: policy.observer.advance(x[None], policy._torque(x[None]), image)[0]  # noqa: E731
    expected = torch.autograd.functional.jacobian(step, torch.zeros(4, dtype=torch.float64))
    torch.testing.assert_close(observer.internal_dynamics(gain).to(expected), expected, rtol=0, atol=1e-10)
