"""Fits on transformed copies from sufficient statistics: the same observer as a fit on the copies written out."""

import dataclasses

import pytest
import torch

from p2t_torch import KoopmanObserver, LinearObserver
from p2t_torch.copies import (
    Copy,
    affine_features_map,
    copy_statistics,
    distinct_frames,
    linear_features,
    square_root_rows,
    union_varying_pixels,
    weighted_code_sums,
    weighted_pixel_gram,
)
from p2t_torch.errors import OptionError, ShapeError
from p2t_torch.lifting import authors_lifting
from p2t_torch.robust import DropoutModel, NoiseModel, OcclusionModel, marginalised_statistics

HEIGHT, WIDTH = 6, 9


def frames(batch=5, horizon=8, seed=0, dtype=torch.uint8):
    """Random frames with black columns at both edges (so moves by up to 2 px lose no lit pixel), a constant
    lit pixel (constant in the data, at another place in a mirror), and random states and inputs."""
    generator = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (batch, horizon, HEIGHT, WIDTH), generator=generator, dtype=torch.uint8)
    images[..., :2] = 0
    images[..., -2:] = 0
    images[..., 0, 2] = 200  # constant, lit; its mirror image, column 6, constant black
    images[..., 0, 6] = 0
    images[..., 1, 3] = 0  # constant black
    states = torch.randn(batch, horizon, 4, generator=generator, dtype=torch.float64)
    inputs = torch.randn(batch, horizon - 1, 1, generator=generator, dtype=torch.float64)
    observations = images.reshape(batch, horizon, -1)
    if dtype != torch.uint8:
        observations = observations.to(dtype) / 255
    return states, inputs, observations


