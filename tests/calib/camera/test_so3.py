"""calib.camera.so3: the batched exponential map and left Jacobian against single rotations and GTSAM."""
import gtsam
import numpy as np

from calib.camera import so3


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
