"""Classic 3x4 DLT, used only as the xi = 0 initialisation of the calibration.

At xi = 0 the two image points of the sphere model coincide and the lifted system of eq. (15) has
a 12-dimensional null space (every sym(P3 (x) G) fits), so P_cata cannot be estimated there; the
pinhole DLT [q]_x P3 Q = 0 can. The calibration runs both and keeps the initialisation with the
lower reprojection error.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import rq

from calib.camera.sphere import SphereCamera
from calib.dlt.lifted_dlt import Decomposition, _similarity_normaliser


def estimate_pinhole(points_in_target: np.ndarray, pixels: np.ndarray, width: int, height: int) -> Decomposition:
    """P3 = K [R | t] from >= 6 correspondences (N, 3) / (N, 2), decomposed by RQ; xi = 0."""
    N3 = _similarity_normaliser(points_in_target)
    N2 = _similarity_normaliser(pixels)
    Q = np.hstack([points_in_target, np.ones((len(pixels), 1))]) @ N3.T
    q = np.hstack([pixels, np.ones((len(pixels), 1))]) @ N2.T
    zeros = np.zeros_like(Q)
    rows_u = np.hstack([Q * q[:, 2:3], zeros, -Q * q[:, 0:1]])
    rows_v = np.hstack([zeros, Q * q[:, 2:3], -Q * q[:, 1:2]])
    _, _, Vt = np.linalg.svd(np.vstack([rows_u, rows_v]), full_matrices=False)
    P = np.linalg.solve(N2, Vt[-1].reshape(3, 4) @ N3)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    K, R = rq(P[:, :3])
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    cam = SphereCamera(width=width, height=height, xi=0.0, fx=float(abs(K[0, 0])), fy=float(abs(K[1, 1])),
                       cx=float(K[0, 2]), cy=float(K[1, 2]))
    return Decomposition(cam, R, t)
