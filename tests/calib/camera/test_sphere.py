"""Sphere camera model: cv2.omnidir agreement, analytic special cases, round trips, Jacobians."""
import cv2
import numpy as np
import pytest

from calib.camera import so3
from calib.camera.sphere import INTRINSIC_NAMES, SphereCamera, pose_jacobian, project_in_cam

SEED = 20261213


def _cam(**kw):
    base = dict(width=1000, height=800, xi=0.9, fx=300.0, fy=310.0, cx=500.0, cy=410.0)
    base.update(kw)
    return SphereCamera(**base)


def _points(n=2000, seed=SEED):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * rng.uniform(0.5, 5.0, size=(n, 1))


@pytest.mark.parametrize("dist", [dict(), dict(skew=0.7, k1=-0.12, k2=0.03, p1=1e-3, p2=-2e-3)])
def test_agrees_with_cv2_omnidir_including_points_behind(dist):
    cam = _cam(**dist)
    X = _points()
    rvec, tvec = np.array([[0.1, -0.2, 0.3]]), np.array([[0.1, 0.2, -0.1]])
    R = cv2.Rodrigues(rvec)[0]
    px, valid = cam.project_world(X, R, tvec[0])
    D = np.array([[cam.k1, cam.k2, cam.p1, cam.p2]])
    ref = cv2.omnidir.projectPoints(X.reshape(-1, 1, 3), rvec, tvec, cam.K, cam.xi, D)[0].reshape(-1, 2)
    behind = (X @ R.T + tvec)[:, 2] < 0
    sel = valid & cam.in_image(px, margin=500)
    assert (sel & behind).sum() > 100  # the comparison covers z < 0
    assert np.abs(px[sel] - ref[sel]).max() < 1e-9
    # far from the image the pixels are huge; agree relatively
    assert np.all(np.abs(px[valid] - ref[valid]) <= 1e-9 * np.maximum(1.0, np.abs(ref[valid])))


def test_pinhole_special_case_xi0():
    cam = _cam(xi=0.0)
    X = _points()
    px, valid = cam.project(X)
    front = X[:, 2] > 0
    np.testing.assert_array_equal(valid, front)
    expected = np.c_[cam.fx * X[:, 0] / X[:, 2] + cam.cx, cam.fy * X[:, 1] / X[:, 2] + cam.cy]
    np.testing.assert_allclose(px[front], expected[front], rtol=1e-12, atol=1e-9)


def test_paracatadioptric_special_case_xi1():
    cam = _cam(xi=1.0)
    X = _points()
    px, valid = cam.project(X)
    n = np.linalg.norm(X, axis=1)
    # m = x / (z + |x|): the whole sphere but the point straight behind is visible.
    np.testing.assert_array_equal(valid, X[:, 2] + n > 1e-9 * n)
    expected = np.c_[cam.fx * X[:, 0] / (X[:, 2] + n) + cam.cx, cam.fy * X[:, 1] / (X[:, 2] + n) + cam.cy]
    np.testing.assert_allclose(px, expected, rtol=1e-12)
    assert (valid & (X[:, 2] < 0)).mean() > 0.4


def test_validity_on_the_ray_not_z():
    cam = _cam(xi=0.5)
    s = np.array([[np.sqrt(1 - 0.4**2), 0, -0.4], [np.sqrt(1 - 0.6**2), 0, -0.6]])  # s_z > -xi and < -xi
    _, valid = cam.project(s * 3.0)
    np.testing.assert_array_equal(valid, [True, False])


def test_both_image_points():
    cam = _cam(xi=0.8)
    X = _points(50)
    qp, vp, qm, vm = cam.project_both(X)
    np.testing.assert_allclose(qp, cam.project(X)[0])
    np.testing.assert_allclose(qm, cam.project(-X)[0])
    # q+ and q- and the principal point are collinear (same azimuth, opposite sides)
    a, b = qp - [cam.cx, cam.cy], qm - [cam.cx, cam.cy]
    both = vp & vm
    assert both.sum() > 10
    cross = a[:, 0] * b[:, 1] * cam.fx / cam.fy - a[:, 1] * b[:, 0] * cam.fx / cam.fy
    assert np.abs(cross[both]).max() < 1e-6 * np.abs(a[both]).max() * np.abs(b[both]).max()


@pytest.mark.parametrize("kw", [dict(), dict(xi=0.0), dict(xi=1.0), dict(k1=-0.2, k2=0.05, p1=2e-3, p2=-1e-3),
                                dict(tilt_x=0.02, tilt_y=-0.03, k1=-0.05), dict(skew=1.5, xi=1.3)])
