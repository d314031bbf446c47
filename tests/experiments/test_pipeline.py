"""Pipeline pieces by hand: the linear closed-loop analysis, seeds, config files."""

import numpy as np
import pytest
import torch
from p2t.envs.cartpole_model import CartPoleParameters, discrete_cartpole
from p2t.envs.demonstrations import Demonstrations
from p2t.envs.pixel_cartpole import PixelCartPoleConfig
from p2t.experiments.balance.config import ExperimentConfig
from p2t.experiments.balance.pipeline import linear_analysis, starts_and_seeds, teacher_gain

from p2t_torch import LinearObserver
from p2t_torch.control import linearize
from p2t_torch.errors import DatasetError, OptionError
from p2t_torch.saving import SavedObserver


def fake_demos(batch=3, horizon=6, height=4, width=5, seed=0):
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(batch, horizon, 4))
    return Demonstrations(estimates=states, true_states=states, commanded=rng.normal(size=(batch, horizon - 1, 1)),
                          applied=rng.normal(size=(batch, horizon - 1, 1)),
                          saturated=np.zeros((batch, horizon - 1), bool),
                          images=rng.integers(0, 256, size=(batch, horizon, height, width), dtype=np.uint8),
                          seeds=np.arange(batch))


def test_without_pixel_gains_the_loop_is_plant_and_observer_apart():
    env = PixelCartPoleConfig(height=4, width=5)
    gain = teacher_gain(env)
    observer = LinearObserver(state_dim=4, obs_dim=20, input_dim=1).double()
    with torch.no_grad():
        observer.A.copy_(0.5 * torch.eye(4, dtype=torch.float64))  # L stays 0
    student = SavedObserver(observer=observer, gain=gain, image_shape=(4, 5), info={"size": 3})
    analysis = linear_analysis(student, fake_demos(), env)
    a, b = linearize(discrete_cartpole(CartPoleParameters.dm_control(), env.dt, env.substeps),
                     torch.zeros(4, dtype=torch.float64), torch.zeros(1, dtype=torch.float64))
    plant = float(torch.linalg.eigvals(a).abs().max())
    internal = float(torch.linalg.eigvals(0.5 * torch.eye(4, dtype=torch.float64) - observer.B.detach() @ gain)
                     .abs().max())
    # block triangular: the plant's eigenvalues and the observer's own, the error dynamics are the plant's
    assert analysis["closed_loop_radius"] == pytest.approx(max(plant, internal), rel=1e-9)
    assert analysis["error_radius"] == pytest.approx(plant, rel=1e-9)
    assert plant > 1.0  # the upright cart-pole is unstable on its own


def test_starts_are_distinct_per_purpose_and_seeded():
    config = ExperimentConfig.preset("tiny")
    train, train_seeds = starts_and_seeds(config, "train", 5)
    test, test_seeds = starts_and_seeds(config, "test", 5)
    assert not np.array_equal(train, test) and not set(train_seeds) & set(test_seeds)
    np.testing.assert_array_equal(train, starts_and_seeds(config, "train", 5)[0])


def test_config_checks_and_yaml_round_trip(tmp_path):
    config = ExperimentConfig.preset("main")
    assert ExperimentConfig.load(config.save(tmp_path / "c.yaml")) == config
    with pytest.raises(OptionError, match="variants: unknown variant 'soft'"):
        ExperimentConfig(variants=["soft"])
    with pytest.raises(OptionError, match="form: unknown option 'half'"):
        ExperimentConfig(form="half")
    with pytest.raises(OptionError, match="preset: unknown preset 'huge'"):
        ExperimentConfig.preset("huge")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(OptionError, match="must hold a mapping"):
        ExperimentConfig.load(tmp_path / "list.yaml")


@pytest.mark.parametrize("form", ["folded", "unfolded"])
def test_fit_student_forms_and_constraint(form):
    from p2t.experiments.balance.pipeline import fit_student

    demos = fake_demos(batch=4, horizon=12)
    gain = teacher_gain(PixelCartPoleConfig(height=4, width=5))
    student = fit_student(demos, size=3, variant="spectral", l1=1e-3, ridge=1e-2, form=form, gain=gain)
    assert student.observer.folded == (form == "folded")
    assert student.info["spectral_norm"] <= 1.0 + 1e-6
    assert (student.policy().limit == 10.0) == (form == "unfolded")
    with pytest.raises(OptionError, match="5 trajectories requested, the data hold 4"):
        fit_student(demos, size=5, variant="none", l1=0.0, ridge=1e-2, form=form, gain=gain)


