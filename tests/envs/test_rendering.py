"""The fast renderer: deterministic, sized right, sparse in the clean look, geometry consistent."""

import numpy as np
import pytest
from dm_control import suite
from p2t.envs.rendering import CartPoleRenderer, to_float

from p2t_torch.errors import OptionError


@pytest.fixture(scope="module")
def physics():
    return suite.load("cartpole", "balance").physics


def _frame(physics, renderer, position=0.0, angle=0.0):
    with physics.reset_context():
        physics.named.data.qpos["slider"] = position
        physics.named.data.qpos["hinge_1"] = angle
    return renderer.render(physics.data.ptr)


def test_deterministic_sized_and_sparse(physics):
    renderer = CartPoleRenderer(physics.model.ptr, height=30, width=40)
    first, second = _frame(physics, renderer), _frame(physics, renderer)
    assert first.shape == (30, 40) and first.dtype == np.uint8
    assert np.array_equal(first, second)
    assert 0.005 < float((first > 0).mean()) < 0.2  # sparse: a few percent of pixels light up
    assert int(first[0, 0]) == 0  # black background


def test_moving_the_cart_right_moves_the_bright_pixels_right(physics):
    renderer = CartPoleRenderer(physics.model.ptr, height=30, width=40)
    columns = np.arange(40)
    centroids = []
    for position in (-0.5, 0.0, 0.5):
        frame = _frame(physics, renderer, position).astype(float)
        centroids.append(float((frame.sum(0) * columns).sum() / frame.sum()))
    assert centroids[0] < centroids[1] < centroids[2]


def test_tilting_the_pole_right_moves_its_tip_right(physics):
    renderer = CartPoleRenderer(physics.model.ptr, height=60, width=80)
    upright, tilted = _frame(physics, renderer, 0.0, 0.0), _frame(physics, renderer, 0.0, 0.4)
    top_rows = slice(0, 25)  # above the cart: only the pole
    columns = np.arange(80)
    centroid = lambda f: float((f[top_rows].astype(float).sum(0) * columns).sum() / f[top_rows].sum())  # noqa: E731
    assert centroid(tilted) > centroid(upright) + 2


def test_the_fixed_camera_sees_the_mirrored_state_as_the_mirrored_frame(physics):
    """What ``Demonstrations.mirrored`` relies on, up to anti-aliasing (which is not exactly symmetric)."""
    renderer = CartPoleRenderer(physics.model.ptr)  # the paper's 125x160
    columns = np.arange(160)
    for position, angle in ((0.0, 0.0), (0.3, 0.2), (-0.4, 0.1)):
        frame = _frame(physics, renderer, position, angle).astype(float)
        mirror = _frame(physics, renderer, -position, -angle)[:, ::-1].astype(float)
        assert np.abs(frame - mirror).mean() < 0.5  # grey levels; the bodies alone are ~280 lit pixels
        centroid = lambda f: float((f.sum(0) * columns).sum() / f.sum())  # noqa: E731
        assert abs(centroid(frame) - centroid(mirror)) < 0.05
    shifted = _frame(physics, renderer, 0.02, 0.0)[:, ::-1].astype(float)  # 2 cm off: no longer the mirror
    assert np.abs(_frame(physics, renderer).astype(float) - shifted).mean() > 0.5


@pytest.mark.parametrize(("camera", "distance"), [("fixed", 4.0), ("close", 2.8)])
def test_metres_per_pixel_is_the_frustum_at_the_rails_depth(physics, camera, distance):
    """Pencil and paper: MuJoCo's 45° fovy at ``distance`` m spans ``2 distance tan(22.5°)`` over the rows."""
    renderer = CartPoleRenderer(physics.model.ptr, height=125, width=160, camera=camera)
    assert renderer.metres_per_pixel(physics.data.ptr) == pytest.approx(
        2 * distance * np.tan(np.radians(22.5)) / 125, rel=1e-6)


