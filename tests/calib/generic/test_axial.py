"""Tests of calib.generic.axial (Ramalingam and Sturm 2017, Sects. 4, 5, 6; Table 6).

Synthetic data from calib.generic.synthetic; every test states its seed. The truth is expressed
in the reference frame (the first view's object frame) before comparing."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.errors import InputError
from calib.generic import synthetic as sy
from calib.generic.axial import (
    AxialOptions,
    PlueckerLine,
    _solve_signs_t3,
    axial_coefficient_matrix,
    axial_planar_two_view,
    axial_rank,
    axial_two_view,
    axis_frame,
    calibrate_axial,
    pluecker_matrix,
)

ROOT = Path(__file__).resolve().parents[3]


# --------------------------------------------------------------------------------------------
# helpers


def truth_motions(poses):
    """R_obj_from_ref (V, 3, 3), t_obj_from_ref (V, 3) with ref = the first view's object frame."""
    R0, t0 = poses[0]
    R = np.array([Rv @ R0.T for Rv, _ in poses])
    t = np.array([tv - Rv @ R0.T @ t0 for Rv, tv in poses])
    return R, t


def truth_axis_ref(cam, poses) -> PlueckerLine:
    R0, t0 = poses[0]
    return PlueckerLine.from_point_direction(cam.axis_point, cam.axis_dir).transformed(R0, t0)


