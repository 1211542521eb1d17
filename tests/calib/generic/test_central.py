"""Tests of calib.generic.central (Ramalingam and Sturm 2017, Sect. 3) on synthetic data.

Truth comes from calib.generic.synthetic; errors are measured in the reference frame (view 0's
object frame) with synthetic.calibration_errors. Seeds are stated per test.
"""
import numpy as np
import pytest

from calib.camera import SphereCamera, angle_between_deg
from calib.errors import InputError
from calib.generic import synthetic as syn
from calib.generic.central import (
    CentralOptions,
    calibrate_central_2d,
    calibrate_central_3d,
    calibrate_central_planar,
    central_2d_rows,
    central_2d_tensor,
    central_3d_rows,
    central_3d_tensors,
    homography_rows,
)
from calib.generic.result import fit_tensor

EXACT_DEG = np.degrees(1e-8)  # 1e-8 rad


def _data_3d(seed, n=60, V=2, noise=0.0, kind="central"):
    rng = np.random.default_rng(seed)
    cam = syn.random_camera(kind, n, rng)
    poses = [syn.random_pose(rng) for _ in range(V)]
    return cam, poses, syn.correspondences(cam, poses, False, rng, noise)


def _data_2d(seed, n=40, V=2, noise=0.0, kind="central"):
    rng = np.random.default_rng(seed)
    cam = syn.random_camera_2d(kind, n, rng)
    poses = [syn.random_pose_2d(rng) for _ in range(V)]
    return cam, poses, syn.correspondences_2d(cam, poses, False, rng, noise)


def _data_planar(seed, n=60, V=3, noise=0.0, kind="central"):
    rng = np.random.default_rng(seed)
    cam = syn.random_camera(kind, n, rng, fov_deg=120.0)
    poses = syn.random_poses(cam, V, rng, planar=True)
    return cam, poses, syn.correspondences(cam, poses, True, rng, noise)


def _assert_exact(res, cam, poses):
    assert res.ok, res.reason
    e = syn.calibration_errors(res, cam, poses)
    assert e["rot_deg"] < EXACT_DEG
    assert e["trans"] < 1e-8
    assert e["ray_deg"] < EXACT_DEG
    assert e["centre"] < 1e-8
    assert np.allclose(res.R_obj_from_ref[0], np.eye(res.R_obj_from_ref.shape[1]))
    assert np.allclose(res.t_obj_from_ref[0], 0)
    assert res.rms_distance < 1e-10
    return e


# ----------------------------------------------------------------------------- tables

def test_table4_coefficients_vanish_on_true_motion():
    # seed 11: the rows of Table 4 times the true coupled variables are zero; a wrong centre is not
    cam, poses, P = _data_2d(11)
    R, t, _, _, c, _, _ = syn.truth_in_ref(cam, poses)
    Rr, tr = R[1].T, -R[1].T @ t[1]  # paper's R' = R_ref_from_obj
    A = central_2d_rows(P[:, 0], P[:, 1])
    assert np.abs(A @ central_2d_tensor(Rr, tr, c)).max() < 1e-13
    assert np.abs(A @ central_2d_tensor(Rr, tr, c + 0.01)).max() > 1e-4


def test_table5_coefficients_vanish_on_true_motion():
    # seed 12
    cam, poses, P = _data_3d(12)
    R, t, _, _, c, _, _ = syn.truth_in_ref(cam, poses)
    Rr, tr = R[1].T, -R[1].T @ t[1]
    AV, AW = central_3d_rows(P[:, 0], P[:, 1])
    Vt, Wt = central_3d_tensors(Rr, tr, c)
    assert np.abs(AV @ Vt).max() < 1e-13
    assert np.abs(AW @ Wt).max() < 1e-13
    Vb, Wb = central_3d_tensors(Rr, tr, c + 0.01)
    assert np.abs(AV @ Vb).max() > 1e-4