def mirror() -> Copy:
    columns = torch.arange(HEIGHT * WIDTH)
    source = (columns // WIDTH) * WIDTH + (WIDTH - 1 - columns % WIDTH)
    eye = torch.eye(4, dtype=torch.float64)
    return Copy(source, -eye, torch.zeros(4, dtype=torch.float64), -torch.eye(1, dtype=torch.float64))


def move(pixels: int, metres: float = 0.01) -> Copy:
    columns = torch.arange(HEIGHT * WIDTH)
    column = columns % WIDTH - pixels
    source = torch.where((column >= 0) & (column < WIDTH), (columns // WIDTH) * WIDTH + column, -1)
    offset = torch.zeros(4, dtype=torch.float64)
    offset[0] = pixels * metres
    return Copy(source, torch.eye(4, dtype=torch.float64), offset, torch.eye(1, dtype=torch.float64))


def written_out(copies, states, inputs, observations):
    """The copies' data concatenated along the batch, as a user would build them."""
    return (torch.cat([copy.states(states) for copy in copies]), torch.cat([copy.inputs(inputs) for copy in copies]),
            torch.cat([copy.images(observations) for copy in copies]))


def relative_difference(observer, reference) -> float:
    """``||θ - θ_ref|| / ||θ_ref||`` over the whole head ``[A, B, L, d]`` (a mirror makes ``d`` zero by symmetry)."""
    mine = torch.cat([parameter.detach().flatten() for parameter in observer.linear_head()])
    theirs = torch.cat([parameter.detach().flatten() for parameter in reference.linear_head()])
    return float((mine - theirs).norm() / theirs.norm())


def symmetry_copies():
    identity = Copy.identity(HEIGHT * WIDTH, 4, 1)
    return [base.then(move(shift)) for shift in (-2, -1, 0, 1, 2) for base in (identity, mirror())]


@pytest.mark.parametrize("dtype", [torch.uint8, torch.float64])
def test_the_fit_on_statistics_equals_the_fit_on_the_copies_written_out(dtype):
    states, inputs, observations = frames(dtype=dtype)
    copies = symmetry_copies()
    on_statistics = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_statistics.fit(states, inputs, observations, ridge=1e-2, copies=copies)
    on_copies = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_copies.fit(*written_out(copies, states, inputs, observations), ridge=1e-2)
    assert relative_difference(on_statistics, on_copies) < 1e-8
    report, reference = on_statistics.fit_report, on_copies.fit_report
    assert report.path == "lstsq/sufficient-statistics" and report.num_samples == reference.num_samples
    assert report.kept_pixels == reference.kept_pixels  # the constant lit pixel and its mirror vary in the union
    assert report.objective == pytest.approx(reference.objective, rel=1e-9)


def test_square_root_rows_carry_every_gram_of_the_copies():
    states, inputs, observations = frames()
    copies = symmetry_copies()
    statistics = copy_statistics(states, inputs, observations, copies)
    free, targets, pixels = square_root_rows(statistics)
    # independently: the Grams of the copies written out, on the kept pixels
    moved_states, moved_inputs, moved_frames = written_out(copies, states, inputs, observations)
    z = linear_features(moved_states[:, :-1].reshape(-1, 4), moved_inputs.reshape(-1, 1))
    t = moved_states[:, 1:].reshape(-1, 4)
    y = moved_frames[:, 1:].reshape(-1, HEIGHT * WIDTH)[:, statistics.kept].double() / 255
    rows, columns = torch.cat([free, targets, pixels], 1), torch.cat([z, t, y], 1)
    assert rows.shape[0] == columns.shape[1] < columns.shape[0]
    torch.testing.assert_close(rows.mT @ rows, columns.mT @ columns, rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("options", [
    dict(l1=1e-3),
    dict(l1=1e-3, max_norm=0.3),  # unconstrained: ||A - B K||_2 = 0.43
    dict(ridge=1e-2, max_norm=0.45, weight="lyapunov"),  # unconstrained: 0.60 in this metric
    dict(l1=1e-3, ridge=1e-3, solver="fista"),
], ids=["l1", "l1+ball", "ridge+weighted-ball", "fista"])
def test_iterative_fits_on_copies_equal_the_fits_on_the_copies_written_out(options):
    states, inputs, observations = frames(batch=6, horizon=10)
    copies = symmetry_copies()
    options = dict(options, tol=1e-9, max_iter=200000)
    if "max_norm" in options:
        options["gain"] = torch.tensor([[0.5, -1.0, 0.2, 0.1]], dtype=torch.float64)
    if options.get("weight") == "lyapunov":
        options["weight"] = torch.tensor([[2.0, 0.3, 0.0, 0.0], [0.3, 1.0, 0.1, 0.0], [0.0, 0.1, 1.5, 0.2],
                                          [0.0, 0.0, 0.2, 0.7]], dtype=torch.float64)
    on_statistics = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_statistics.fit(states, inputs, observations, copies=copies, **options)
    on_copies = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_copies.fit(*written_out(copies, states, inputs, observations), **options)
    report, reference = on_statistics.fit_report, on_copies.fit_report
    assert report.path == reference.path + " (square-root rows of the copies' statistics)"
    assert report.num_samples == reference.num_samples and report.kept_pixels == reference.kept_pixels
    assert report.converged and report.objective == pytest.approx(reference.objective, rel=1e-7)
    assert relative_difference(on_statistics, on_copies) < 1e-6
    if "max_norm" in options:  # the ball binds
        norm = report.spectral_norm if report.weighted_norm is None else report.weighted_norm
        assert norm == pytest.approx(options["max_norm"], rel=1e-6)


def test_a_singular_joint_gram_still_gives_the_fit_on_the_copies():
    states, inputs, observations = frames(batch=6, horizon=10)
    images = observations.reshape(6, 10, HEIGHT, WIDTH).clone()
    images[..., 3, 4] = images[..., 3, 5]  # two pixels that always move together: the Gram is singular
    observations = images.reshape(6, 10, -1)
    copies = symmetry_copies()
    statistics = copy_statistics(states, inputs, observations, copies)
    free, targets, pixels = square_root_rows(statistics)
    assert bool(torch.isfinite(pixels).all())
    options = dict(l1=1e-3, tol=1e-9, max_iter=200000)
    on_statistics = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_statistics.fit(states, inputs, observations, copies=copies, **options)
    on_copies = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_copies.fit(*written_out(copies, states, inputs, observations), **options)
    assert on_statistics.fit_report.objective == pytest.approx(on_copies.fit_report.objective, rel=1e-7)


def test_square_root_rows_of_an_exactly_singular_gram_take_a_tiny_jitter():
    from p2t_torch.copies import Statistics
    rows = torch.tensor([[1.0, 2.0, 1.0, 1.0], [0.0, 1.0, 3.0, 3.0], [2.0, 0.0, 1.0, 1.0]], dtype=torch.float64)
    z, t, y = rows[:, :1], rows[:, 1:2], rows[:, 2:]  # the two pixels are one column twice: J has rank 3 of 4
    statistics = Statistics(free_gram=z.mT @ z, free_pixels=z.mT @ y, free_targets=z.mT @ t, pixel_gram=y.mT @ y,
                            pixel_targets=y.mT @ t, targets_sq=float(t.square().sum()), num_samples=3,
                            kept=torch.ones(2, dtype=torch.bool), targets_gram=t.mT @ t)
    assert int(torch.linalg.cholesky_ex(rows.mT @ rows)[1]) > 0  # no plain factor
    free, targets, pixels = square_root_rows(statistics)
    rebuilt = torch.cat([free, targets, pixels], 1)
    torch.testing.assert_close(rebuilt.mT @ rebuilt, torch.cat([z, t, y], 1).mT @ torch.cat([z, t, y], 1),
                               rtol=0, atol=1e-12 * float((rows.mT @ rows).diagonal().max()))
    with pytest.raises(OptionError, match="targets_gram"):
        square_root_rows(dataclasses.replace(statistics, targets_gram=None))
    positions = torch.tensor([[0, 0], [0, 1]])
    with pytest.raises(OptionError, match="column sums"):
        marginalised_statistics(statistics, positions, [DropoutModel(0.1)])


@pytest.mark.parametrize("disturbances", [
    [NoiseModel(8.0)],
    [DropoutModel(0.2, value=40.0)],
    [DropoutModel(0.3, probability=0.5), NoiseModel(2.0)],
    [OcclusionModel(0.2, HEIGHT, WIDTH, value=128.0, probability=0.7)],
], ids=["noise", "dropout", "sometimes-dropout+noise", "occlusion"])
def test_robust_fits_on_statistics_equal_the_robust_fits_on_the_copies_written_out(disturbances):
    states, inputs, observations = frames()
    copies = symmetry_copies()
    on_statistics = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_statistics.fit(states, inputs, observations, ridge=1e-2, disturbances=disturbances, copies=copies)
    on_copies = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_copies.fit(*written_out(copies, states, inputs, observations), ridge=1e-2, disturbances=disturbances)
    assert relative_difference(on_statistics, on_copies) < 1e-8
    report, reference = on_statistics.fit_report, on_copies.fit_report
    assert report.path == "lstsq/sufficient-statistics"
    assert report.objective == pytest.approx(reference.objective, rel=1e-9)
    plain = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    plain.fit(states, inputs, observations, ridge=1e-2, copies=copies)
    assert relative_difference(on_statistics, plain) > 1e-3  # the disturbance changed the fit


def test_a_noise_model_on_copies_is_the_ridge_for_an_iterative_fit_too():
    states, inputs, observations = frames()
    copies = symmetry_copies()
    options = dict(l1=1e-3, ridge=1e-2, tol=1e-9, max_iter=200000)
    on_statistics = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_statistics.fit(states, inputs, observations, disturbances=[NoiseModel(8.0)], copies=copies, **options)
    on_copies = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    on_copies.fit(*written_out(copies, states, inputs, observations), disturbances=[NoiseModel(8.0)], **options)
    assert on_statistics.fit_report.objective == pytest.approx(on_copies.fit_report.objective, rel=1e-7)
    assert relative_difference(on_statistics, on_copies) < 1e-6


def koopman() -> KoopmanObserver:
    ranges = [(-3.0, 3.0), (-4.0, 4.0), (-3.0, 3.0), (-3.0, 3.0)]
    return KoopmanObserver(lifting=authors_lifting(ranges), obs_dim=HEIGHT * WIDTH, input_dim=1).double()


@pytest.mark.parametrize("ridge_dynamics", [1e-4, 1e-2])  # free, the random lifted features are near-singular
def test_the_koopman_fit_on_statistics_equals_the_fit_on_the_copies_written_out(ridge_dynamics):
    states, inputs, observations = frames(batch=6, horizon=10)
    # every transition twice, the second from another state (as relabelled copies share their frames)
    states = torch.cat([states, states + 0.1 * torch.randn_like(states)])
    inputs, observations = inputs.repeat(2, 1, 1), observations.repeat(2, 1, 1)
    copies = [move(shift, metres=0.05) for shift in (-2, -1, 0, 1, 2)]
    on_statistics = koopman().fit(states, inputs, observations, ridge=1e-2, ridge_dynamics=ridge_dynamics,
                                  copies=copies)
    on_copies = koopman().fit(*written_out(copies, states, inputs, observations), ridge=1e-2,
                              ridge_dynamics=ridge_dynamics)
    assert relative_difference(on_statistics, on_copies) < 1e-8
    report, reference = on_statistics.fit_report, on_copies.fit_report
    assert report.path == "lstsq/sufficient-statistics" and report.num_samples == reference.num_samples
    assert report.objective == pytest.approx(reference.objective, rel=1e-9)


def test_repeated_frames_enter_the_gram_once_with_their_count():
    _, _, observations = frames(batch=3, horizon=4)
    rows = observations.reshape(-1, HEIGHT * WIDTH)
    repeated = torch.cat([rows, rows[:5], rows[:2]])
    unique, frame_of, counts = distinct_frames(repeated)
    assert unique.shape[0] == rows.shape[0] and torch.equal(unique[frame_of], repeated)
    assert sorted(counts.tolist()) == [1] * (rows.shape[0] - 5) + [2] * 3 + [3] * 2
    values = unique.double() / 255
    expected = (repeated.double() / 255).mT @ (repeated.double() / 255)
    assert torch.allclose(weighted_pixel_gram(values, unique, counts), expected, rtol=1e-12, atol=1e-12)
    assert torch.allclose(weighted_pixel_gram(values, None, counts), expected, rtol=1e-12, atol=1e-12)


def test_the_folded_form_and_one_copy():
    states, inputs, observations = frames(seed=1)
    on_statistics = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH).double()
    on_statistics.fit(states, None, observations, ridge=1e-3, copies=[Copy.identity(HEIGHT * WIDTH, 4, 0)])
    plain = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH).double()
    plain.fit(states, None, observations, ridge=1e-3)
    assert relative_difference(on_statistics, plain) < 1e-8


def test_composition_applies_in_order():
    states, inputs, observations = frames(batch=1, horizon=2)
    both = mirror().then(move(1))
    assert torch.equal(both.images(observations), move(1).images(mirror().images(observations)))
    assert torch.allclose(both.states(states), move(1).states(mirror().states(states)))


def test_union_keeps_pixels_constant_in_each_copy_at_different_values():
    _, _, observations = frames()
    future = observations[:, 1:]
    lit, its_mirror = 0 * WIDTH + 2, 0 * WIDTH + 6
    alone = union_varying_pixels(future, [Copy.identity(HEIGHT * WIDTH, 4, 1)])
    assert not alone[lit] and not alone[its_mirror]
    union = union_varying_pixels(future, [Copy.identity(HEIGHT * WIDTH, 4, 1), mirror()])
    assert union[lit] and union[its_mirror]


def test_bad_copies_and_options_are_refused():
    states, inputs, observations = frames()
    observer = LinearObserver(state_dim=4, obs_dim=HEIGHT * WIDTH, input_dim=1).double()
    with pytest.raises(OptionError, match="closed form only"):
        observer.fit(states, inputs, observations, l1=1e-3, disturbances=[DropoutModel(0.1)], copies=[mirror()])
    with pytest.raises(OptionError, match="occlusion's 5x9 frame"):
        observer.fit(states, inputs, observations, disturbances=[OcclusionModel(0.1, 5, 9)], copies=[mirror()])
    with pytest.raises(OptionError, match="gain"):  # the ball on A - B K needs K, on copies as on samples
        observer.fit(states, inputs, observations, max_norm=0.9, copies=[mirror()])
    with pytest.raises(OptionError, match="solver"):
        observer.fit(states, inputs, observations, l1=1e-3, solver="newton", copies=[mirror()])
    with pytest.raises(OptionError, match="sequence of Copy"):
        observer.fit(states, inputs, observations, copies=mirror())
    with pytest.raises(OptionError, match="at least one copy"):
        copy_statistics(states, inputs, observations, [])
    with pytest.raises(ShapeError, match="each copy must map 54 pixels"):
        observer.fit(states, inputs, observations, copies=[Copy.identity(10, 4, 1)])
    with pytest.raises(OptionError, match="closed form only"):
        koopman().fit(states, inputs, observations, l1=1e-3, l1_dynamics=1e-3, copies=[mirror()])
    with pytest.raises(OptionError, match="ridge_dynamics"):
        koopman().fit(states, inputs, observations, ridge_dynamics=-1.0, copies=[mirror()])
    with pytest.raises(OptionError, match="indices in"):
        Copy(torch.tensor([0, 5]), torch.eye(1), torch.zeros(1), torch.eye(1))
    with pytest.raises(ShapeError, match="state_matrix"):
        Copy(torch.tensor([0, 1]), torch.eye(2), torch.zeros(3), torch.eye(1))


def test_a_copys_linear_features_are_the_plain_ones_through_its_affine_map():
    states, inputs, _ = frames()
    x, u = states[:, :-1].reshape(-1, 4), inputs.reshape(-1, 1)
    for copy in (mirror(), move(2), mirror().then(move(-1))):
        mapped = linear_features(x, u) @ affine_features_map(copy).mT
        torch.testing.assert_close(mapped, linear_features(copy.states(x), copy.inputs(u)), rtol=1e-15, atol=1e-15)


def test_weighted_code_sums_count_each_frame_as_often_as_it_was_seen():
    codes = torch.tensor([[255, 0, 7], [1, 2, 3], [250, 250, 250]], dtype=torch.uint8)
    counts = torch.tensor([2, 1, 3])
    expected = torch.tensor([2 * 255 + 1 + 3 * 250, 0 + 2 + 3 * 250, 2 * 7 + 3 + 3 * 250], dtype=torch.float64)
    assert torch.equal(weighted_code_sums(codes, counts), expected)
    assert torch.equal(weighted_code_sums(codes, torch.tensor([4, 4, 4])), 4 * codes.sum(0).double())
