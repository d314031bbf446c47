"""dlqr / dlqe against python-control (an independent implementation), in python-control's call styles."""

import math

import control
import numpy as np
import pytest
import torch

from p2t_torch.control import KalmanFilter, dlqe, dlqr
from p2t_torch.errors import NonFiniteError, OptionError, ShapeError

DT = 0.1
DOUBLE_INTEGRATOR = (np.array([[1.0, DT], [0.0, 1.0]]), np.array([[0.5 * DT * DT], [DT]]))
# A cart-pole linearised at upright (60 Hz, pole mass 0.1, cart 1, pole length 0.5), rounded.
CARTPOLE = (np.array([[1, 0.0167, -0.0002, 0], [0, 1, -0.0245, -0.0002], [0, 0, 1.0046, 0.0167],
                      [0, 0, 0.5515, 1.0046]]), np.array([[0.0001], [0.0167], [-0.0003], [-0.0334]]))


@pytest.mark.parametrize("system", ["scalar", "double-integrator", "cartpole"])
def test_dlqr_matches_python_control_with_numpy_and_a_scalar_r(system):
    a, b = {"scalar": (np.array([[1.2]]), np.array([[0.5]])), "double-integrator": DOUBLE_INTEGRATOR,
            "cartpole": CARTPOLE}[system]
    q = np.eye(a.shape[0])
    k, s, e = dlqr(a, b, q, 0.1)  # numpy arrays and a scalar R, as python-control takes them
    k_ref, s_ref, e_ref = control.dlqr(a, b, q, 0.1)
    np.testing.assert_allclose(np.asarray(k), k_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(s), s_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(np.asarray(e)), np.sort_complex(e_ref), rtol=1e-9, atol=1e-12)
    assert torch.equal(dlqr(a, b, q, 0.1)[0], k) and len(dlqr(a, b, q, 0.1)) == 3


def test_dlqr_cross_weight_matches_python_control():
    a, b = CARTPOLE
    q, r, n = np.eye(4), np.array([[0.5]]), np.array([[0.1], [0.0], [0.05], [0.0]])
    k, s, _ = dlqr(a, b, q, r, n)
    k_ref, s_ref, _ = control.dlqr(a, b, q, r, n)
    np.testing.assert_allclose(k.numpy(), k_ref, rtol=1e-9)
    np.testing.assert_allclose(s.numpy(), s_ref, rtol=1e-9)
    with pytest.raises(OptionError, match=r"N: \[\[Q, N\], \[N\^T, R\]\] is not positive semi-definite"):
        dlqr(a, b, q, r, 10 * np.ones((4, 1)))


@pytest.mark.parametrize("system", ["scalar", "double-integrator", "cartpole"])
def test_dlqe_python_control_form_unpacks_as_python_control(system):
    a, g = {"scalar": (np.array([[0.9]]), np.array([[1.0]])), "double-integrator": DOUBLE_INTEGRATOR,
            "cartpole": CARTPOLE}[system]
    c = np.eye(a.shape[0])[:1] if system != "cartpole" else np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    qn, rn = 0.5, np.eye(c.shape[0]) * 0.01
    gain, p, e = dlqe(a, g, c, qn, rn)
    gain_ref, p_ref, e_ref = control.dlqe(a, g, c, qn, rn)
    np.testing.assert_allclose(gain.numpy(), gain_ref, rtol=1e-8, atol=1e-12)  # python-control's L: the predictor gain
    np.testing.assert_allclose(p.numpy(), p_ref, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(e.numpy()), np.sort_complex(e_ref), rtol=1e-8, atol=1e-12)
    # The same filter in this library's own form, W = G QN G^T.
    same = dlqe(a, c, g * qn @ g.T, rn)
    torch.testing.assert_close(same.predictor_gain, gain)
    torch.testing.assert_close(same.predictor_gain, torch.from_numpy(a) @ same.filter_gain)


def test_dlqe_errors_name_its_own_arguments():
    a, c, w, v = np.eye(2) * 0.9, np.array([[1.0, 0.0]]), np.eye(2), np.eye(1)
    bad_c = c.copy()
    bad_c[0, 1] = math.nan
    with pytest.raises(NonFiniteError, match="^C: 1 non-finite"):
        dlqe(a, bad_c, w, v)
    with pytest.raises(OptionError, match="^V: expected a positive definite matrix"):
        dlqe(a, c, w, 0.0)
    with pytest.raises(OptionError, match="^RN: expected a positive definite matrix"):
        dlqe(a, np.ones((2, 1)), c, 1.0, 0.0)
    with pytest.raises(ShapeError, match=r"^C: expected shape \(\.\.\., p, 2\) to match A, found \(1, 3\)"):
        dlqe(a, np.ones((1, 3)), w, v)
    with pytest.raises(ShapeError, match=r"^W: expected shape \(\.\.\., 2, 2\)"):
        dlqe(a, c, 1.0, v)
    with pytest.raises(OptionError, match=r"dlqe: expected dlqe\(A, C, W, V\) or dlqe\(A, G, C, QN, RN\)"):
        dlqe(a, c, w)
    with pytest.raises(ShapeError, match=r"^V: expected a tensor or numeric numpy array|^V: expected a torch"):
        dlqe(a, c, w, "0.1")
    with pytest.raises(ShapeError, match=r"^B: expected a matrix, found a 1-D array of shape \(2,\)"):
        dlqr(a, np.ones(2), w, 1.0)


def test_kalman_filter_checks_v_against_c_at_construction():
    a, b, c = np.eye(2) * 0.9, np.ones((2, 1)), np.array([[1.0, 0.0]])
    with pytest.raises(ShapeError, match=r"measurement_cov: expected shape \(1, 1\) to match C's 1 outputs"):
        KalmanFilter(a, b, c, np.eye(2), np.eye(2))
    kalman = KalmanFilter(a, b, c, np.eye(2), 0.1)  # numpy and a scalar V
    with pytest.raises(OptionError, match="u: no filter is running; call reset"):
        kalman.step(torch.zeros(1, 1), torch.zeros(1, 1))
    kalman.reset(np.zeros((3, 2)))
    with pytest.raises(ShapeError, match=r"y: expected shape \(3, 1\), found \(3, 2\)"):
        kalman.step(torch.zeros(3, 1, dtype=torch.float64), torch.zeros(3, 2))
    estimate = kalman.step(np.zeros((3, 1)), np.ones((3, 1)))
    assert estimate.shape == (3, 2) and estimate.dtype == torch.float64
