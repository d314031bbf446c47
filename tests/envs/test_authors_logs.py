"""The authors' hardware log layout (as their Julia script reads it) imports snippet by snippet."""

import numpy as np
import pytest
from p2t.envs.authors_logs import import_authors_log

from p2t_torch.errors import DatasetError


def _log(path, frames=None, **changes):
    """A log of 50 steps whose every value names its column: states ``j + 1000 r``, controls ``100 + j``."""
    steps = 50
    columns = np.arange(steps)
    arrays = {"frames": (np.ones((3, 4, 1)) * columns).astype(np.uint8) if frames is None else frames,
              "est_states_encoder": columns[None] + 1000.0 * np.arange(4)[:, None],
              "controls_encoder": 100.0 + columns,
              "traj_snippet_start_indices": np.array([0, 20]), "traj_snippet_end_indices": np.array([15, 40])}
    arrays.update(changes)
    np.savez(path, **arrays)
    return path


def test_snippets_take_the_columns_the_authors_script_takes(tmp_path):
    demos = import_authors_log(_log(tmp_path / "log.npz"))
    # Julia's columns start + 3 .. end (1-based) are numpy's start + 2 .. end - 1: 13 and 18 steps, cut to 13
    assert demos.estimates.shape == (2, 13, 4) and demos.images.shape == (2, 13, 3, 4)
    np.testing.assert_array_equal(demos.estimates[0, :, 0], np.arange(2, 15))
    np.testing.assert_array_equal(demos.estimates[1, :, 3], 3000 + np.arange(22, 35))
    np.testing.assert_array_equal(demos.commanded[1, :, 0], 100 + np.arange(22, 34))  # one fewer than states
    assert (demos.images[1, 0] == 22).all() and (demos.images[0, -1] == 14).all()
    np.testing.assert_array_equal(demos.true_states, demos.estimates)  # no ground truth on hardware
    assert import_authors_log(tmp_path / "log.npz", horizon=5).estimates.shape == (2, 5, 4)


def test_thresholded_frames_read_as_black_and_white_codes(tmp_path):
    binary = np.zeros((3, 4, 50), dtype=bool)
    binary[0, 0] = True
    demos = import_authors_log(_log(tmp_path / "log.npz", frames=binary))
    assert demos.images.dtype == np.uint8 and set(np.unique(demos.images)) == {0, 255}


@pytest.mark.parametrize("changes,message", [
    ({"traj_snippet_end_indices": np.array([15])}, "as many snippet starts as ends"),
    ({"est_states_encoder": np.zeros((3, 50))}, r"est_states_encoder \(4, K\)"),
    ({"traj_snippet_end_indices": np.array([15, 60])}, "runs past the 50 recorded steps"),
    ({"frames": np.full((3, 4, 50), 300.0)}, "values up to 300"),
])
def test_a_log_that_does_not_fit_the_layout_is_named(tmp_path, changes, message):
    with pytest.raises(DatasetError, match=message):
        import_authors_log(_log(tmp_path / "log.npz", **changes))


def test_a_file_that_is_no_log(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        import_authors_log(tmp_path / "none.npz")
    np.savez(tmp_path / "other.npz", images=np.zeros(3))
    with pytest.raises(DatasetError, match=r"not an authors' hardware log: no \['frames'"):
        import_authors_log(tmp_path / "other.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readable .npz file"):
        import_authors_log(tmp_path / "bad.npz")
    with pytest.raises(DatasetError, match="horizon: every snippet needs 20 steps; the shortest has 13"):
        import_authors_log(_log(tmp_path / "log.npz"), horizon=20)
