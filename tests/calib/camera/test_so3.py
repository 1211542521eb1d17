"""calib.camera.so3: the exponential maps against GTSAM's, batched against single rotations."""
import gtsam
import numpy as np
import pytest

from calib.camera import so3


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e-5, 1e-9, 0.0])
def test_se3_exp_is_gtsam_pose3_expmap(scale):
    # seed 1: tangent vectors from 1 rad down to 0, across the series threshold (1e-4)
    xi = np.random.default_rng(1).normal(size=(6, 6)) * scale
    R, t = so3.se3_exp(xi)
    assert R.shape == (6, 3, 3) and t.shape == (6, 3)
    for k in range(6):
        P = gtsam.Pose3.Expmap(xi[k])
        np.testing.assert_allclose(R[k], P.rotation().matrix(), rtol=0, atol=1e-15)  # rounding
        np.testing.assert_allclose(t[k], P.translation(), rtol=0, atol=1e-15 * max(1.0, np.abs(xi[k]).max()))


def test_batched_exp_and_left_jacobian_equal_the_single_ones():
    # seed 2: (N, 3) rotation vectors, one of them zero, one below each series threshold
    r = np.random.default_rng(2).normal(size=(5, 3))
    r[1] = 0.0
    r[2] *= 1e-9
    r[3] *= 1e-7
    E, J = so3.exp(r), so3.left_jacobian(r)
    assert E.shape == J.shape == (5, 3, 3)
    for k in range(5):
        assert np.array_equal(E[k], so3.exp(r[k])) and np.array_equal(J[k], so3.left_jacobian(r[k]))
        np.testing.assert_allclose(E[k], gtsam.Rot3.Expmap(r[k]).matrix(), rtol=0, atol=1e-15)
    # J_l is the SE(3) exponential's V: t = J_l(omega) v
    v = np.array([0.3, -0.2, 0.5])
    np.testing.assert_allclose(J[0] @ v, gtsam.Pose3.Expmap(np.r_[r[0], v]).translation(), rtol=0, atol=1e-15)
