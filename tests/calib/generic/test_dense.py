"""calib.generic.dense: board interpolation over detected corners, dense correspondences, and the
named synthetic cameras (seeded)."""
import numpy as np
import pytest

from calib.camera import SphereCamera
from calib.errors import InputError
from calib.generic.dense import (
    SYNTHETIC_CAMERAS,
    DenseOptions,
    choose_views,
    dense_correspondences,
    interpolate_board,
    synthetic_correspondences,
)
from calib.generic.result import point_ray_distances
from calib.generic.synthetic import truth_in_ref
from scipy.spatial.transform import Rotation


def _board(cols=9, rows=7, sq=0.03):
    u, v = np.meshgrid(np.arange(cols) * sq, np.arange(rows) * sq)
    return np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1)


def _view(cam, R, t, board):
    px, ok = cam.project(board @ R.T + t)
    return px[ok], board[ok]


def _truth(cam, R, t, q):
    """Board points (Z = 0, board frame) seen at pixels q: ray-plane intersection."""
    rays, ok = cam.unproject(q)
    Rb = R.T                     # board_from_cam
    o = -Rb @ t
    d = rays @ Rb.T
    lam = -o[2] / d[:, 2]
    return o + lam[:, None] * d


def test_interpolation_exact_for_pinhole_and_close_for_fisheye():
    board = _board()
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    t = np.array([-0.12, -0.09, 0.5])
    rng = np.random.default_rng(5)
    pin = SphereCamera(width=640, height=480, xi=0.0, fx=400, fy=400, cx=320, cy=240)
    px, X = _view(pin, R, t, board)
    q = rng.uniform(px.min(0), px.max(0), (300, 2))
    Y, ok = interpolate_board(px, X, q)
    assert 100 < ok.sum() < 300  # the board's projection is not a rectangle: some fall outside
    err = np.linalg.norm(Y[ok] - _truth(pin, R, t, q[ok]), axis=1)
    assert err.max() < 1e-9
    Yb, okb = interpolate_board(px, X, q, options=DenseOptions(method="barycentric"))
    eb = np.linalg.norm(Yb[okb] - _truth(pin, R, t, q[okb]), axis=1)
    assert 1e-6 < eb.max() < 1e-3   # affine within a triangle: not exact under perspective
    fish = SphereCamera(width=640, height=480, xi=0.9, fx=250, fy=250, cx=320, cy=240)
    px, X = _view(fish, R, t, board)
    q = rng.uniform(px.min(0), px.max(0), (300, 2))
    Y, ok = interpolate_board(px, X, q)
    e = np.linalg.norm(Y[ok] - _truth(fish, R, t, q[ok]), axis=1)
    assert ok.sum() > 100 and 1e-9 < np.median(e) < 1e-4


def test_holes_are_not_interpolated():
    board = _board()
    pin = SphereCamera(width=640, height=480, xi=0.0, fx=400, fy=400, cx=320, cy=240)
    R, t = np.eye(3), np.array([-0.12, -0.09, 0.5])
    px, X = _view(pin, R, t, board)
    hole = np.linalg.norm(X[:, :2] - [0.12, 0.09], axis=1) < 0.05  # drop the central corners
    q = pin.project(np.array([[0.12, 0.09, 0.0]]) + t)[0]
    Y, ok = interpolate_board(px[~hole], X[~hole], q)
    assert not ok[0]
    Y, ok = interpolate_board(px, X, q)
    assert ok[0] and np.allclose(Y[0], [0.12, 0.09, 0.0], atol=1e-9)


def test_dense_correspondences_and_choose_views():
    board = _board(11, 9, 0.04)
    pin = SphereCamera(width=640, height=480, xi=0.0, fx=300, fy=300, cx=320, cy=240)
    rng = np.random.default_rng(6)
    views, poses = [], []
    for k in range(4):
        R = Rotation.from_rotvec(rng.normal(scale=0.25, size=3)).as_matrix()
        t = np.array([-0.2, -0.16, 0.55]) + rng.normal(scale=0.03, size=3)
        if k == 3:
            t = t + [0.6, 0, 0]  # far to the side: little overlap
        px, X = _view(pin, R, t, board)
        views.append((px, X, None))
        poses.append((R, t))
    d = dense_correspondences(views, 640, 480, DenseOptions(step=16))
    assert sorted(d.views) == [0, 1, 2]
    assert d.points.shape == (len(d.pixels), 3, 3) and len(d.pixels) >= 30
    for j, v in enumerate(d.views):
        R, t = poses[v]
        assert np.abs(d.points[:, j] - _truth(pin, R, t, d.pixels)).max() < 1e-8
    with pytest.raises(InputError, match="only"):
        dense_correspondences(views, 640, 480, DenseOptions(step=16, views=(0, 1, 3), min_samples=10 ** 6))
    cov = np.array([[1, 1, 0, 0], [1, 1, 1, 0], [0, 1, 1, 1], [1, 1, 1, 1]], bool)
    assert choose_views(cov, 3) == (1, 2, 3) or sorted(choose_views(cov, 3)) in ([0, 1, 3], [1, 2, 3])
    with pytest.raises(InputError):
        choose_views(cov[:2], 3)


@pytest.mark.parametrize("name", sorted(SYNTHETIC_CAMERAS))
@pytest.mark.parametrize("planar", [False, True])
def test_synthetic_correspondences_exact(name, planar):
    rng = np.random.default_rng(7)
    P, cam, poses = synthetic_correspondences(name, 40, 3, rng, planar=planar)
    assert P.shape == (40, 3, 3) and cam.kind == SYNTHETIC_CAMERAS[name][0]
    if planar:
        assert np.all(P[:, :, 2] == 0)
    R, t, o, u, *_ = truth_in_ref(cam, poses)
    Pr = np.einsum("vji,nvj->nvi", R, P - t[None])
    assert point_ray_distances(Pr, o, u).max() < 1e-9
    spread = np.ptp(cam.origins, axis=0).max()
    assert (spread == 0) if cam.kind == "central" else (spread > 0.01)