def test_table5_matches_sympy_minors():
    sp = pytest.importorskip("sympy")
    O = sp.symbols("O1:4")
    Q = sp.symbols("Q1:4")
    Qp = sp.symbols("q1:4")
    R = sp.Matrix(3, 3, lambda i, j: sp.Symbol(f"R{i}{j}"))
    t = sp.symbols("t1:4")
    X = [sum(R[i, j] * Qp[j] for j in range(3)) + t[i] for i in range(3)]
    M = sp.Matrix([[O[0], Q[0], X[0]], [O[1], Q[1], X[1]], [O[2], Q[2], X[2]], [1, 1, 1]])
    rng = np.random.default_rng(5)
    vals = rng.normal(size=(7, 3))
    subs = dict(zip(O, vals[0])) | dict(zip(Q, vals[1])) | dict(zip(Qp, vals[2])) | dict(zip(t, vals[3]))
    Rn = vals[4:7]
    subs |= {R[i, j]: Rn[i, j] for i in range(3) for j in range(3)}
    AV, AW = central_3d_rows(vals[1][None], vals[2][None])
    Vt, Wt = central_3d_tensors(Rn, vals[3], vals[0])
    for row, A, T in ((0, AV, Vt), (1, AW, Wt)):
        sub = M.copy()
        sub.row_del(row)
        assert float(sub.det().subs(subs)) == pytest.approx(float(A[0] @ T), abs=1e-12)


def test_homography_rows_vanish_on_true_homography():
    # seed 13: q_0 ~ H q_v with H = G_0^-1 G_v (docs/generic_central_planar.md)
    cam, poses, P = _data_planar(13)
    R, t, _, _, c, _, _ = syn.truth_in_ref(cam, poses)
    Rr, tr = R[1].T, -R[1].T @ t[1]
    G0 = np.array([[1.0, 0, -c[0]], [0, 1, -c[1]], [0, 0, -c[2]]])
    Gv = np.stack([Rr[:, 0], Rr[:, 1], tr - c], axis=1)
    H = np.linalg.solve(G0, Gv)
    A = homography_rows(P[:, 0, :2], P[:, 1, :2])
    assert np.abs(A @ H.ravel()).max() < 1e-12
    assert np.abs(A @ (H + 1e-3 * np.eye(3)).ravel()).max() > 1e-6


# ----------------------------------------------------------------------------- exact recovery

@pytest.mark.parametrize("seed", [1, 2, 3])
def test_central_2d_exact(seed):
    cam, poses, P = _data_2d(seed)
    res = calibrate_central_2d(P)
    _assert_exact(res, cam, poses)
    assert [f.null_dim for f in res.fits] == [1]
    assert len(res.fits[0].coefficients) == 7


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_central_3d_exact(seed):
    cam, poses, P = _data_3d(seed)
    res = calibrate_central_3d(P)
    _assert_exact(res, cam, poses)
    assert [f.null_dim for f in res.fits] == [1, 1]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_central_planar_exact(seed):
    cam, poses, P = _data_planar(seed)
    res = calibrate_central_planar(P)
    _assert_exact(res, cam, poses)
    assert [f.null_dim for f in res.fits] == [1, 1]


def test_central_planar_mirror_solution():
    # seed 4: centre_side=-1 gives the mirror image in the reference plane: same rays up to the
    # reflection Z -> -Z, same point-ray fit
    cam, poses, P = _data_planar(4)
    a = calibrate_central_planar(P)
    b = calibrate_central_planar(P, CentralOptions(centre_side=-1))
    assert a.ok and b.ok
    S = np.diag([1.0, 1.0, -1.0])
    assert np.allclose(b.centre, S @ a.centre, atol=1e-9)
    assert np.allclose(b.directions, a.directions @ S, atol=1e-9)
    assert b.rms_distance < 1e-10


def test_more_views_exact():
    # seeds 21-23: 4 views of each kind of object
    for seed, (data, algo) in zip((21, 22, 23), ((_data_2d, calibrate_central_2d),
                                                 (_data_3d, calibrate_central_3d),
                                                 (_data_planar, calibrate_central_planar))):
        cam, poses, P = data(seed, V=4)
        _assert_exact(algo(P), cam, poses)


def test_without_normalisation_still_exact_but_normalisation_helps_conditioning():
    # seed 31: object points 100 m from the object origin (badly scaled data)
    cam, poses, P = _data_3d(31)
    shifted_poses = [(R, t + 100.0) for R, t in poses]
    P = P + 100.0
    a = calibrate_central_3d(P)
    b = calibrate_central_3d(P, CentralOptions(normalise=False))
    ea = syn.calibration_errors(a, cam, shifted_poses)
    eb = syn.calibration_errors(b, cam, shifted_poses)
    assert ea["ray_deg"] < EXACT_DEG
    assert eb["ray_deg"] > ea["ray_deg"]


# ----------------------------------------------------------------------------- sphere camera

def _grid(cam, step):
    u, v = np.meshgrid(np.arange(10, cam.width - 10, step), np.arange(10, cam.height - 10, step))
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(float)


