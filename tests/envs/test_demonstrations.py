"""The demonstrations file: round trip, atomic writes, and clear errors for bad files."""

import os

import numpy as np
import pytest
from p2t.envs.demonstrations import Demonstrations

from p2t_torch.errors import DatasetError, NonFiniteError, OptionError, ShapeError


def _demos(batch=3, horizon=5, seed=0):
    rng = np.random.default_rng(seed)
    states, forces = (batch, horizon, 4), (batch, horizon - 1, 1)
    return Demonstrations(estimates=rng.normal(size=states), true_states=rng.normal(size=states),
                          commanded=rng.normal(size=forces), applied=rng.normal(size=forces),
                          saturated=rng.random((batch, horizon - 1)) > 0.5,
                          images=rng.integers(0, 256, size=(batch, horizon, 6, 8), dtype=np.uint8),
                          seeds=np.arange(batch), config={"rate": 60, "note": "test"})


def test_round_trip_is_exact(tmp_path):
    demos = _demos()
    path = demos.save(tmp_path / "demos.npz")
    loaded = Demonstrations.load(path)
    for name in ("estimates", "true_states", "commanded", "applied", "saturated", "images", "seeds"):
        assert np.array_equal(getattr(loaded, name), getattr(demos, name)), name
    assert loaded.config == demos.config
    assert loaded.observations().shape == (3, 5, 48) and float(loaded.observations().max()) <= 1.0
    codes = loaded.observation_codes()
    assert codes.shape == (3, 5, 48) and codes.dtype == np.uint8 and np.shares_memory(codes, loaded.images)
    np.testing.assert_array_equal(codes / np.float32(255), loaded.observations())
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary file was renamed away


def test_select_and_concatenate():
    demos = _demos()
    both = Demonstrations.concatenate([demos.select(slice(0, 1)), demos.select(slice(1, 3))])
    assert np.array_equal(both.images, demos.images) and len(both) == 3


def test_mirrored_flips_frames_and_negates_states_and_forces_without_touching_the_original():
    demos = _demos()
    before = demos.images.copy()
    mirror = demos.mirrored()
    np.testing.assert_array_equal(mirror.images, demos.images[..., ::-1])
    for name in ("estimates", "true_states", "commanded", "applied"):
        np.testing.assert_array_equal(getattr(mirror, name), -getattr(demos, name))
    np.testing.assert_array_equal(mirror.saturated, demos.saturated)
    np.testing.assert_array_equal(demos.images, before)
    assert mirror.images.flags.c_contiguous and not np.shares_memory(mirror.images, demos.images)
    assert mirror.config["mirrored"] and demos.config == {"rate": 60, "note": "test"}
    twice = mirror.mirrored()
    assert not twice.config["mirrored"]
    for name in ("estimates", "images", "commanded"):
        np.testing.assert_array_equal(getattr(twice, name), getattr(demos, name))


def _dark_edged(demos, margin=2):
    demos.images[..., :margin] = 0
    demos.images[..., -margin:] = 0
    return demos


