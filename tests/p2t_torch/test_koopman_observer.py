"""The bilinear Koopman observer: recovery on a known bilinear system, the closed form against numpy's
least squares on the explicit design, the L1 fit against cvxpy, and bad input."""

import numpy as np
import pytest
import torch

from p2t_torch import KoopmanObserver, OutputFeedbackPolicy
from p2t_torch.certify import certify, certify_dynamics
from p2t_torch.errors import NonFiniteError, OptionError, ShapeError
from p2t_torch.lifting import ChebyshevLifting, FourierLifting, StateLifting

f64 = dict(dtype=torch.float64)


def _known_bilinear_data(*, batch=6, horizon=30, n=3, m=2, p=12, seed=0):
    """x_{k+1} = A x + B u + Σ_i u_i C_i x + L y_{k+1} + d with random images and controls."""
    g = torch.Generator().manual_seed(seed)
    draw = lambda *shape: torch.randn(*shape, generator=g, **f64)  # noqa: E731
    a, b, c = 0.3 * draw(n, n), draw(n, m), 0.1 * draw(m, n, n)
    gain_l, d = 0.2 * draw(n, p), draw(n)
    inputs, images = 0.5 * draw(batch, horizon - 1, m), torch.rand(batch, horizon, p, generator=g, **f64)
    states = [draw(batch, n)]
    for k in range(horizon - 1):
        x, u = states[-1], inputs[:, k]
        states.append(x @ a.T + u @ b.T + torch.einsum("bi,ijk,bk->bj", u, c, x) + images[:, k + 1] @ gain_l.T + d)
    return torch.stack(states, 1), inputs, images, (a, b, c, gain_l, d)


def test_the_closed_form_recovers_a_known_bilinear_system():
    states, inputs, images, (a, b, c, gain_l, d) = _known_bilinear_data()
    observer = KoopmanObserver(lifting=StateLifting(3), obs_dim=12, input_dim=2).double()
    observer.fit(states, inputs, images)
    for fitted, true in ((observer.A, a), (observer.B, b), (observer.bilinear_gains(), c), (observer.L, gain_l),
                         (observer.d, d)):
        torch.testing.assert_close(fitted.detach(), true, rtol=1e-9, atol=1e-9)
    # Its rollout reproduces the data, through the forward pass the policy uses.
    torch.testing.assert_close(observer.rollout(states[:, 0], inputs, images), states, rtol=1e-8, atol=1e-8)


def _lifted_problem(seed=1):
    lifting = (StateLifting(2) + FourierLifting(orders=[1, 2], periods=[6.0, 4.0], components=[0, 1])
               + ChebyshevLifting(orders=[2, 3], ranges=[(-3.0, 3.0)], components=[1]))
    g = torch.Generator().manual_seed(seed)
    states = torch.randn(5, 25, 2, generator=g, **f64)
    inputs = torch.randn(5, 24, 1, generator=g, **f64)
    images = torch.rand(5, 25, 8, generator=g, **f64)
    return lifting, states, inputs, images


