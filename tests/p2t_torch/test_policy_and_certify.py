import pytest
import torch

from p2t_torch import LinearObserver, OutputFeedbackPolicy, certify, certify_dynamics
from p2t_torch.errors import OptionError, ShapeError, UnstableError
from p2t_torch.synthetic import simulate_known_observer


def test_policy_replays_the_teacher_torques(known_system):
    # Folded teacher: u = -K x̂ exactly, so the student's torques equal the teacher's.
    states, inputs, images, _ = simulate_known_observer(known_system, num_trajectories=5, horizon=30, folded=True)
    observer = LinearObserver(state_dim=4, obs_dim=40).double().fit(states, None, images)
    policy = OutputFeedbackPolicy(observer, known_system.K)
    torques = [policy.reset(states[:, 0])] + [policy.step(images[:, k]) for k in range(1, 30)]
    torch.testing.assert_close(torch.stack(torques[:-1], dim=1), inputs, rtol=1e-6, atol=1e-8)


def test_unfolded_policy_feeds_back_its_own_torques(known_system, known_data):
    states, _, images, _ = known_data
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double()
    observer.fit(*known_data[:3])
    policy = OutputFeedbackPolicy(observer, known_system.K)
    u = policy.reset(states[:, 0])
    x = states[:, 0]
    for k in range(1, 10):
        x = observer(x, u, images[:, k])
        u_policy = policy.step(images[:, k])
        u = -x @ known_system.K.T
        torch.testing.assert_close(u_policy, u)


def test_policy_checks_its_inputs(known_system):
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double()
    with pytest.raises(ShapeError, match=r"gain: expected shape \(1, 4\), found \(2, 4\)"):
        OutputFeedbackPolicy(observer, torch.zeros(2, 4))
    policy = OutputFeedbackPolicy(observer, known_system.K)
    policy.reset(torch.zeros(3, 4))
    with pytest.raises(ShapeError, match=r"image: expected shape \(3, 40\), found \(3, 39\)"):
        policy.step(torch.zeros(3, 39))
    with pytest.raises(OptionError, match=r"observer: expected an Observer \(LinearObserver, ...\)"):
        OutputFeedbackPolicy(object(), known_system.K)


def test_certificate_pencil_and_paper():
    # diag(0.5, 0.9) with a large off-diagonal: rho = 0.9 < 1 but ||M||_2 > 1; Lyapunov certifies it.
    m = torch.tensor([[0.5, 3.0], [0.0, 0.9]], dtype=torch.float64)
    certificate = certify_dynamics(m)
    assert certificate.spectral_radius == pytest.approx(0.9)
    assert certificate.spectral_norm > 1.0
    assert certificate.certified and certificate.lyapunov_norm < 1.0
    p = certificate.lyapunov_weight
    torch.testing.assert_close(m.T @ p @ m - p, -torch.eye(2, dtype=torch.float64))
    unstable = certify_dynamics(torch.tensor([[1.1]], dtype=torch.float64))
    assert not unstable.certified and unstable.weight is None
    with pytest.raises(UnstableError, match=r"lyapunov_weight: none exists.*rho = 1\.1 >= 1"):
        _ = unstable.lyapunov_weight  # never None: weight=None would silently give the plain-ball fit


def test_certify_observer_uses_a_minus_bk(known_system, known_data):
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(*known_data[:3])
    certificate = certify(observer, known_system.K)
    expected = float(torch.linalg.eigvals(known_system.folded_A).abs().max())
    assert certificate.spectral_radius == pytest.approx(expected, rel=1e-6)


def test_limited_policy_clips_and_feeds_back_the_clipped_torque(known_system, known_data):
    states, _, images, _ = known_data
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(*known_data[:3])
    limit = 0.05
    policy = OutputFeedbackPolicy(observer, known_system.K, limit=limit)
    u = (-states[:, 0] @ known_system.K.T).clamp(-limit, limit)
    torch.testing.assert_close(policy.reset(states[:, 0]), u)
    x = states[:, 0]
    for k in range(1, 6):
        x = observer(x, u, images[:, k])
        u = (-x @ known_system.K.T).clamp(-limit, limit)
        torch.testing.assert_close(policy.step(images[:, k]), u)
    assert (u.abs() <= limit).all() and (u.abs() == limit).any()
    with pytest.raises(OptionError, match="limit: expected a number > 0 or None"):
        OutputFeedbackPolicy(observer, known_system.K, limit=0.0)


def test_limited_policy_exports(known_system, known_data, tmp_path):
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(*known_data[:3])
    policy = OutputFeedbackPolicy(observer, known_system.K, limit=0.05)
    loaded = torch.jit.load(str(policy.export(tmp_path / "p.pt")))
    states, _, images, _ = known_data
    torch.testing.assert_close(loaded.reset(states[:, 0]), policy.reset(states[:, 0]))
    torch.testing.assert_close(loaded.step(images[:, 1]), policy.step(images[:, 1]))


def test_policy_reads_uint8_images_as_code_over_255(known_system, known_data, tmp_path):
    observer = LinearObserver(state_dim=4, obs_dim=40, input_dim=1).double().fit(*known_data[:3])
    policy = OutputFeedbackPolicy(observer, known_system.K)
    loaded = torch.jit.load(str(policy.export(tmp_path / "p.pt")))
    states = known_data[0]
    codes = torch.arange(states.shape[0] * 40).reshape(-1, 40).remainder(256).to(torch.uint8)
    policy.reset(states[:, 0])
    expected = policy.step(codes.double() / 255)
    for runner in (policy, loaded):
        runner.reset(states[:, 0])
        torch.testing.assert_close(runner.step(codes), expected, rtol=0, atol=1e-15)
    policy.reset(states[:, 0])
    with pytest.raises(ShapeError, match="image: expected floating-point intensities or uint8 codes"):
        policy.step(codes.to(torch.int32))


def test_a_policy_around_an_unfitted_observer_runs_at_zero_and_certify_refuses_it():
    from p2t_torch.errors import NotFittedError

    observer = LinearObserver(state_dim=4, obs_dim=6, input_dim=1).double()  # never fitted nor trained
    policy = OutputFeedbackPolicy(observer, torch.ones(1, 4, dtype=torch.float64))  # accepted, as documented
    policy.reset(torch.ones(2, 4, dtype=torch.float64))
    torques = policy.step(torch.rand(2, 6, dtype=torch.float64))
    assert torch.equal(torques, torch.zeros(2, 1, dtype=torch.float64))  # x̂ = d = 0 after one step
    with pytest.raises(NotFittedError, match="observer: still holds its initial values"):
        certify(observer, torch.ones(1, 4, dtype=torch.float64))