def test_unproject_round_trip_full_grid(kw):
    cam = _cam(**kw)
    u, v = np.meshgrid(np.arange(0, cam.width, 7.0), np.arange(0, cam.height, 7.0))
    px = np.c_[u.ravel(), v.ravel()]
    px = np.vstack([px, [[cam.cx, cam.cy], [cam.cx + 1e-6, cam.cy - 1e-6], [cam.cx + 0.3, cam.cy + 0.2]]])
    rays, ok = cam.unproject(px)
    assert ok[-3:].all() and ok.mean() > 0.5
    np.testing.assert_allclose(np.linalg.norm(rays[ok], axis=1), 1.0, atol=1e-12)
    back, valid = cam.project(rays[ok])
    assert valid.all()
    assert np.abs(back - px[ok]).max() < 1e-6
    if kw.get("xi", 0.9) == 0.0:
        assert (rays[ok, 2] > 0).all()


def test_unproject_matches_analytic_xi1():
    cam = _cam(xi=1.0, fy=300.0)
    px = np.array([[cam.cx + 300.0, cam.cy]])  # m = 1: x / (z + 1) = 1 with |s| = 1 -> s = (1, 0, 0)
    rays, ok = cam.unproject(px)
    assert ok.all()
    np.testing.assert_allclose(rays[0], [1.0, 0.0, 0.0], atol=1e-12)


def _num_jac(f, x, eps=1e-6):
    cols = []
    for k in range(len(x)):
        d = np.zeros(len(x))
        d[k] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("antipode", [False, True])
def test_jacobians_against_finite_differences(antipode):
    cam = _cam(skew=0.4, k1=-0.1, k2=0.02, p1=1e-3, p2=-2e-3, tilt_x=0.02, tilt_y=-0.03)
    X = _points(300)
    pr = project_in_cam(cam.params, X, antipode=antipode, with_jacobians=True)
    sel = pr.valid & cam.in_image(pr.pixels, margin=300)
    behind = X[:, 2] < 0
    assert (sel & behind).sum() > 20 and (sel & ~behind).sum() > 20
    for i in np.flatnonzero(sel)[:60]:
        Jx = _num_jac(lambda x: project_in_cam(cam.params, x[None], antipode=antipode).pixels[0], X[i])
        Jp = _num_jac(lambda p: project_in_cam(p, X[i][None], antipode=antipode).pixels[0], cam.params)
        np.testing.assert_allclose(pr.d_point[i], Jx, rtol=1e-5, atol=1e-5 * np.abs(Jx).max())
        np.testing.assert_allclose(pr.d_intrinsics[i], Jp, rtol=1e-5, atol=1e-5 * np.abs(Jp).max())


def test_pose_jacobian_left_perturbation():
    cam = _cam()
    rng = np.random.default_rng(SEED)
    R, t = so3.exp(rng.normal(size=3) * 0.5), rng.normal(size=3)
    Xw = _points(40)
    xc = Xw @ R.T + t
    pr = cam.project_jacobians(xc)
    J = pose_jacobian(xc, pr.d_point)

    def f(delta):
        return cam.project_world(Xw, so3.exp(delta[:3]) @ R, so3.exp(delta[:3]) @ t + delta[3:])[0]

    Jn = _num_jac(f, np.zeros(6))
    ok = pr.valid & cam.in_image(pr.pixels, margin=300)
    np.testing.assert_allclose(J[ok], Jn[ok], rtol=1e-5, atol=1e-4)


def test_batch_shapes_and_errors():
    cam = _cam()
    px, valid = cam.project(np.zeros((0, 3)))
    assert px.shape == (0, 2) and valid.shape == (0,)
    pr = cam.project_jacobians(_points(5))
    assert pr.d_point.shape == (5, 2, 3) and pr.d_intrinsics.shape == (5, 2, len(INTRINSIC_NAMES))
    with pytest.raises(ValueError, match=r"\(N, 3\).*\(4, 2\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        cam.unproject(np.zeros(3))
    _, valid = cam.project(np.array([[0.0, 0.0, 0.0], [np.nan, 0, 1]]))
    assert not valid.any()
    with pytest.raises(ValueError, match="image size"):
        _cam(width=0)
    with pytest.raises(ValueError):
        _cam(fx=-1.0)


def test_params_round_trip():
    cam = _cam(k1=0.1, tilt_y=0.01)
    assert SphereCamera.from_params(cam.params, cam.width, cam.height) == cam