def test_the_closed_form_equals_least_squares_on_the_explicit_design():
    lifting, states, inputs, images = _lifted_problem()
    observer = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double().fit(states, inputs, images,
                                                                                      ridge=0.1)
    z = lifting(states).numpy()
    z_now, z_next = z[:, :-1].reshape(-1, lifting.output_dim), z[:, 1:].reshape(-1, lifting.output_dim)
    u = inputs.reshape(-1, 1).numpy()
    y = images[:, 1:].reshape(-1, 8).numpy()
    design = np.hstack([z_now, u, u * z_now, y, np.ones((len(u), 1))])
    weights = np.concatenate([np.zeros(z.shape[-1] * 2 + 1), np.full(8, 0.1), [0.0]])  # ridge on L only
    augmented = np.vstack([design, np.diag(np.sqrt(weights))])
    rhs = np.vstack([z_next, np.zeros((design.shape[1], z.shape[-1]))])
    theta = np.linalg.lstsq(augmented, rhs, rcond=None)[0].T[:2]  # every lifted row; the observer keeps the state's
    zd = lifting.output_dim
    np.testing.assert_allclose(observer.A.detach().numpy(), theta[:, :zd], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(observer.B.detach().numpy()[:, 0], theta[:, zd], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(observer.C.detach().numpy(), theta[:, zd + 1:2 * zd + 1], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(observer.L.detach().numpy(), theta[:, 2 * zd + 1:2 * zd + 9], rtol=1e-7, atol=1e-9)
    assert observer.A.shape == (2, zd) and sum(p.numel() for p in observer.parameters()) == 2 * (2 * zd + 1 + 8 + 1)


def test_the_l1_fit_on_every_block_agrees_with_cvxpy():
    lifting, states, inputs, images = _lifted_problem(seed=2)
    options = dict(l1=2e-3, l1_dynamics=1e-3)  # the authors' weights
    admm = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double()
    admm.fit(states, inputs, images, **options, tol=1e-6, max_iter=100_000)
    reference = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double()
    reference.fit(states, inputs, images, **options, solver="cvxpy", tol=1e-10)
    assert admm.fit_report.objective == pytest.approx(reference.fit_report.objective, rel=1e-5)
    assert admm.fit_report.solver == "admm" and admm.fit_report.converged


def test_internal_dynamics_is_the_jacobian_of_the_policys_step_at_the_goal():
    states, inputs, images, _ = _known_bilinear_data(n=4, m=1, p=12)
    lifting = (StateLifting(4) + FourierLifting(orders=[1, 2], periods=[4.0, 6.0], components=[0, 1])
               + ChebyshevLifting(orders=[2, 3], ranges=[(-5.0, 5.0)], components=[2]))
    observer = KoopmanObserver(lifting=lifting, obs_dim=12, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    gain = torch.tensor([[-1.0, 20.0, -2.0, 3.0]], **f64)
    policy = OutputFeedbackPolicy(observer, gain, limit=10.0)
    image = images[:1, 3]
    step = lambda x: policy.observer.advance(x[None], policy._torque(x[None]), image)[0]  # noqa: E731
    expected = torch.autograd.functional.jacobian(step, torch.zeros(4, **f64))
    assert float((expected - torch.eye(4, **f64)).abs().max()) > 0.1  # not a trivial map
    torch.testing.assert_close(observer.internal_dynamics(gain), expected, rtol=0, atol=1e-10)
    torch.testing.assert_close(certify_dynamics(expected).spectral_radius, certify(observer, gain).spectral_radius)
    # Without the feedback: the lifted dynamics' state rows times the lifting's derivative at 0.
    free = lambda x: observer.advance(x[None], torch.zeros(1, 1, **f64), image)[0]  # noqa: E731
    unfed = torch.autograd.functional.jacobian(free, torch.zeros(4, **f64))
    torch.testing.assert_close(observer.internal_dynamics(), unfed, rtol=0, atol=1e-10)


def test_an_observer_saved_with_every_lifted_row_loads_its_state_rows():
    lifting, states, inputs, images = _lifted_problem()
    observer = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    z = lifting.output_dim
    g = torch.Generator().manual_seed(3)
    old = {"A": torch.cat([observer.A.detach(), torch.randn(z - 2, z, generator=g, **f64)]),
           "B": torch.cat([observer.B.detach(), torch.randn(z - 2, 1, generator=g, **f64)]),
           "C": torch.cat([observer.C.detach(), torch.randn(z - 2, z, generator=g, **f64)]).unsqueeze(0),
           "L": torch.cat([observer.L.detach(), torch.randn(z - 2, 8, generator=g, **f64)]),
           "d": torch.cat([observer.d.detach(), torch.randn(z - 2, generator=g, **f64)])}
    loaded = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double()
    loaded.load_state_dict({**old, **{f"lifting.{k}": v for k, v in observer.lifting.state_dict().items()}})
    torch.testing.assert_close(loaded.rollout(states[:, 0], inputs, images),
                               observer.rollout(states[:, 0], inputs, images))


def test_bad_input_is_refused_by_name():
    states, inputs, images, _ = _known_bilinear_data()
    with pytest.raises(OptionError, match="lifting: must hold the state first"):
        KoopmanObserver(lifting=FourierLifting(orders=[1], periods=[1.0], components=[0]), obs_dim=12)
    with pytest.raises(OptionError, match="lifting: expected a Lifting"):
        KoopmanObserver(lifting="authors", obs_dim=12)
    observer = KoopmanObserver(lifting=StateLifting(4), obs_dim=12, input_dim=2)
    with pytest.raises(ShapeError, match=r"states: expected shape \(6, 30, 4\), found \(6, 30, 3\)"):
        observer.fit(states, inputs, images)  # a lifting whose state width differs from the data's
    observer = KoopmanObserver(lifting=StateLifting(3), obs_dim=12, input_dim=2)
    with pytest.raises(OptionError, match=r"inputs: required, shape \(6, 29, 2\)"):
        observer.fit(states, None, images)
    with pytest.raises(NonFiniteError, match="states: 1 non-finite"):
        observer.fit(states.index_put((torch.tensor(0), torch.tensor(3), torch.tensor(1)), torch.tensor(float("nan"),
                                      **f64)), inputs, images)
    with pytest.raises(OptionError, match="l1: with l1_dynamics > 0 the pixel gain needs an L1 weight too"):
        observer.fit(states, inputs, images, l1_dynamics=1e-3)


def test_the_ball_on_the_goal_jacobian_agrees_with_cvxpy_and_holds():
    lifting, states, inputs, images = _lifted_problem(seed=4)
    gain = torch.tensor([[0.5, -1.0]], **f64)
    free = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double().fit(states, inputs, images, l1=0.05)
    unconstrained = float(torch.linalg.matrix_norm(free.internal_dynamics(gain), ord=2))
    radius = 0.5 * unconstrained  # an active ball
    options = dict(l1=0.05, max_norm=radius, gain=gain)
    admm = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double()
    admm.fit(states, inputs, images, **options, tol=1e-7, max_iter=100_000)
    reference = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double()
    reference.fit(states, inputs, images, **options, solver="cvxpy", tol=1e-10)
    assert admm.fit_report.objective == pytest.approx(reference.fit_report.objective, rel=1e-5)
    assert float(torch.linalg.matrix_norm(admm.internal_dynamics(gain), ord=2)) <= radius * (1 + 1e-9)
    assert admm.fit_report.spectral_norm == pytest.approx(radius, rel=1e-6)  # the report reads the same Jacobian
    # The projection for gradient training lands on the ball, moving only A's state columns.
    before = free.A.detach().clone()
    free.project_(radius, gain)
    assert float(torch.linalg.matrix_norm(free.internal_dynamics(gain), ord=2)) == pytest.approx(radius, rel=1e-9)
    torch.testing.assert_close(free.A[:, 2:], before[:, 2:])
    with pytest.raises(OptionError, match="max_norm: the ball on the goal Jacobian takes free dynamics blocks"):
        admm.fit(states, inputs, images, l1=0.05, l1_dynamics=0.01, max_norm=radius, gain=gain)
    with pytest.raises(OptionError, match="max_norm: constraining A - B K needs the teacher's gain K"):
        admm.fit(states, inputs, images, l1=0.05, max_norm=radius)


def test_a_bad_goal_or_gain_for_the_jacobian_is_refused_by_name():
    lifting, states, inputs, images = _lifted_problem()
    observer = KoopmanObserver(lifting=lifting, obs_dim=8, input_dim=1).double().fit(states, inputs, images, ridge=0.1)
    with pytest.raises(ShapeError, match=r"goal: expected shape \(2,\)"):
        observer.goal_jacobian(goal=torch.zeros(3, **f64))
    with pytest.raises(NonFiniteError, match="goal: 1 non-finite"):
        observer.goal_jacobian(goal=torch.tensor([0.0, float("nan")], **f64))
    with pytest.raises(ShapeError, match=r"gain: expected shape \(1, 2\)"):
        observer.internal_dynamics(torch.zeros(1, 3, **f64))


def _authors_like_lifting():
    return (StateLifting(4) + FourierLifting(orders=[1, 2], periods=[4.0, 6.0], components=[0, 1])
            + ChebyshevLifting(orders=[2, 3], ranges=[(-5.0, 5.0)], components=[2]))


def test_propagated_in_the_lifted_space_every_row_is_fitted_and_runs():
    states, inputs, images, _ = _known_bilinear_data(n=4, m=1, p=12)
    lifting = _authors_like_lifting()
    z = lifting.output_dim
    lifted = KoopmanObserver(lifting=lifting, obs_dim=12, input_dim=1, propagate="lifted").double()
    lifted.fit(states, inputs, images, ridge=0.1, ridge_dynamics=1e-2)
    relifted = KoopmanObserver(lifting=lifting, obs_dim=12, input_dim=1).double()
    relifted.fit(states, inputs, images, ridge=0.1, ridge_dynamics=1e-2)
    assert lifted.A.shape == (z, z) and lifted.L.shape == (z, 12) and lifted.carried_dim == z
    # the rows are separable: its state rows are the re-lifted observer's; every row regresses φ(x̂_{k+1})
    for mine, theirs in zip(lifted.linear_head(), relifted.linear_head(), strict=True):
        torch.testing.assert_close(mine[:4], theirs, rtol=1e-9, atol=1e-10)
    regressors = lifted.regressors(states[:, :-1].reshape(-1, 4), inputs.reshape(-1, 1),
                                   images[:, 1:].reshape(-1, 12))
    design, target = regressors.numpy(), lifting(states[:, 1:].reshape(-1, 4)).numpy()
    penalty = np.concatenate([np.full(z + 1 + z, 1e-2), np.full(12, 0.1), [0.0]])  # A, B, C | L | d
    by_hand = np.linalg.solve(design.T @ design + np.diag(penalty), design.T @ target).T
    head = torch.cat([block.detach().reshape(z, -1) for block in lifted.linear_head()], dim=1).numpy()
    np.testing.assert_allclose(head, by_hand, rtol=1e-7, atol=1e-9)
    # one step from the teacher's estimate is the re-lifted step; a rollout carries z and differs
    torch.testing.assert_close(lifted(states[:, 3], inputs[:, 3], images[:, 4]),
                               relifted(states[:, 3], inputs[:, 3], images[:, 4]), rtol=1e-9, atol=1e-9)
    carried = lifted.lifting(states[:, 0])
    for k in range(5):
        carried = lifted.advance(carried, inputs[:, k], images[:, k + 1])
    torch.testing.assert_close(lifted.rollout(states[:, 0], inputs, images)[:, 5], carried[:, :4])
    assert not torch.allclose(lifted.rollout(states[:, 0], inputs, images),
                              relifted.rollout(states[:, 0], inputs, images), atol=1e-6)


def test_the_lifted_space_policy_carries_z_exports_and_is_certified_on_its_own_jacobian(tmp_path):
    states, inputs, images, _ = _known_bilinear_data(n=4, m=1, p=12)
    observer = KoopmanObserver(lifting=_authors_like_lifting(), obs_dim=12, input_dim=1, propagate="lifted").double()
    observer.fit(states, inputs, images, ridge=0.1, ridge_dynamics=1e-2)
    gain = torch.tensor([[-1.0, 20.0, -2.0, 3.0]], **f64)
    policy = OutputFeedbackPolicy(observer, gain, limit=10.0)
    image = images[:1, 3]
    step = lambda z: policy.observer.advance(z[None], policy._torque(z[None, :4]), image)[0]  # noqa: E731
    goal = observer.lifting(torch.zeros(1, 4, **f64))[0]
    expected = torch.autograd.functional.jacobian(step, goal)  # (z, z), at the goal z* = φ(0)
    torch.testing.assert_close(observer.internal_dynamics(gain), expected, rtol=0, atol=1e-10)
    torch.testing.assert_close(certify(observer, gain).spectral_radius, certify_dynamics(expected).spectral_radius)
    policy.reset(states[:, 0])
    torques = [policy.step(images[:, k + 1]) for k in range(4)]
    assert policy.carried.shape == (6, observer.lifted_dim) and policy.estimate.shape == (6, 4)
    torch.testing.assert_close(policy.estimate, policy.carried[:, :4])
    loaded = torch.jit.load(str(policy.export(tmp_path / "policy.pt")))
    loaded.reset(states[:, 0])
    again = [loaded.step(images[:, k + 1]) for k in range(4)]
    torch.testing.assert_close(torch.stack(again), torch.stack(torques))
    rebuilt = KoopmanObserver.from_spec(observer.spec())
    assert rebuilt.propagate == "lifted" and rebuilt.A.shape == observer.A.shape
    with pytest.raises(OptionError, match="propagate: expected one of"):
        KoopmanObserver(lifting=StateLifting(4), obs_dim=12, propagate="lift")
    with pytest.raises(OptionError, match="lifted space takes none"):
        observer.fit(states, inputs, images, max_norm=0.9, gain=gain)