def test_a_mirrored_fit_is_equivariant_under_the_reflection():
    """On data closed under ``(x, u, y) -> (-x, -u, flipped y)`` the unique ridge fit maps a flipped image to the
    negated gain and has no offset: ``L Π = -L``, ``d = 0``."""
    from p2t.experiments.balance.pipeline import fit_student

    demos = fake_demos(batch=4, horizon=12)
    gain = teacher_gain(PixelCartPoleConfig(height=4, width=5))
    plain = fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain)
    mirrored = fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain,
                           mirror=True)
    flip = np.arange(20).reshape(4, 5)[:, ::-1].ravel()  # row-major pixel index of each flipped pixel
    for student, symmetric in ((plain, False), (mirrored, True)):
        L, d = student.observer.L.detach().numpy(), student.observer.d.detach().numpy()
        asymmetry = np.linalg.norm(L + L[:, flip]) / np.linalg.norm(L)
        assert (asymmetry < 1e-8) == symmetric and (np.abs(d).max() < 1e-8) == symmetric
    assert mirrored.info["mirror"] and mirrored.info["size"] == 3
    with pytest.raises(OptionError, match="mirror: expected True or False"):
        fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain, mirror="yes")
    with pytest.raises(OptionError, match="mirror: expected true or false"):
        ExperimentConfig(mirror=1)


def test_a_translated_fit_is_the_plain_fit_on_the_moved_demonstrations():
    from p2t.envs.pixel_cartpole import rail_metres_per_pixel
    from p2t.experiments.balance.pipeline import fit_student

    env = PixelCartPoleConfig(height=4, width=7)
    demos = fake_demos(batch=4, horizon=12, width=7)
    demos.images[..., :2] = demos.images[..., -2:] = 0  # the black background at the edges
    demos.config = {"env": env.to_dict()}
    gain = teacher_gain(env)
    pitch = rail_metres_per_pixel(env)
    assert pitch == pytest.approx(2 * 4.0 * np.tan(np.radians(22.5)) / 4, rel=1e-6)
    student = fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain,
                          mirror=True, translate=2)
    first = demos.select(range(3))
    first = Demonstrations.concatenate([first, first.mirrored()])
    moved = Demonstrations.concatenate([first.translated(s, pitch) for s in (-2, -1, 0, 1, 2)])
    by_hand = fit_student(moved, size=len(moved), variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain)
    for name in ("A", "B", "L", "d"):
        torch.testing.assert_close(getattr(student.observer, name), getattr(by_hand.observer, name))
    assert student.info["translate"] == 2 and student.info["size"] == 3
    # the closed form reads the copies' sufficient statistics; the moved set above is written out
    assert student.observer.fit_report.path == "lstsq/sufficient-statistics"
    assert by_hand.observer.fit_report.path == "lstsq"
    assert student.observer.fit_report.num_samples == by_hand.observer.fit_report.num_samples
    with pytest.raises(DatasetError, match="a shift of -3 would move lit pixels off the frame"):
        fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain, translate=3)
    for bad in (-1, 1.5, True):
        with pytest.raises(OptionError, match="translate: expected a whole number of pixels >= 0"):
            fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain, translate=bad)
    demos.config = {"env": env.replace(look="default").to_dict()}
    with pytest.raises(OptionError, match="translate: needs the clean look's black background"):
        fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain, translate=1)
    demos.config = {}
    with pytest.raises(OptionError, match="translate: the demonstrations do not record the camera"):
        fit_student(demos, size=3, variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain, translate=1)
    with pytest.raises(OptionError, match="translate: needs the clean look's black background, found look 'default'"):
        ExperimentConfig(translate=1, env=env.replace(look="default").to_dict())
    with pytest.raises(OptionError, match="translate"):
        ExperimentConfig(translate=-1)


@pytest.mark.parametrize("variant", ["spectral", "lyapunov"])
def test_constrained_l1_fits_on_moved_mirrors_read_the_statistics_and_match_the_copies_written_out(variant):
    from p2t.envs.pixel_cartpole import rail_metres_per_pixel
    from p2t.experiments.balance.pipeline import fit_student

    env = PixelCartPoleConfig(height=4, width=7)
    demos = fake_demos(batch=4, horizon=12, width=7)
    demos.images[..., :2] = demos.images[..., -2:] = 0
    demos.config = {"env": env.to_dict()}
    gain = teacher_gain(env)
    options = dict(variant=variant, l1=1e-3, ridge=1e-2, form="unfolded", gain=gain)
    student = fit_student(demos, size=3, mirror=True, translate=1, **options)
    first = demos.select(range(3))
    first = Demonstrations.concatenate([first, first.mirrored()])
    moved = Demonstrations.concatenate([first.translated(s, rail_metres_per_pixel(env)) for s in (-1, 0, 1)])
    by_hand = fit_student(moved, size=len(moved), **options)
    report, reference = student.observer.fit_report, by_hand.observer.fit_report
    assert report.path == reference.path + " (square-root rows of the copies' statistics)"
    assert report.num_samples == reference.num_samples
    assert report.objective == pytest.approx(reference.objective, rel=1e-6)
    assert student.info["spectral_radius"] == pytest.approx(by_hand.info["spectral_radius"], rel=1e-5)