def angle(a, b):
    """Angles (rad) between vectors a, b (..., 3), by atan2 (accurate near 0)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i->...", a, b))


def errors(cam, poses, res):
    """Errors of a GenericCalibration against the truth: max rotation angle (rad), max
    translation (m), max and median ray direction angle (rad), max distance of the estimated
    ray origins to the true rays (m), axis direction angle (rad, up to sign), distance of the
    estimated axis point to the true axis (m)."""
    Rt, tt = truth_motions(poses)
    R0, t0 = poses[0]
    rot = max(np.linalg.norm(Rotation.from_matrix(res.R_obj_from_ref[v] @ Rt[v].T).as_rotvec())
              for v in range(len(poses)))
    tr = float(np.abs(res.t_obj_from_ref - tt).max())
    d_true = cam.directions @ R0.T
    o_true = cam.origins @ R0.T + t0
    ang = angle(res.directions, d_true)
    od = float(np.linalg.norm(np.cross(res.origins - o_true, d_true), axis=1).max())
    ax = truth_axis_ref(cam, poses)
    axd = float(angle(res.axis_dir, ax.direction))
    axd = min(axd, np.pi - axd)
    axp = float(ax.distance(res.axis_point))
    return dict(rot=rot, t=tr, ray_max=float(ang.max()), ray_med=float(np.median(ang)),
                origin=od, axis_dir=axd, axis_point=axp)


def axial_data(seed, n=200, V=3, noise=0.0):
    rng = np.random.default_rng(seed)
    cam = sy.random_camera("axial", n, rng)
    poses = sy.random_poses(cam, V, rng, planar=False)
    P = sy.correspondences(cam, poses, False, rng, noise=noise)
    return cam, poses, P


# --------------------------------------------------------------------------------------------
# 1. the camera axis as a Pluecker line


def test_pluecker_line_distance_meets_transform():
    rng = np.random.default_rng(11)
    p = rng.normal(size=3)
    d = rng.normal(size=3)
    L = PlueckerLine.from_point_direction(p, d)
    assert np.linalg.norm(L.direction) == pytest.approx(1.0, abs=1e-15)
    assert abs(L.direction @ L.moment) < 1e-14
    # points at known distances: p + s d + r e, e perpendicular to d
    u = L.direction
    e = np.cross(u, rng.normal(size=3))
    e /= np.linalg.norm(e)
    r = rng.uniform(0.1, 2.0, 20)
    X = p + rng.normal(size=20)[:, None] * u + r[:, None] * e
    np.testing.assert_allclose(L.distance(X), r, rtol=0, atol=1e-12)
    # closest point to the origin lies on the line and is perpendicular to it
    assert L.distance(L.point) < 1e-14 and abs(L.point @ u) < 1e-14
    # lines through points of the axis meet it; the same lines shifted by h off it do not
    o = p + rng.normal(size=20)[:, None] * u
    dirs = rng.normal(size=(20, 3))
    assert np.all(L.meets(o, dirs, tol=1e-12))
    np.testing.assert_allclose(L.line_distance(o, dirs), 0.0, atol=1e-12)
    h = 0.3
    n_perp = np.cross(dirs, u)
    n_perp /= np.linalg.norm(n_perp, axis=1, keepdims=True)
    np.testing.assert_allclose(L.line_distance(o + h * n_perp, dirs), h, rtol=1e-12)
    assert not np.any(L.meets(o + h * n_perp, dirs, tol=1e-3))
    # parallel line at distance r[0]
    assert L.line_distance(X[0], u) == pytest.approx(r[0], abs=1e-12)
    # from two homogeneous points (one at infinity)
    L2 = PlueckerLine.from_points(np.r_[p, 1.0], np.r_[d, 0.0])
    np.testing.assert_allclose(L2.direction, L.direction, atol=1e-15)
    np.testing.assert_allclose(L2.moment, L.moment, atol=1e-14)
    # transform: the transformed line contains the transformed points of the line
    R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    t = rng.normal(size=3)
    Lb = L.transformed(R, t)
    pts = p + rng.normal(size=(5, 1)) * u
    np.testing.assert_allclose(Lb.distance(pts @ R.T + t), 0.0, atol=1e-13)
    # the Pluecker matrix: Q^T K P = 0 for points of a line meeting the axis, K X = 0 on the axis
    K = L.matrix()
    np.testing.assert_allclose(K, -K.T, atol=0)
    meet = p + 0.7 * u
    Q = np.r_[meet + 0.4 * dirs[0], 1.0]
    Pp = np.r_[meet - 1.3 * dirs[0], 1.0]
    assert abs(Q @ K @ Pp) < 1e-13
    assert np.abs(K @ np.r_[meet, 1.0]).max() < 1e-13
    off = np.r_[meet + 0.5 * n_perp[0] - 1.3 * dirs[0], 1.0]
    assert abs(Q @ K @ off) > 1e-3


def test_axis_frame_puts_the_axis_on_z():
    rng = np.random.default_rng(12)
    L = PlueckerLine.from_point_direction(rng.normal(size=3), rng.normal(size=3))
    S, t = axis_frame(L)
    np.testing.assert_allclose(S @ S.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(S) == pytest.approx(1.0, abs=1e-14)
    Lz = L.transformed(S, t)
    np.testing.assert_allclose(Lz.direction, [0, 0, 1], atol=1e-14)
    np.testing.assert_allclose(Lz.moment, 0.0, atol=1e-14)


def test_pluecker_bad_shapes_raise():
    with pytest.raises(InputError):
        PlueckerLine(np.zeros(3), np.zeros(3))
    with pytest.raises(InputError):
        PlueckerLine(np.ones(2), np.zeros(3))
    with pytest.raises(InputError):
        pluecker_matrix(np.ones(4), np.zeros(3))
    L = PlueckerLine.from_point_direction(np.zeros(3), np.array([0, 0, 1.0]))
    with pytest.raises(InputError):
        L.distance(np.zeros((4, 2)))
    with pytest.raises(InputError):
        L.line_distance(np.zeros((4, 3)), np.ones((5, 3)))
    with pytest.raises(InputError):
        L.transformed(np.eye(2), np.zeros(3))


# --------------------------------------------------------------------------------------------
# 2. two views of a 3D object (Sect. 5.1)


def test_eq8_tensor_from_truth_annihilates_data_for_any_shift_along_the_axis():
    """eq. 8: F = K(axis) [[R', t'], [0, 1]]; the data cannot tell t' from t' + z d (Sect. 5.1:
    the translation along the axis is not recoverable from two views). Seed 21."""
    cam, poses, P = axial_data(21, n=60, V=2)
    Rt, tt = truth_motions(poses)
    ax = truth_axis_ref(cam, poses)
    K = ax.matrix()
    Rp = Rt[1].T
    tp = -Rp @ tt[1]
    A = axial_coefficient_matrix(P[:, 0], P[:, 1])
    assert A.shape == (60, 16)
    for z in (0.0, 0.37, -2.0):
        T = np.eye(4)
        T[:3, :3] = Rp
        T[:3, 3] = tp + z * ax.direction
        f = (K @ T).ravel()
        assert np.abs(A @ f).max() < 1e-13 * np.abs(A).max() * np.abs(f).max() * 16
    # a wrong rotation about another axis does not fit
    T = np.eye(4)
    T[:3, :3] = Rp @ Rotation.from_rotvec([0.0, 0.05, 0.0]).as_matrix()
    T[:3, 3] = tp
    assert np.abs(A @ (K @ T).ravel()).max() > 1e-4


@pytest.mark.parametrize("seed", [22, 23])
def test_two_view_axis_and_rotation_up_to_pi(seed):
    cam, poses, P = axial_data(seed, n=100, V=2)
    res = axial_two_view(P)
    assert res.ok, res.reason
    assert res.fit.null_dim == 1 and res.fit.n_coefficients == 16
    assert res.structure_residual < 1e-10
    Rt, tt = truth_motions(poses)
    ax_ref = truth_axis_ref(cam, poses)
    R1, t1 = poses[1]
    ax_obj = PlueckerLine.from_point_direction(cam.axis_point, cam.axis_dir).transformed(R1, t1)
    for est, tru in ((res.axis_ref, ax_ref), (res.axis_obj, ax_obj)):
        sgn = np.sign(est.direction @ tru.direction)
        np.testing.assert_allclose(est.direction, sgn * tru.direction, atol=1e-8)
        np.testing.assert_allclose(est.moment, sgn * tru.moment, atol=1e-8)
    # the estimated orientations are consistent: R maps axis_ref onto axis_obj
    for k in range(2):
        np.testing.assert_allclose(res.R_obj_from_ref[k] @ res.axis_ref.direction,
                                   res.axis_obj.direction, atol=1e-8)
    # exactly one candidate is the true rotation; the other differs by pi about the axis
    errs = [np.linalg.norm(Rotation.from_matrix(res.R_obj_from_ref[k] @ Rt[1].T).as_rotvec())
            for k in range(2)]
    k = int(np.argmin(errs))
    assert errs[k] < 1e-8
    assert abs(errs[1 - k] - np.pi) < 1e-8
    # the translation is right up to a shift along the axis (in the second object's frame)
    dt = res.t_obj_from_ref[k] - tt[1]
    u = res.axis_obj.direction
    assert np.linalg.norm(dt - u * (dt @ u)) < 1e-8


def test_two_view_degenerate_inputs_fail_with_reason():
    rng = np.random.default_rng(24)
    # central camera: three lines through the centre meet all rays -> null space 3
    cam = sy.random_camera("central", 100, rng)
    P = sy.correspondences(cam, sy.random_poses(cam, 2, rng, planar=False), False, rng)
    res = axial_two_view(P)
    assert not res.ok and "not unique" in res.reason and res.fit.null_dim == 3
    # too few samples
    res = axial_two_view(axial_data(25, n=12, V=2)[2])
    assert not res.ok and "15 samples" in res.reason
    # non-central camera: no line meets all rays
    cam = sy.random_camera("non-central", 100, rng)
    P = sy.correspondences(cam, sy.random_poses(cam, 2, rng, planar=False), False, rng)
    res = axial_two_view(P)
    assert not res.ok and "no axial solution" in res.reason


# --------------------------------------------------------------------------------------------
# 3. full calibration from three (or more) views of a 3D object (Sect. 5.2)


@pytest.mark.parametrize("seed,V", [(31, 3), (32, 3), (33, 4)])
def test_calibrate_axial_exact(seed, V):
    cam, poses, P = axial_data(seed, n=150, V=V)
    res = calibrate_axial(P)
    assert res.ok, res.reason
    assert res.kind == "axial" and res.R_obj_from_ref.shape == (V, 3, 3)
    assert len(res.fits) == V - 1 and all(f.null_dim == 1 for f in res.fits)
    e = errors(cam, poses, res)
    assert e["rot"] < 1e-8 and e["t"] < 1e-8
    assert e["ray_max"] < 1e-8 and e["origin"] < 1e-8
    assert e["axis_dir"] < 1e-8 and e["axis_point"] < 1e-8
    assert res.rms_distance < 1e-10
    # the ray origins lie on the estimated axis
    ax = PlueckerLine.from_point_direction(res.axis_point, res.axis_dir)
    assert ax.distance(res.origins).max() < 1e-9


def test_sect52_row3_free_minor_leaves_four_sign_combinations():
    """Sect. 5.2: the minor without row 3 vanishes for the 4 rotation-type sign combinations
    (not only for the right one); the (t'_3, t''_3) least-squares residual then singles out the
    right one. Checked on the internal ranking (seed 34)."""
    cam, poses, P = axial_data(34, n=80, V=3)
    # build the inputs of _solve_signs_t3 as calibrate_axial does, from the truth
    Rt, tt = truth_motions(poses)
    ax = truth_axis_ref(cam, poses)
    S, t = axis_frame(ax)
    A = np.c_[P[:, 0] @ S.T + t, np.ones(len(P))]
    Bs = []
    for v in (1, 2):
        # the object points mapped to ref, then to the axis frame, minus the shift along Z
        X = (P[:, v] - tt[v]) @ Rt[v]
        Xc = X @ S.T + t
        Bs.append(np.c_[Xc[:, :2], Xc[:, 2] - Xc[:, 2].mean(), np.ones(len(P))])
    ranked = _solve_signs_t3(A, Bs[0], Bs[1])
    assert ranked[0][1] == (1.0, 1.0, 1.0, 1.0)
    assert ranked[0][0] < 1e-12
    assert ranked[1][0] > 1e-4
    # the row-3-free minor alone: zero for exactly the 4 tied combinations
    from calib.generic.axial import _minor_no_row3
    zero = []
    for code in range(16):
        sg = [1.0 if (code >> k) & 1 == 0 else -1.0 for k in range(4)]
        B, C = Bs[0].copy(), Bs[1].copy()
        B[:, 0] *= sg[0]
        B[:, 1] *= sg[1]
        C[:, 0] *= sg[2]
        C[:, 1] *= sg[3]
        if np.abs(_minor_no_row3(A, B, C)).max() < 1e-12:
            zero.append(tuple(sg))
    assert sorted(zero) == sorted([(1, 1, 1, 1), (1, 1, -1, -1), (-1, -1, 1, 1), (-1, -1, -1, -1)])


def test_stereo_pair_axis_through_both_centres():
    """Two central cameras rigidly linked (seed 35): the axis joins the two centres."""
    rng = np.random.default_rng(35)
    cam, _, idx = sy.stereo_pair(160, rng, baseline=0.2)
    poses = sy.random_poses(cam, 3, rng, planar=False)
    P = sy.correspondences(cam, poses, False, rng)
    res = calibrate_axial(P)
    assert res.ok, res.reason
    R0, t0 = poses[0]
    centres = np.stack([cam.origins[idx == 0][0], cam.origins[idx == 1][0]]) @ R0.T + t0
    ax = PlueckerLine.from_point_direction(res.axis_point, res.axis_dir)
    assert ax.distance(centres).max() < 1e-8
    e = errors(cam, poses, res)
    assert e["rot"] < 1e-8 and e["t"] < 1e-8 and e["ray_max"] < 1e-8
    # each camera's rays start at its centre (the point where they meet the axis)
    for k in (0, 1):
        assert np.abs(res.origins[idx == k] - centres[k]).max() < 1e-8


@pytest.mark.parametrize("offset,axial_ratio", [(0.0, 0.6), (0.0, 1.0), (0.02, 1.0)])
def test_catadioptric_mirror_axial_cases(offset, axial_ratio):
    """A pinhole looking at a mirror (seed 36). A spheroid seen from its axis of revolution
    (offset 0): axial about that axis (Sect. 4). A sphere: axial for ANY pinhole position
    (every reflected ray lies in the plane of the incident ray and the normal, which contains
    the pinhole and the sphere centre, so it meets the line through them)."""
    rng = np.random.default_rng(36)
    cam = sy.misaligned_catadioptric(150, rng, offset=offset, mirror_radius=0.05,
                                     axial_ratio=axial_ratio, mirror_distance=0.15)
    poses = sy.random_poses(cam, 3, rng, planar=False)
    P = sy.correspondences(cam, poses, False, rng)
    res = calibrate_axial(P)
    assert res.ok, res.reason
    R0, t0 = poses[0]
    key = np.array([[offset, 0.0, 0.0], [0.0, 0.0, 0.15]]) @ R0.T + t0
    ax = PlueckerLine.from_point_direction(res.axis_point, res.axis_dir)
    assert ax.distance(key).max() < 1e-8
    Rt, tt = truth_motions(poses)
    assert np.abs(res.R_obj_from_ref - Rt).max() < 1e-8
    assert np.abs(res.t_obj_from_ref - tt).max() < 1e-8


def test_misaligned_spheroid_is_not_exactly_axial():
    """A spheroidal mirror seen from slightly off its axis (seed 37; Sect. 4: 'slightly
    non-central'): the axial system has no exact solution (null space 0), the algorithm returns
    the best axial approximation with an RMS point-ray distance far above that of exact axial
    data, and fails when that distance is bounded."""
    rng = np.random.default_rng(37)
    cam = sy.misaligned_catadioptric(150, rng, offset=0.02, axial_ratio=0.6)
    assert cam.kind == "non-central"
    poses = sy.random_poses(cam, 3, rng, planar=False)
    P = sy.correspondences(cam, poses, False, rng)
    fit = axial_rank(P)
    assert fit.null_dim == 0
    assert fit.singular_values[-1] > 1e-6 * fit.singular_values[0]
    res = calibrate_axial(P)
    assert res.ok and res.rms_distance > 1e-4
    res = calibrate_axial(P, AxialOptions(max_rms_distance=1e-6))
    assert not res.ok and "max_rms_distance" in res.reason


def test_calibrate_axial_noise_degrades_gracefully():
    """Gaussian noise sigma on the object points (seeds 41-43, 200 rays, 3 views): errors
    proportional to sigma, within two-sided bounds, and about 10 times larger for 10 times
    the noise."""
    ratios = []
    for seed in (41, 42, 43):
        per = {}
        for sigma in (1e-4, 1e-3):
            cam, poses, P = axial_data(seed, noise=sigma)
            res = calibrate_axial(P)
            assert res.ok, res.reason
            e = errors(cam, poses, res)
            per[sigma] = e
            assert 0.05 * sigma < e["rot"] < 20 * sigma          # rad
            assert 0.05 * sigma < e["t"] < 20 * sigma            # m
            assert 0.1 * sigma < e["axis_dir"] < 30 * sigma      # rad
            assert 0.05 * sigma < e["axis_point"] < 30 * sigma   # m
            assert 0.5 * sigma < e["ray_med"] < 30 * sigma       # rad
            # RMS distance of the aligned points to the rays: of the order of the noise
            assert 0.3 * sigma < res.rms_distance < 5 * sigma
        for key in ("rot", "t", "axis_dir", "ray_med"):
            ratios.append(per[1e-3][key] / per[1e-4][key])
    assert 5.0 < min(ratios) and max(ratios) < 20.0


def test_constrained_rays_meet_the_axis_under_noise():
    cam, poses, P = axial_data(44, noise=1e-3)
    res = calibrate_axial(P)
    free = calibrate_axial(P, AxialOptions(constrain_rays=False))
    assert res.ok and free.ok
    ax = PlueckerLine.from_point_direction(res.axis_point, res.axis_dir)
    assert ax.line_distance(res.origins, res.directions).max() < 1e-12
    assert ax.line_distance(free.origins, free.directions).max() > 1e-5
    # the same motions either way
    np.testing.assert_allclose(free.R_obj_from_ref, res.R_obj_from_ref, atol=0)


def test_calibrate_axial_degenerate_inputs_fail_with_reason():
    rng = np.random.default_rng(45)
    cam = sy.random_camera("central", 100, rng)
    poses = sy.random_poses(cam, 3, rng, planar=False)
    res = calibrate_axial(sy.correspondences(cam, poses, False, rng))
    assert not res.ok and "not unique" in res.reason and res.R_obj_from_ref.shape[0] == 0
    cam = sy.random_camera("non-central", 100, rng)
    res = calibrate_axial(sy.correspondences(cam, poses, False, rng))
    assert not res.ok and "no axial solution" in res.reason
    res = calibrate_axial(axial_data(46, n=10)[2])
    assert not res.ok and "15 samples" in res.reason
    # planar object: the 3D algorithm's system loses the monomials with Z
    cam = sy.random_camera("axial", 100, rng, fov_deg=120)
    poses = sy.random_poses(cam, 3, rng, planar=True)
    res = calibrate_axial(sy.correspondences(cam, poses, True, rng))
    assert not res.ok and "not unique" in res.reason
    # rays all perpendicular to the axis: they also all meet the line at infinity of the
    # planes perpendicular to the axis
    n = 80
    s = rng.uniform(-0.1, 0.1, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    cam = sy.RayCamera(s[:, None] * np.array([0, 0, 1.0]),
                       np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], 1), "axial",
                       axis_point=np.zeros(3), axis_dir=np.array([0, 0, 1.0]))
    poses = sy.random_poses(cam, 3, rng, planar=False)
    res = calibrate_axial(sy.correspondences(cam, poses, False, rng))
    assert not res.ok and "not unique" in res.reason
    # an RMS bound that the noisy data exceed
    cam, poses, P = axial_data(47, noise=1e-3)
    res = calibrate_axial(P, AxialOptions(max_rms_distance=1e-5))
    assert not res.ok and "max_rms_distance" in res.reason


def test_bad_shapes_raise_input_error():
    P = axial_data(48, n=30)[2]
    for bad in (P[:, 0], P[:, :1], P[:, :, :2], np.zeros((0, 3, 3))):
        with pytest.raises(InputError):
            calibrate_axial(bad)
    with pytest.raises(InputError):
        calibrate_axial(P[:, :2])   # three views needed
    Pn = P.copy()
    Pn[0, 0, 0] = np.nan
    with pytest.raises(InputError):
        calibrate_axial(Pn)
    with pytest.raises(InputError):
        axial_two_view(P[:, :1])
    with pytest.raises(InputError):
        axial_rank(P, views=(0, 0))
    with pytest.raises(InputError):
        axial_rank(P, views=(0, 5))
    with pytest.raises(InputError):
        axial_coefficient_matrix(P[:, 0], P[:10, 1])
    with pytest.raises(InputError):
        calibrate_axial(P, options={"rel_tol": 1e-9})
    for bad_opts in ({"rel_tol": 0.0}, {"ambiguity_ratio": 2.0}, {"max_null_ratio": -1.0},
                     {"max_rms_distance": 0.0}):
        with pytest.raises(InputError):
            AxialOptions(**bad_opts)
    with pytest.raises(InputError):
        axial_planar_two_view(P)            # Z != 0: not planar
    with pytest.raises(InputError):
        axial_planar_two_view(P[:, :, :1])


# --------------------------------------------------------------------------------------------
# 4. two views of a planar object (Sect. 6.1)


def pierce_truth(cam, pose):
    R, t = pose
    ax = PlueckerLine.from_point_direction(R @ cam.axis_point + t, R @ cam.axis_dir)
    lam = -ax.point[2] / ax.direction[2]
    return ax.point + lam * ax.direction


def test_planar_two_view_gives_the_axis_pierce_points():
    rng = np.random.default_rng(51)
    cam = sy.random_camera("axial", 150, rng, fov_deg=120)
    poses = sy.random_poses(cam, 2, rng, planar=True)
    P = sy.correspondences(cam, poses, True, rng)
    res = axial_planar_two_view(P)
    assert res.ok, res.reason
    assert res.fit.null_dim == 1 and res.fit.n_coefficients == 9
    np.testing.assert_allclose(res.pierce_ref, pierce_truth(cam, poses[0]), atol=1e-8)
    np.testing.assert_allclose(res.pierce_obj, pierce_truth(cam, poses[1]), atol=1e-8)
    assert np.linalg.svd(res.F, compute_uv=False)[2] < 1e-12
    # (n, V, 2) input gives the same
    res2 = axial_planar_two_view(P[:, :, :2])
    np.testing.assert_allclose(res2.pierce_ref, res.pierce_ref, atol=1e-12)
    # eq. 9 from the truth annihilates the data, for any shift of the object along the axis
    Rt, tt = truth_motions(poses)
    ax = truth_axis_ref(cam, poses)
    A = axial_coefficient_matrix(P[:, 0], P[:, 1], planar=True)
    Rp = Rt[1].T
    tp = -Rp @ tt[1]
    for z in (0.0, 0.5):
        T = np.eye(4)
        T[:3, :3] = Rp
        T[:3, 3] = tp + z * ax.direction
        F9 = (ax.matrix() @ T)[np.ix_([0, 1, 3], [0, 1, 3])]
        assert np.abs(A @ F9.ravel()).max() < 1e-12


def test_planar_two_view_noise_and_degenerate():
    rng = np.random.default_rng(52)
    cam = sy.random_camera("axial", 200, rng, fov_deg=120)
    poses = sy.random_poses(cam, 2, rng, planar=True)
    errs = {}
    for sigma in (1e-4, 1e-3):
        P = sy.correspondences(cam, poses, True, np.random.default_rng(53), noise=sigma)
        res = axial_planar_two_view(P)
        assert res.ok, res.reason
        e = max(np.linalg.norm(res.pierce_ref - pierce_truth(cam, poses[0])),
                np.linalg.norm(res.pierce_obj - pierce_truth(cam, poses[1])))
        # the pierce points are an extrapolation (here 3 to 4 m from the data, the axis at 12 to
        # 16 degrees from the planes): the linear estimate's error is about 150 sigma here
        assert 0.5 * sigma < e < 400 * sigma
        errs[sigma] = e
    assert 5 < errs[1e-3] / errs[1e-4] < 20
    cam = sy.random_camera("central", 100, rng, fov_deg=120)
    P = sy.correspondences(cam, sy.random_poses(cam, 2, rng, planar=True), True, rng)
    res = axial_planar_two_view(P)
    assert not res.ok and "not unique" in res.reason and res.fit.null_dim == 3
    res = axial_planar_two_view(P[:6])
    assert not res.ok and "8 samples" in res.reason


# --------------------------------------------------------------------------------------------
# Table 6: the rank deficiency of the axial algorithm's linear system on other cameras


@pytest.mark.parametrize("kind,planar_data,planar_alg,expected", [
    # 3D object, eq. 8 (16 coefficients): axial 1; central 3 (F = M T' for every antisymmetric
    # M with M C = 0, i.e. every line through the centre); non-central 0 (no solution)
    ("axial", False, False, 1), ("central", False, False, 3), ("non-central", False, False, 0),
    # planar object, eq. 9 (9 coefficients): axial 1; central 3 (G H antisymmetric for the
    # plane-to-plane homography H through the centre); non-central 0
    ("axial", True, True, 1), ("central", True, True, 3), ("non-central", True, True, 0),
    # planar data fed to the 3D algorithm: the 7 monomials with Q_3 or Q'_3 vanish on top
    ("axial", True, False, 8), ("central", True, False, 10), ("non-central", True, False, 7),
])
def test_table6_null_space_dimensions(kind, planar_data, planar_alg, expected):
    rng = np.random.default_rng(61)
    cam = sy.random_camera(kind, 120, rng, fov_deg=120 if planar_data else 240)
    poses = sy.random_poses(cam, 2, rng, planar=planar_data)
    P = sy.correspondences(cam, poses, planar_data, rng)
    fit = axial_rank(P, planar=planar_alg)
    assert fit.n_coefficients == (9 if planar_alg else 16)
    assert fit.null_dim == expected
    s = fit.singular_values
    # a clear gap between the zero and the non-zero singular values
    k = fit.n_coefficients - expected
    assert s[k - 1] > 1e-6 * s[0]
    if expected:
        assert s[k] < 1e-12 * s[0]


@pytest.mark.skipif(importlib.util.find_spec("sympy") is None, reason="sympy not installed")
def test_derivation_script_checks_pass():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "derive_axial_tensors.py")],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    checks = [ln for ln in out.splitlines() if ln.rstrip().endswith(("True", "False"))]
    assert len(checks) == 8
    for ln in checks:
        assert ln.rstrip().endswith("True"), ln
    assert "depends on Z: False" in out
    assert "[(1, 1, 1, 1), (1, 1, -1, -1), (-1, -1, 1, 1), (-1, -1, -1, -1)]" in out