def test_translated_shifts_frames_and_moves_x_only_without_touching_the_original():
    demos = _dark_edged(_demos())
    before = demos.images.copy()
    right = demos.translated(2, 0.05)
    np.testing.assert_array_equal(right.images[..., 2:], demos.images[..., :-2])
    assert not right.images[..., :2].any()
    for name in ("estimates", "true_states"):
        np.testing.assert_allclose(getattr(right, name)[..., 0], getattr(demos, name)[..., 0] + 0.1, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(getattr(right, name)[..., 1:], getattr(demos, name)[..., 1:])
    for name in ("commanded", "applied", "saturated", "seeds"):
        np.testing.assert_array_equal(getattr(right, name), getattr(demos, name))
    np.testing.assert_array_equal(demos.images, before)
    assert not np.shares_memory(right.images, demos.images)
    assert right.config["translated_px"] == 2 and "translated_px" not in demos.config
    back = right.translated(-2, 0.05)
    np.testing.assert_array_equal(back.images, demos.images)
    np.testing.assert_allclose(back.estimates, demos.estimates, rtol=0, atol=1e-15)
    assert back.config["translated_px"] == 0
    np.testing.assert_array_equal(demos.translated(0, 0.05).images, demos.images)


def test_translations_are_the_translated_sets_one_after_another():
    demos = _dark_edged(_demos())
    together = demos.translations([-2, 0, 1], 0.05)
    apart = Demonstrations.concatenate([demos.translated(s, 0.05) for s in (-2, 0, 1)])
    for name in ("estimates", "true_states", "commanded", "applied", "saturated", "images", "seeds"):
        np.testing.assert_array_equal(getattr(together, name), getattr(apart, name))
    assert together.config["translations_px"] == [-2, 0, 1]
    with pytest.raises(DatasetError, match="a shift of 3 would move lit pixels off the frame"):
        demos.translations([1, 3], 0.05)


def test_translated_refuses_to_push_lit_pixels_off_the_frame_and_bad_arguments():
    demos = _dark_edged(_demos(), margin=1)
    demos.translated(1, 0.05)
    demos.translated(-1, 0.05)
    with pytest.raises(DatasetError, match="a shift of 2 would move lit pixels off the frame"):
        demos.translated(2, 0.05)
    with pytest.raises(DatasetError, match="a shift of -2 would move lit pixels off the frame"):
        demos.translated(-2, 0.05)
    with pytest.raises(OptionError, match="pixels: expected a whole number of pixels, found 1.5"):
        demos.translated(1.5, 0.05)
    with pytest.raises(OptionError, match="pixels: a shift of 8 leaves nothing"):
        demos.translated(8, 0.05)
    for bad in (0.0, -0.1, float("nan"), "0.1"):
        with pytest.raises(OptionError, match="metres_per_pixel: expected a positive number"):
            demos.translated(1, bad)


def test_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(DatasetError, match="no such demonstrations file"):
        Demonstrations.load(tmp_path / "absent.npz")
    path = _demos().save(tmp_path / "demos.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        Demonstrations.load(truncated)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, something=np.zeros(3))
    with pytest.raises(DatasetError, match="not a p2t_torch demonstrations file"):
        Demonstrations.load(foreign)


def test_inconsistent_shapes_are_refused():
    demos = _demos()
    with pytest.raises(ShapeError, match=r"images: expected shape \(3, 5, None, None\)"):
        Demonstrations(**{**{k: getattr(demos, k) for k in ("estimates", "true_states", "commanded", "applied",
                                                            "saturated", "seeds")},
                          "images": demos.images[:, :4]})


def test_saved_files_get_the_usual_mode_not_mkstemps_0600(tmp_path):
    previous = os.umask(0o022)
    try:
        path = _demos().save(tmp_path / "demos.npz")
        assert path.stat().st_mode & 0o777 == 0o644
        path.chmod(0o640)
        _demos(seed=1).save(path)  # a rewrite keeps the mode the user chose
        assert path.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(previous)


def test_non_finite_estimates_are_refused_on_construction_and_on_load(tmp_path):
    demos = _demos()
    fields = {k: getattr(demos, k) for k in ("estimates", "true_states", "commanded", "applied", "saturated",
                                             "images", "seeds")}
    broken = fields["estimates"].copy()
    broken[1, 2, 0] = np.nan
    with pytest.raises(NonFiniteError, match="estimates: 1 non-finite"):
        Demonstrations(**{**fields, "estimates": broken})
    path = demos.save(tmp_path / "demos.npz")
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: archive[name] for name in archive.files}
    arrays["estimates"] = broken
    np.savez(path, **arrays)
    with pytest.raises(DatasetError, match="estimates: 1 non-finite"):
        Demonstrations.load(path)
