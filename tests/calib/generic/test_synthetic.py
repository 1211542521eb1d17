"""Tests of calib.generic.synthetic (generators) and calib.generic.result (shared helpers)."""
import numpy as np
import pytest

from calib.errors import InputError
from calib.generic import synthetic as syn
from calib.generic.result import fit_tensor, point_ray_distances, points_to_ref, rays_from_points


def _line_distance(p, a, o, u):
    """Distance between the line (p, a) and the lines (o, u) (n, 3)."""
    n = np.cross(u, a)
    return np.abs(np.einsum("ni,ni->n", o - p, n)) / np.linalg.norm(n, axis=1)


@pytest.mark.parametrize("kind", ["central", "axial", "non-central"])
def test_random_camera_kinds(kind):
    rng = np.random.default_rng(1)
    cam = syn.random_camera(kind, 200, rng)
    assert cam.origins.shape == cam.directions.shape == (200, 3)
    assert np.allclose(np.linalg.norm(cam.directions, axis=1), 1)
    assert np.any(cam.directions[:, 2] < 0)  # wide field of view
    if kind == "central":
        assert np.allclose(cam.origins, cam.centre)
    elif kind == "axial":
        assert _line_distance(cam.axis_point, cam.axis_dir, cam.origins, cam.directions).max() < 1e-12
    else:
        assert np.linalg.svd(cam.origins - cam.origins.mean(0), compute_uv=False)[1] > 0.1


@pytest.mark.parametrize("planar", [False, True])
def test_correspondences_lie_on_rays(planar):
    # seed 2: mapped back to the camera frame, every object point lies on its ray, ahead of it
    rng = np.random.default_rng(2)
    cam = syn.random_camera("non-central", 50, rng, fov_deg=120 if planar else 240)
    poses = syn.random_poses(cam, 3, rng, planar=planar) if planar else [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, planar, rng)
    assert P.shape == (50, 3, 3)
    if planar:
        assert np.all(P[:, :, 2] == 0)
    for v, (R, t) in enumerate(poses):
        X = (P[:, v] - t) @ R  # R^T (x - t)
        w = X - cam.origins
        along = np.einsum("ni,ni->n", w, cam.directions)
        assert np.all(along > 0)
        assert np.linalg.norm(w - along[:, None] * cam.directions, axis=1).max() < 1e-12


def test_noise_level_and_plane():
    # seed 3: the added noise has the requested standard deviation (within 10 % for 3 x 2000
    # values per axis) and stays in the plane
    rng = np.random.default_rng(3)
    cam = syn.random_camera("central", 2000, rng, fov_deg=100)
    poses = syn.random_poses(cam, 3, rng, planar=True)
    clean = syn.correspondences(cam, poses, True, np.random.default_rng(4))
    noisy = syn.correspondences(cam, poses, True, np.random.default_rng(4), noise=0.002)
    diff = noisy - clean
    assert np.all(diff[:, :, 2] == 0)
    assert 0.0018 < diff[:, :, :2].std() < 0.0022


def test_2d_generators():
    rng = np.random.default_rng(5)
    cam = syn.random_camera_2d("non-central", 30, rng, fov_deg=100)
    poses = syn.random_poses_2d(cam, 3, rng, linear=True)
    P = syn.correspondences_2d(cam, poses, True, rng)
    assert P.shape == (30, 3, 2) and np.all(P[:, :, 1] == 0)
    for v, (R, t) in enumerate(poses):
        X = (P[:, v] - t) @ R
        w = X - cam.origins
        cross = w[:, 0] * cam.directions[:, 1] - w[:, 1] * cam.directions[:, 0]
        assert np.abs(cross).max() < 1e-12
        assert np.all(np.einsum("ni,ni->n", w, cam.directions) > 0)
    c = syn.random_camera_2d("central", 10, rng)
    assert np.allclose(c.origins, c.centre)
    with pytest.raises(InputError, match="axial"):
        syn.random_camera_2d("axial", 10, rng)


def test_stereo_pair_is_axial():
    rng = np.random.default_rng(6)
    cam, px, idx = syn.stereo_pair(40, rng)
    assert cam.kind == "axial" and px.shape == (40, 2) and sorted(set(idx)) == [0, 1]
    assert np.allclose(cam.origins[idx == 0], 0)
    assert _line_distance(cam.axis_point, cam.axis_dir, cam.origins, cam.directions).max() < 1e-12
    assert np.isclose(np.linalg.norm(cam.origins[idx == 1][0]), 0.2)