def test_sphere_camera_calibrated_back_3d():
    # seed 41: fisheye-like sphere camera (rays beyond 90 deg) -> generic -> central 3D algorithm
    from calib.generic.camera import GenericCamera
    cam = SphereCamera(width=640, height=480, xi=1.2, fx=250, fy=250, cx=320, cy=240, k1=-0.02, p1=1e-3)
    g = GenericCamera.from_sphere_camera(cam, _grid(cam, 40))
    assert np.any(g.directions[:, 2] < 0)
    rc = syn.RayCamera(g.origins, g.directions, "central", centre=np.zeros(3))
    rng = np.random.default_rng(41)
    poses = [syn.random_pose(rng) for _ in range(2)]
    res = calibrate_central_3d(syn.correspondences(rc, poses, False, rng))
    e = syn.calibration_errors(res, rc, poses)
    assert res.ok and np.radians(e["ray_deg"]) < 1e-6
    # the rays back in the camera frame equal the sphere model's rays at the sample pixels
    R0, t0 = poses[0]
    back = res.directions @ R0  # R_cam_from_ref = R0^T applied to row vectors
    rays, _ = cam.unproject(g.pixels)
    ang = np.radians(angle_between_deg(back, rays))
    assert ang.max() < 1e-6


def test_sphere_camera_calibrated_back_planar():
    # seed 42: pinhole with distortion, three plane views
    from calib.generic.camera import GenericCamera
    cam = SphereCamera(width=640, height=480, xi=0.0, fx=400, fy=400, cx=320, cy=240, k1=-0.1)
    g = GenericCamera.from_sphere_camera(cam, _grid(cam, 40))
    rc = syn.RayCamera(g.origins, g.directions, "central", centre=np.zeros(3))
    rng = np.random.default_rng(42)
    poses = syn.random_poses(rc, 3, rng, planar=True)
    res = calibrate_central_planar(syn.correspondences(rc, poses, True, rng))
    e = syn.calibration_errors(res, rc, poses)
    assert res.ok and np.radians(e["ray_deg"]) < 1e-6 and e["centre"] < 1e-6


# ----------------------------------------------------------------------------- noise

def _median_errors(data, algo, noise, seeds):
    errs = []
    for s in seeds:
        cam, poses, P = data(s, n=100, noise=noise)
        res = algo(P)
        assert res.ok, res.reason
        errs.append(syn.calibration_errors(res, cam, poses))
    return {k: float(np.median([e[k] for e in errs])) for k in errs[0]}


@pytest.mark.parametrize("data, algo", [(_data_2d, calibrate_central_2d),
                                        (_data_3d, calibrate_central_3d),
                                        (_data_planar, calibrate_central_planar)])
def test_noise_degrades_gracefully(data, algo):
    # seeds 100-104. First-order perturbation: the linear estimate's errors are proportional to the
    # noise while it is small, so a tenfold noise must give between 3x and 30x the error (growth,
    # and no blow-up). Absolute bound: a ray through the centre and points at depths 0.3-2 m off by
    # sigma is off by about sigma / depth rad; allowing a factor of 5 for the motion errors and
    # the algebraic (not geometric) estimate, the median ray error must stay below
    # 5 sigma / 0.3 m rad, and the translation error (metres) below 5 sigma.
    lo = _median_errors(data, algo, 1e-4, range(100, 105))
    hi = _median_errors(data, algo, 1e-3, range(100, 105))
    for key in ("rot_deg", "trans", "ray_deg_median"):
        assert 3.0 < hi[key] / lo[key] < 30.0, (key, lo[key], hi[key])
    for sigma, e in ((1e-4, lo), (1e-3, hi)):
        assert np.radians(e["ray_deg_median"]) < 5 * sigma / 0.3
        assert e["trans"] < 5 * sigma
        assert e["ray_deg_median"] > 0


# ----------------------------------------------------------------------------- wrong model

def test_noncentral_data_has_no_central_solution():
    # seed 51 (Table 6: a central algorithm on a non-central camera has no exact solution): the
    # smallest singular value is far from zero, whereas central data gives an exact null vector
    _, _, Pc = _data_3d(51)
    _, _, Pn = _data_3d(51, kind="non-central")
    fc = calibrate_central_3d(Pc).fits[0]
    fn = calibrate_central_3d(Pn).fits[0]
    assert fc.null_dim == 1 and fc.singular_values[-1] < 1e-12 * fc.singular_values[0]
    assert fn.null_dim == 0 and fn.singular_values[-1] > 1e-4 * fn.singular_values[0]


