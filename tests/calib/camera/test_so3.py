"""calib.camera.so3: the exponential map and left Jacobian against GTSAM's Rot3 / Pose3 Expmap."""
import gtsam
import numpy as np

from calib.camera import so3


def test_exp_and_left_jacobian_match_gtsam():
    # seed 2: rotation vectors, one of them zero, one below each series threshold (1e-8, 1e-6)
    r = np.random.default_rng(2).normal(size=(5, 3))
    r[1] = 0.0
    r[2] *= 1e-9
    r[3] *= 1e-7
    v = np.array([0.3, -0.2, 0.5])
    for k in range(5):
        np.testing.assert_allclose(so3.exp(r[k]), gtsam.Rot3.Expmap(r[k]).matrix(), rtol=0, atol=1e-15)
        # J_l is the SE(3) exponential's V: t = J_l(omega) v
        np.testing.assert_allclose(so3.left_jacobian(r[k]) @ v, gtsam.Pose3.Expmap(np.r_[r[k], v]).translation(),
                                   rtol=0, atol=1e-15)