def test_the_fixed_camera_sees_a_move_along_the_rail_as_a_shift_of_the_frame(physics):
    """What ``Demonstrations.translated`` relies on, up to perspective on the bodies' sides."""
    renderer = CartPoleRenderer(physics.model.ptr)  # the paper's 125x160
    pitch = renderer.metres_per_pixel(physics.data.ptr)
    gaps = {}
    for scale in (1.0, 1.1):  # the right pitch, and one 10% off
        gaps[scale] = []
        for position, angle, pixels in ((0.0, 0.0, 2), (0.3, 0.2, -3), (-0.4, 0.1, 4)):
            frame = _frame(physics, renderer, position, angle).astype(float)
            moved = _frame(physics, renderer, position + scale * pixels * pitch, angle).astype(float)
            gaps[scale].append(np.abs(moved - np.roll(frame, pixels, axis=1)).mean())
    assert max(gaps[1.0]) < 0.1  # grey levels per pixel
    assert min(gaps[1.1]) > 2 * max(gaps[1.0])


def test_a_camera_not_square_on_to_the_rail_has_no_metres_per_pixel(physics):
    renderer = CartPoleRenderer(physics.model.ptr, height=30, width=40, camera="close")
    renderer._view.azimuth = 60.0  # looking at the rail obliquely
    with pytest.raises(OptionError, match="camera: 'close' is not square-on to the rail"):
        renderer.metres_per_pixel(physics.data.ptr)


def test_default_look_is_not_sparse_and_physics_model_is_untouched(physics):
    before = physics.model.geom_rgba.copy()
    clean = CartPoleRenderer(physics.model.ptr, height=30, width=40)
    default = CartPoleRenderer(physics.model.ptr, height=30, width=40, look="default")
    assert np.array_equal(physics.model.geom_rgba, before)
    assert float((_frame(physics, default) > 0).mean()) > float((_frame(physics, clean) > 0).mean())


def test_bad_options(physics):
    with pytest.raises(OptionError, match="follows the cart"):
        CartPoleRenderer(physics.model.ptr, camera="lookatcart")
    with pytest.raises(OptionError, match="no camera named 'side'"):
        CartPoleRenderer(physics.model.ptr, camera="side")
    with pytest.raises(OptionError, match=r"look: unknown option 'dark'"):
        CartPoleRenderer(physics.model.ptr, look="dark")
    with pytest.raises(OptionError, match="expected uint8"):
        to_float(np.zeros((2, 2), dtype=np.float64))
    assert to_float(np.array([[0, 255]], dtype=np.uint8)).tolist() == [[0.0, 1.0]]


def _bright_columns(frame):
    columns = np.flatnonzero(frame.max(axis=0) > 0)
    return int(columns.min()), int(columns.max())


def test_close_camera_sees_the_working_range_at_higher_resolution(physics):
    close = CartPoleRenderer(physics.model.ptr, height=125, width=160, camera="close")
    fixed = CartPoleRenderer(physics.model.ptr, height=125, width=160)
    for position in (-1.0, 1.0):  # cart and upright pole inside the frame, off its borders
        frame = _frame(physics, close, position)
        left, right = _bright_columns(frame)
        assert 0 < left and right < 159
        assert frame[0].max() == 0 and frame[-1].max() == 0
    left_c, right_c = _bright_columns(_frame(physics, close, 0.0))
    left_f, right_f = _bright_columns(_frame(physics, fixed, 0.0))
    assert right_c - left_c > 1.3 * (right_f - left_f)  # the cart spans more pixels
    centroid = lambda f: float((f.astype(float).sum(0) * np.arange(160)).sum() / f.sum())  # noqa: E731
    assert centroid(_frame(physics, close, -0.5)) < centroid(_frame(physics, close, 0.5))
    hanging = _frame(physics, close, 0.0, np.pi)  # swing-up start: the pole below the cart is visible too
    assert hanging[-3:].max() == 0 and hanging[100:115].max() > 0
