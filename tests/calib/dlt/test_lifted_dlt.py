"""P_cata composition, the lifted DLT, degeneracy detection and the closed-form decomposition."""
import numpy as np
import pytest

from calib.dlt import lifted_dlt as dlt
from calib.dlt import lifted
from calib.camera.sphere import SphereCamera
from calib.sim.three_planes import camera_pose, puig_target

SEED = 11


def _setup(xi, fx=360.0, fy=350.0, rotation=0.0):
    cam = SphereCamera(width=1000, height=1000, xi=xi, fx=fx, fy=fy, cx=500.0, cy=510.0)
    R, t = camera_pose(0.45, rotation, azimuth_deg=30, roll_deg=17)
    X, _ = puig_target()
    px, valid = cam.project_world(X, R, t)
    valid &= cam.in_image(px)
    return cam, R, t, X[valid], px[valid]


@pytest.mark.parametrize("xi", [0.96, 1.0, 0.5, 0.2])
def test_pcata_maps_points_to_their_dual_conic(xi):
    cam, R, t, X, px = _setup(xi)
    P = dlt.compose_pcata(cam, R, t)
    L = lifted.lifted_skew(np.c_[px, np.ones(len(px))])
    res = np.einsum("nij,jk,nk->ni", L, P, lifted.lift(np.c_[X, np.ones(len(X))]))
    assert np.abs(res).max() < 1e-9 * np.abs(P).max() * 1e6
    # (I6 T) of eq. 12 is the lifting of [I | -C]: compare with the printed T_6x4
    C = -R.T @ t
    tx, ty, tz = C
    T = np.array([[-2 * tx, 0, 0, tx * tx], [-ty, -tx, 0, tx * ty], [0, -2 * ty, 0, ty * ty],
                  [-tz, 0, -tx, tx * tz], [0, -tz, -ty, ty * tz], [0, 0, -2 * tz, tz * tz]])
    np.testing.assert_allclose(lifted.lift_matrix(np.c_[np.eye(3), -C]), np.c_[np.eye(6), T], atol=1e-14)


@pytest.mark.parametrize("xi,rotation", [(0.96, 0.0), (1.0, 10.0), (0.5, 20.0), (0.75, 5.0)])
def test_noise_free_dlt_and_decomposition_recover_truth(xi, rotation):
    cam, R, t, X, px = _setup(xi, rotation=rotation)
    est = dlt.estimate_pcata(X, px)
    P_true = dlt.compose_pcata(cam, R, t)
    P_true /= np.linalg.norm(P_true)
    assert min(np.abs(est.P_cata - P_true).max(), np.abs(est.P_cata + P_true).max()) < 1e-8
    for sign in (1.0, -1.0):  # P_cata is known up to scale and sign
        d = dlt.decompose_pcata(sign * 3.7 * est.P_cata, 1000, 1000)
        c = d.camera
        np.testing.assert_allclose([c.xi, c.fx, c.fy, c.cx, c.cy], [xi, 360, 350, 500, 510], rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(d.R_cam_from_world, R, atol=1e-8)
        np.testing.assert_allclose(d.t_cam_from_world, t, atol=1e-8)


def test_mn_entries_corrected_erratum():
    """The corrected M entries of docs/conventions.md hold for a composed P_cata (R eliminated)."""
    xi, f, cx, cy = 0.8, 300.0, 420.0, 380.0
    cam = SphereCamera(width=1000, height=1000, xi=xi, fx=f, fy=f, cx=cx, cy=cy)
    P = dlt.compose_pcata(cam, *camera_pose(0.5, 15.0))
    Ps = P[:, :6]
    M = Ps @ np.linalg.inv(lifted.D_matrix(3)) @ Ps.T
    w = 2 * xi**4 + (1 - xi**2) ** 2
    lam = M[5, 5] / w
    np.testing.assert_allclose(M[0, 5], lam * (cx * cx * w - f * f * xi * xi), rtol=1e-10)
    np.testing.assert_allclose(M[3, 3], lam * (f * f / 2 + cx * cx * w), rtol=1e-10)
    np.testing.assert_allclose(M[3, 5], lam * cx * w, rtol=1e-10)
    np.testing.assert_allclose(M[4, 5], lam * cy * w, rtol=1e-10)


def test_one_and_two_planes_are_refused():
    X, labels = puig_target()
    with pytest.raises(dlt.DegenerateTargetError, match="one plane"):
        dlt.check_target_geometry(X[labels == "x0"])
    with pytest.raises(dlt.DegenerateTargetError, match="quadric"):
        dlt.check_target_geometry(X[labels != "z0"])
    rng = np.random.default_rng(SEED)
    s = rng.normal(size=(50, 3))
    with pytest.raises(dlt.DegenerateTargetError, match="quadric"):  # points on a sphere
        dlt.check_target_geometry(s / np.linalg.norm(s, axis=1, keepdims=True))
    dlt.check_target_geometry(X)  # three planes are fine


def test_too_few_points():
    cam, R, t, X, px = _setup(0.9)
    with pytest.raises(ValueError, match="at least 20"):
        dlt.estimate_pcata(X[:19], px[:19])
    with pytest.raises(ValueError, match="differ in length"):
        dlt.estimate_pcata(X[:30], px[:29])


def test_xi0_lifted_system_is_degenerate_and_pinhole_dlt_recovers():
    """At xi = 0 the lifted system has a 12-dimensional null space (sym(P3 (x) G) for any G)."""
    from calib.dlt.pinhole import estimate_pinhole

    sv = dlt.estimate_pcata(*_setup(0.5)[3:]).singular_values
    cam, R, t, X, px = _setup(0.0, fx=300, fy=300)
    sv0 = dlt.estimate_pcata(X, px).singular_values
    # the normal-equation solve resolves singular values to about 1e-8 of the largest
    assert sv0[11] < 1e-6 * sv0[-1] and sv0[12] > 1e-3 * sv0[-1]
    assert sv[0] < 1e-6 * sv[-1] and sv[1] > 1e-4 * sv[-1]  # while xi = 0.5 has a single null vector

    d = estimate_pinhole(X, px, 1000, 1000)
    np.testing.assert_allclose([d.camera.fx, d.camera.cx, d.camera.cy], [300, 500, 510], rtol=1e-8)
    np.testing.assert_allclose(d.R_cam_from_world, R, atol=1e-9)