def test_a_robust_fit_on_moved_mirrors_reads_the_statistics_and_matches_the_copies_written_out():
    from p2t.envs.pixel_cartpole import rail_metres_per_pixel
    from p2t.experiments.balance.pipeline import fit_student

    from p2t_torch.robust import NoiseModel, OcclusionModel

    env = PixelCartPoleConfig(height=4, width=7)
    demos = fake_demos(batch=4, horizon=12, width=7)
    demos.images[..., :2] = demos.images[..., -2:] = 0
    demos.config = {"env": env.to_dict()}
    gain = teacher_gain(env)
    options = dict(variant="none", l1=0.0, ridge=1e-2, form="unfolded", gain=gain,
                   disturbances=[OcclusionModel(0.2, 4, 7, probability=0.5), NoiseModel(4.0)])
    student = fit_student(demos, size=3, mirror=True, translate=1, **options)
    first = demos.select(range(3))
    first = Demonstrations.concatenate([first, first.mirrored()])
    moved = Demonstrations.concatenate([first.translated(s, rail_metres_per_pixel(env)) for s in (-1, 0, 1)])
    by_hand = fit_student(moved, size=len(moved), **options)
    assert student.observer.fit_report.path == "lstsq/sufficient-statistics"
    for name in ("A", "B", "L", "d"):
        torch.testing.assert_close(getattr(student.observer, name), getattr(by_hand.observer, name))


def test_the_report_says_which_copies_the_fits_saw():
    from p2t.experiments.balance.config import augmentation_note

    assert augmentation_note(ExperimentConfig()) == ""
    assert augmentation_note(ExperimentConfig(mirror=True)) == "; every fit on the demonstrations and their mirrors"
    assert augmentation_note(ExperimentConfig(mirror=True, translate=2)) == (
        "; every fit on the demonstrations and their mirrors and copies moved along the rail by up to ±2 px")
    assert augmentation_note(ExperimentConfig(translate=1), fits="both fits") == (
        "; both fits on the demonstrations and copies moved along the rail by up to ±1 px")


def test_demonstrations_of_another_teacher_are_refused(tmp_path):
    from p2t.experiments.balance.pipeline import load_training_data

    demos = fake_demos()
    demos.config = {"teacher": "lqg_teacher(excitation=1)"}
    demos.save(tmp_path / "train.npz")
    env = PixelCartPoleConfig(height=4, width=5, image_ops=()).to_dict()
    assert len(load_training_data(tmp_path / "train.npz", ExperimentConfig(env=env, excitation=1.0))) == 3
    with pytest.raises(DatasetError, match=r"demonstrated by lqg_teacher\(excitation=1\); this run's teacher is "
                                           r"lqg_teacher\(\)"):
        load_training_data(tmp_path / "train.npz", ExperimentConfig(env=env))


@pytest.mark.parametrize("device", ["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
def test_a_student_fitted_on_a_device_comes_back_to_the_cpu_as_the_cpus_fit(device, tmp_path):
    from p2t.envs.collect import collect
    from p2t.experiments.balance.pipeline import fit_student

    config = PixelCartPoleConfig(height=12, width=16)
    starts = np.array([[0.05, 0.04, 0.0, 0.0], [-0.1, -0.03, 0.1, 0.0], [0.0, 0.06, 0.0, -0.1]])
    demos = collect(tmp_path / "d.npz", starts, [1, 2, 3], horizon=30, config=config, progress=False)
    gain = teacher_gain(config)
    fits = [fit_student(demos, size=len(demos), variant="spectral", l1=0.0, ridge=1e-2, form="unfolded", gain=gain,
                        device=where) for where in dict.fromkeys(["cpu", device])]
    for name in "ABLd":
        value = getattr(fits[-1].observer, name)
        assert value.device.type == "cpu"
        torch.testing.assert_close(value, getattr(fits[0].observer, name), rtol=1e-6, atol=1e-8)