def test_catadioptric_axial_on_axis_noncentral_off_axis():
    # seed 7: on the mirror's axis the reflected rays all meet the axis; 2 cm off it they meet
    # neither the mirror's axis nor the line through pinhole and mirror centre (a sphere would)
    rng = np.random.default_rng(7)
    on = syn.misaligned_catadioptric(100, rng, offset=0.0, axial_ratio=0.6)
    assert on.kind == "axial"
    assert _line_distance(on.axis_point, on.axis_dir, on.origins, on.directions).max() < 1e-12
    off = syn.misaligned_catadioptric(100, rng, offset=0.02, axial_ratio=0.6)
    assert off.kind == "non-central"
    pin_axis = np.array([-0.02, 0.0, 0.15]) / np.hypot(0.02, 0.15)
    for p, a in ((np.array([0.02, 0, 0]), pin_axis), (np.zeros(3), np.array([0, 0, 1.0]))):
        assert np.median(_line_distance(p, a, off.origins, off.directions)) > 1e-4
    # the reflected rays start on the mirror (a = 5 cm, c = 3 cm, centre at z = 15 cm)
    q = (off.origins - [0, 0, 0.15]) / [0.05, 0.05, 0.03]
    assert np.allclose(np.linalg.norm(q, axis=1), 1)
    sphere = syn.misaligned_catadioptric(50, rng, offset=0.02)  # default: spherical mirror
    assert sphere.kind == "axial"
    assert _line_distance(sphere.axis_point, sphere.axis_dir, sphere.origins, sphere.directions).max() < 1e-12


def test_bad_generator_input():
    rng = np.random.default_rng(8)
    with pytest.raises(InputError, match="kind"):
        syn.random_camera("pinhole", 10, rng)
    cam = syn.random_camera("central", 10, rng)  # 240 deg: no plane meets every ray in front
    with pytest.raises(InputError, match="no plane pose"):
        syn.random_poses(cam, 1, rng, planar=True, max_tries=50)
    with pytest.raises(InputError, match=r"\(3, 3\)"):
        syn.correspondences(cam, [(np.eye(2), np.zeros(2))], False, rng)
    with pytest.raises(InputError, match="unit"):
        syn.RayCamera(np.zeros((2, 3)), np.ones((2, 3)), "central")
    with pytest.raises(InputError, match="do not meet"):
        syn.correspondences(cam, [(np.eye(3), np.array([0.0, 0, 1.0]))], True, rng)


def test_fit_tensor_exact_null_vector_and_scaling():
    # seed 9: a matrix with a known null vector, columns of very different scales
    rng = np.random.default_rng(9)
    c = rng.normal(size=6)
    c /= np.linalg.norm(c)
    A = rng.normal(size=(40, 6))
    A -= np.outer(A @ c, c)
    A *= np.array([1e-4, 1, 1e3, 1, 1, 1e-2])  # column scaling: the null vector is c / scales
    expect = c / np.array([1e-4, 1, 1e3, 1, 1, 1e-2])
    expect /= np.linalg.norm(expect)
    f = fit_tensor(A)
    assert f.null_dim == 1
    assert min(np.linalg.norm(f.coefficients - expect), np.linalg.norm(f.coefficients + expect)) < 1e-9
    assert f.residual < 1e-12 * np.abs(A).max()
    assert f.singular_values.shape == (6,) and np.all(np.diff(f.singular_values) <= 0)
    # fewer rows than columns: padded singular values, null space of the missing dimensions
    g = fit_tensor(A[:4])
    assert g.singular_values.shape == (6,) and g.null_dim == 2
    with pytest.raises(InputError, match=r"\(3,\)"):
        fit_tensor(np.zeros(3))
    with pytest.raises(InputError, match="non-finite"):
        fit_tensor(np.full((3, 3), np.nan))


def test_rays_from_points_and_frames():
    rng = np.random.default_rng(10)
    o = rng.normal(size=(5, 3))
    u = rng.normal(size=(5, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = o[:, None] + np.sort(rng.uniform(0, 2, (5, 4)), axis=1)[..., None] * u[:, None]
    oo, uu = rays_from_points(P)
    assert np.abs(uu - u).max() < 1e-12  # oriented from the first view's point to the last
    assert point_ray_distances(P, oo, uu).max() < 1e-12
    same = np.ones((2, 3, 3))
    assert np.isnan(rays_from_points(same)[1]).all()
    R = np.stack([np.eye(3), np.eye(3)])
    t = np.array([[0, 0, 0], [1.0, 2, 3]])
    X = rng.normal(size=(4, 2, 3))
    Xr = points_to_ref(X, R, t)
    assert np.allclose(Xr[:, 1], X[:, 1] - t[1])
    with pytest.raises(InputError, match=r"\(4, 2, 3\)"):
        points_to_ref(X, R[:1], t)


def test_calibration_errors_orientation():
    # seed 11: the truth scores zero; flipped ray directions score 180 deg oriented, 0 as lines
    from calib.generic.result import GenericCalibration
    rng = np.random.default_rng(11)
    cam = syn.random_camera("non-central", 10, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    R, t, o, u, _, _, _ = syn.truth_in_ref(cam, poses)
    res = GenericCalibration(ok=True, reason="", kind="non-central", R_obj_from_ref=R, t_obj_from_ref=t,
                             origins=o + 0.3 * u, directions=-u)
    e = syn.calibration_errors(res, cam, poses)
    assert e["rot_deg"] == 0 and e["trans"] == 0 and e["ray_offset"] < 1e-12
    assert abs(e["ray_deg"] - 180) < 1e-9
    assert syn.calibration_errors(res, cam, poses, oriented=False)["ray_deg"] < 1e-9