def test_table6_central_3d_algorithm_on_planar_data():
    # seed 53, Table 6 row C-3D: on a planar object the central 3D algorithm's 12-coefficient
    # tensors have a null space of dimension 7 for a central camera (7/12) and 6 for a
    # non-central one (6/12); the result is ok False with the fits for reading off r/n
    for kind, r in (("central", 7), ("non-central", 6)):
        _, _, P = _data_planar(53, kind=kind)
        res = calibrate_central_3d(P[:, :2])
        assert not res.ok and "not unique" in res.reason
        assert [(f.null_dim, f.n_coefficients) for f in res.fits] == [(r, 12), (r, 12)]


def test_max_rms_distance_rejects_a_noncentral_camera():
    # seed 52: the planar algorithm on a non-central camera (rays in a 0.2 m cube) gives no
    # exact fit; with max_rms_distance = 1 mm it says so instead of returning a wrong camera,
    # while the central camera passes at 1e-4 m noise
    _, _, Pn = _data_planar(52, kind="non-central")
    loose = calibrate_central_planar(Pn)
    assert loose.ok and loose.rms_distance > 1e-3
    strict = calibrate_central_planar(Pn, CentralOptions(max_rms_distance=1e-3))
    assert not strict.ok and "max_rms_distance" in strict.reason and strict.fits
    _, _, Pc = _data_planar(52, noise=1e-4)
    assert calibrate_central_planar(Pc, CentralOptions(max_rms_distance=1e-3)).ok


# ----------------------------------------------------------------------------- bad / degenerate

@pytest.mark.parametrize("algo, shape", [(calibrate_central_2d, (20, 2, 3)),
                                         (calibrate_central_2d, (20, 1, 2)),
                                         (calibrate_central_3d, (20, 2, 2)),
                                         (calibrate_central_3d, (20, 1, 3)),
                                         (calibrate_central_3d, (20, 2)),
                                         (calibrate_central_planar, (20, 2, 3)),
                                         (calibrate_central_planar, (20, 3, 2))])
def test_bad_shapes_raise(algo, shape):
    with pytest.raises(InputError, match=r"\("):
        algo(np.zeros(shape))


def test_non_finite_and_non_planar_raise():
    _, _, P = _data_3d(61)
    P[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        calibrate_central_3d(P)
    _, _, Pp = _data_planar(61)
    Pp[3, 1, 2] = 0.01
    with pytest.raises(InputError, match="Z = 0"):
        calibrate_central_planar(Pp)


def test_degenerate_inputs_return_not_ok():
    # too few samples
    _, _, P = _data_3d(71, n=8)
    r = calibrate_central_3d(P)
    assert not r.ok and "at least" in r.reason
    _, _, P2 = _data_2d(71, n=5)
    assert not calibrate_central_2d(P2).ok
    _, _, Pp = _data_planar(71, n=3)
    assert not calibrate_central_planar(Pp).ok
    # all object points identical
    for algo, shape in ((calibrate_central_3d, (30, 2, 3)), (calibrate_central_2d, (30, 2, 2))):
        r = algo(np.ones(shape))
        assert not r.ok and "not unique" in r.reason
        assert r.R_obj_from_ref.shape[0] == 0
    Pz = np.ones((30, 3, 3))
    Pz[:, :, 2] = 0
    r = calibrate_central_planar(Pz)
    assert not r.ok and r.reason


def test_parallel_planes_degenerate():
    # seed 81: three views of planes all parallel to the first (pure translations): the centre's
    # equations are singular -> ok False, not a wrong answer
    rng = np.random.default_rng(81)
    cam = syn.random_camera("central", 60, rng, fov_deg=100.0)
    R0, t0 = syn.random_pose(rng, max_tilt_deg=0.0)
    poses = [(R0, t0), (R0, t0 + np.array([0.1, 0.0, 0.2])), (R0, t0 + np.array([0.0, -0.1, -0.3]))]
    P = syn.correspondences(cam, poses, True, rng)
    r = calibrate_central_planar(P)
    assert not r.ok and "not determined" in r.reason


def test_fit_tensor_reports_rank_deficiency():
    # two independent null vectors -> null_dim 2
    rng = np.random.default_rng(91)
    N = np.linalg.qr(rng.normal(size=(7, 2)))[0]
    A = rng.normal(size=(30, 7))
    A = A - (A @ N) @ N.T
    f = fit_tensor(A)
    assert f.null_dim == 2
    assert np.abs(A @ f.coefficients).max() < 1e-12
    assert f.null_basis.shape == (7, 2)
