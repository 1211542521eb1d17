"""Tests of calib.generic.noncentral (Ramalingam and Sturm 2017, Sect. 2): the tensor coefficient
lists against a sympy derivation and against exact data, the four non-central algorithms on exact
and noisy synthetic data (calib.generic.synthetic), degenerate and bad input, and the null-space
dimensions that Table 6 lists. Seeds are given per test."""
from __future__ import annotations

import importlib.util
import itertools
from pathlib import Path

import numpy as np
import pytest

from calib.errors import InputError
from calib.generic import noncentral as NC
from calib.generic import synthetic as S

ROOT = Path(__file__).resolve().parents[3]


# ---------------------------------------------------------------------------------- helpers


def truth_motions(poses):
    """True R_obj_from_ref (V, d, d), t_obj_from_ref (V, d) with the first object as reference."""
    R0, t0 = poses[0]
    R = np.array([Rv @ R0.T for Rv, _ in poses])
    t = np.array([tv - (Rv @ R0.T) @ t0 for Rv, tv in poses])
    return R, t


def truth_rays(cam, poses):
    R0, t0 = poses[0]
    return cam.origins @ R0.T + t0, cam.directions @ R0.T


def errors(cal, cam, poses):
    """(max |R - R_true|, max |t - t_true| (m), max ray angle (rad), max distance (m) of the true
    ray origins from the estimated lines)."""
    Rt, tt = truth_motions(poses)
    eR = float(np.abs(cal.R_obj_from_ref - Rt).max())
    et = float(np.abs(cal.t_obj_from_ref - tt).max())
    o, d = truth_rays(cam, poses)
    u = cal.directions
    dot = np.abs(np.einsum("ni,ni->n", d, u))
    if d.shape[1] == 2:
        cr = np.abs(d[:, 0] * u[:, 1] - d[:, 1] * u[:, 0])
    else:
        cr = np.linalg.norm(np.cross(d, u), axis=1)
    ang = float(np.arctan2(cr, dot).max())  # stable near 0, unlike arccos
    X = o - cal.origins
    perp = X - np.einsum("ni,ni->n", X, u)[:, None] * u
    return eR, et, ang, float(np.linalg.norm(perp, axis=1).max())


def data(alg, n, seed, noise=0.0, kind="non-central"):
    """Synthetic (points, camera, poses) for algorithm alg in {"2d", "2d-linear", "3d", "planar"}."""
    rng = np.random.default_rng(seed)
    if alg.startswith("2d"):
        linear = alg == "2d-linear"
        cam = S.random_camera_2d(kind, n, rng, fov_deg=90 if linear else 240)
        poses = S.random_poses_2d(cam, 3, rng, linear=linear)
        return S.correspondences_2d(cam, poses, linear, rng, noise=noise), cam, poses
    planar = alg == "planar"
    cam = S.random_camera(kind, n, rng, fov_deg=90 if planar else 240)
    poses = S.random_poses(cam, 3, rng, planar=planar)
    return S.correspondences(cam, poses, planar, rng, noise=noise), cam, poses


def closest_candidate(cands, poses):
    Rt, tt = truth_motions(poses)
    return min(cands, key=lambda c: np.abs(c.R_obj_from_ref - Rt).max()
               + np.abs(c.t_obj_from_ref - tt).max())


SPECS = [NC.TABLE1_2D, NC.TABLE2_2D_LINEAR, NC.TABLE3_V, NC.TABLE3_W, NC.PLANAR_V, NC.PLANAR_W]


def spec_allowed(spec):
    if spec is NC.TABLE2_2D_LINEAR:
        return (0, 2)
    if spec in (NC.PLANAR_V, NC.PLANAR_W):
        return (0, 1, 3)
    return tuple(range(spec.dim))


def random_motion(rng, d):
    if d == 2:
        R = [S.rot2(a) for a in rng.uniform(-np.pi, np.pi, 2)]
    else:
        from scipy.spatial.transform import Rotation
        R = list(Rotation.random(2, random_state=rng).as_matrix())
    return (np.array([np.eye(d)] + R), np.vstack([np.zeros(d), rng.normal(size=(2, d))]))


# ---------------------------------------------------------------- tensors: derivation, zeros


def test_coefficient_lists_match_sympy_derivation():
    """The hard-coded lists (zero pattern, coinciding pairs and their signs) equal the ones the
    derivation script obtains from the 3x3 minors with sympy."""
    pytest.importorskip("sympy")
    spec_ = importlib.util.spec_from_file_location("derive", ROOT / "scripts" / "derive_generic_tensors.py")
    mod = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(mod)
    M1, _ = mod.motion_2d("'")
    M2, _ = mod.motion_2d("''")
    N1, N2 = mod.motion_3d("'"), mod.motion_3d("''")
    for spec in SPECS:
        A, B = (M1, M2) if spec.dim == 3 else (N1, N2)
        T = mod.tensor_of_minor(A, B, spec.dim, spec.rows)
        derived = {frozenset(m) for _, m in
                   ((e, tuple(mem)) for e, mem in mod.groups(T, spec_allowed(spec)))}
        ours = {frozenset(g) for g in spec.groups}
        # a group is identified up to an overall sign: normalise by the first (sorted) member
        def norm(groups):
            out = set()
            for g in groups:
                g = sorted(g)
                s0 = g[0][1]
                out.add(tuple((t, s * s0) for t, s in g))
            return out
        assert norm(ours) == norm(derived), spec.name


def test_table3_numbering_and_counts():
    """Table 3: 37 coefficients in the union; V has numbers 8..37, W 1..7 and 15..37; 34 of 64
    always zero in each; planar: 19 remain, 14 in each of V and W; Table 1: 13, Table 2: 7."""
    assert len(NC.TABLE3_TRIPLES) == 37
    assert NC.TABLE3_V.numbers == tuple(range(8, 38))
    assert NC.TABLE3_W.numbers == tuple(range(1, 8)) + tuple(range(15, 38))
    assert 64 - NC.TABLE3_V.n_coefficients == 34 and 64 - NC.TABLE3_W.n_coefficients == 34
    assert len(set(NC.PLANAR_V.numbers) | set(NC.PLANAR_W.numbers)) == 19
    assert NC.PLANAR_V.n_coefficients == NC.PLANAR_W.n_coefficients == 14
    assert NC.TABLE1_2D.n_coefficients == 13 and NC.TABLE2_2D_LINEAR.n_coefficients == 7
    assert sum(len(g) for g in NC.TABLE1_2D.groups) == 19  # 19 non-zero, 6 coinciding pairs


def test_zero_pattern_and_pairs_numerically():
    """For random motions (seed 11), every minor coefficient outside a spec vanishes, and grouped
    coefficients coincide with the stated signs (independent of sympy)."""
    rng = np.random.default_rng(11)
    for spec in SPECS:
        d = spec.dim - 1
        R, t = random_motion(rng, d)
        M = [NC._hom(R[v].T, -R[v].T @ t[v]) for v in (1, 2)]
        E = np.eye(spec.dim)
        allowed = spec_allowed(spec)
        listed = {tr: (g, s) for g, mem in enumerate(spec.groups) for tr, s in mem}
        vals = NC.tensor_from_motions(spec, R, t)
        for tr in itertools.product(allowed, repeat=3):
            A = np.column_stack([E[:, tr[0]], M[0][:, tr[1]], M[1][:, tr[2]]])[list(spec.rows)]
            x = np.linalg.det(A)
            if tr in listed:
                g, s = listed[tr]
                assert x == pytest.approx(s * vals[g], abs=1e-12), (spec.name, tr)
                assert abs(vals[g]) > 1e-6
            else:
                assert abs(x) < 1e-12, (spec.name, tr)


@pytest.mark.parametrize("alg,specs", [("2d", [NC.TABLE1_2D]), ("2d-linear", [NC.TABLE2_2D_LINEAR]),
                                       ("3d", [NC.TABLE3_V, NC.TABLE3_W]),
                                       ("planar", [NC.PLANAR_V, NC.PLANAR_W])])
def test_true_tensor_is_null_vector_of_exact_data(alg, specs):
    """A V = 0 for the true motions' tensor on exact data (seed 3), relative to |A| |V|."""
    P, cam, poses = data(alg, 50, 3)
    R, t = truth_motions(poses)
    for spec in specs:
        A = NC.coefficient_matrix(spec, P)
        V = NC.tensor_from_motions(spec, R, t)
        assert np.abs(A @ V).max() <= 1e-12 * np.abs(A).max() * np.linalg.norm(V)


# ------------------------------------------------------------------------- exact recovery


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_2d_exact(seed):
    P, cam, poses = data("2d", 40, seed)
    cal = NC.calibrate_noncentral_2d(P)
    assert cal.ok, cal.reason
    eR, et, ang, pos = errors(cal, cam, poses)
    assert eR < 1e-8 and et < 1e-8 and ang < 1e-8 and pos < 1e-8
    assert cal.fits[0].null_dim == 1 and cal.fits[0].n_coefficients == 13
    assert cal.rms_distance < 1e-10 and cal.kind == "non-central"
    assert cal.R_obj_from_ref.shape == (3, 2, 2) and cal.origins.shape == (40, 2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_2d_linear_exact_two_exact_solutions(seed):
    """Linear object: one candidate is the truth to 1e-8; each candidate reproduces the collinearity
    of every sample exactly (the genuine ambiguity), and the candidates differ."""
    P, cam, poses = data("2d-linear", 30, seed)
    cands = NC.calibrate_noncentral_2d_linear(P)
    assert all(c.ok for c in cands) and 2 <= len(cands) <= 4
    best = closest_candidate(cands, poses)
    eR, et, ang, pos = errors(best, cam, poses)
    assert eR < 1e-8 and et < 1e-8 and ang < 1e-8 and pos < 1e-8
    for c in cands:
        assert c.rms_distance < 1e-10
    others = [c for c in cands if c is not best]
    assert min(np.abs(c.t_obj_from_ref - best.t_obj_from_ref).max()
               + np.abs(c.R_obj_from_ref - best.R_obj_from_ref).max() for c in others) > 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_3d_exact(seed):
    P, cam, poses = data("3d", 60, seed)
    cal = NC.calibrate_noncentral_3d(P)
    assert cal.ok, cal.reason
    eR, et, ang, pos = errors(cal, cam, poses)
    assert eR < 1e-8 and et < 1e-8 and ang < 1e-8 and pos < 1e-8
    assert [f.null_dim for f in cal.fits] == [1, 1]
    assert [f.n_coefficients for f in cal.fits] == [30, 30]
    for R in cal.R_obj_from_ref:
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-12 and np.linalg.det(R) > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planar_exact_and_mirror(seed):
    """Planar object: with camera_side +1 (the generator's objects face the camera with +Z) the
    truth to 1e-8; the mirror solution is exact too (same rms) and is the truth mirrored in the
    first plane; camera_side -1 returns the mirror."""
    P, cam, poses = data("planar", 60, seed)
    cal = NC.calibrate_noncentral_planar(P)
    assert cal.ok, cal.reason
    eR, et, ang, pos = errors(cal, cam, poses)
    assert eR < 1e-8 and et < 1e-8 and ang < 1e-8 and pos < 1e-8
    assert [f.null_dim for f in cal.fits] == [1, 1, 1]
    assert [f.n_coefficients for f in cal.fits] == [14, 14, 23]
    mir = NC.mirror_solution(cal)
    assert mir.rms_distance < 1e-10
    assert np.abs(mir.R_obj_from_ref - cal.R_obj_from_ref).max() > 1e-2
    D = np.diag([1.0, 1.0, -1.0])
    Rt, tt = truth_motions(poses)
    assert np.abs(mir.R_obj_from_ref - D @ Rt @ D).max() < 1e-8
    assert np.abs(mir.t_obj_from_ref - tt @ D).max() < 1e-8
    other = NC.calibrate_noncentral_planar(P, NC.NonCentralOptions(camera_side=-1))
    assert np.abs(other.R_obj_from_ref - mir.R_obj_from_ref).max() < 1e-10
    assert np.abs(other.t_obj_from_ref - mir.t_obj_from_ref).max() < 1e-10


def test_exact_without_normalisation():
    """The conditioning step is not what makes the algorithms exact (seed 4)."""
    opts = NC.NonCentralOptions(normalise=False)
    for alg, fn in (("2d", NC.calibrate_noncentral_2d), ("3d", NC.calibrate_noncentral_3d),
                    ("planar", NC.calibrate_noncentral_planar)):
        P, cam, poses = data(alg, 60, 4)
        cal = fn(P, opts)
        assert cal.ok, cal.reason
        eR, et, ang, pos = errors(cal, cam, poses)
        assert max(eR, et) < 1e-8, alg


# ----------------------------------------------------------------------------------- noise


@pytest.mark.parametrize("alg", ["2d", "2d-linear", "3d", "planar"])
def test_noise_errors_grow_with_noise_and_stay_bounded(alg):
    """Object-point noise sigma = 1e-5 and 1e-3 m, n = 200 samples, seed 7: the motion errors
    (rotation entries and translations, metres) are of the order of sigma (between 0.02 sigma and
    50 sigma) and grow between 20x and 500x from the lower to the higher level (linear: 100x)."""
    fn = {"2d": NC.calibrate_noncentral_2d, "3d": NC.calibrate_noncentral_3d,
          "planar": NC.calibrate_noncentral_planar}.get(alg)
    errs = []
    for sigma in (1e-5, 1e-3):
        P, cam, poses = data(alg, 200, 7, noise=sigma)
        if alg == "2d-linear":
            cal = closest_candidate(NC.calibrate_noncentral_2d_linear(P), poses)
        else:
            cal = fn(P)
        assert cal.ok, cal.reason
        eR, et, _, _ = errors(cal, cam, poses)
        e = max(eR, et)
        assert 0.02 * sigma < e < 50 * sigma, (alg, sigma, eR, et)
        assert cal.rms_distance < 10 * sigma
        errs.append(e)
    assert 20 < errs[1] / errs[0] < 500


# ---------------------------------------------------------------------- degenerate input


def test_too_few_samples():
    for alg, fn, n in (("2d", NC.calibrate_noncentral_2d, 11), ("3d", NC.calibrate_noncentral_3d, 28),
                       ("planar", NC.calibrate_noncentral_planar, 12)):
        P, _, _ = data(alg, n, 5)
        cal = fn(P)
        assert not cal.ok and "at least" in cal.reason
        assert cal.R_obj_from_ref.shape[0] == 0
    P, _, _ = data("2d-linear", 5, 5)
    (cal,) = NC.calibrate_noncentral_2d_linear(P)
    assert not cal.ok and "at least" in cal.reason
    assert not NC.calibrate_noncentral_3d(np.zeros((0, 3, 3))).ok


def test_coincident_points_all_samples():
    """Every sample with the same three object points: the coefficient matrix has rank 1."""
    P, _, _ = data("3d", 40, 6)
    Q = np.repeat(P[:1], 40, axis=0)
    cal = NC.calibrate_noncentral_3d(Q)
    assert not cal.ok and "not unique" in cal.reason
    P2, _, _ = data("2d", 40, 6)
    cal = NC.calibrate_noncentral_2d(np.repeat(P2[:1], 40, axis=0))
    assert not cal.ok and "not unique" in cal.reason


def test_sample_with_coincident_points_has_no_ray():
    """One sample whose three points coincide in the reference frame (seed 8): the motions are
    still determined, but that sample has no ray, so ok is False with a reason."""
    P, cam, poses = data("3d", 60, 8)
    R, t = truth_motions(poses)
    x = np.array([0.1, -0.2, 1.0])
    P = P.copy()
    for v in range(3):
        P[0, v] = R[v] @ x + t[v]
    cal = NC.calibrate_noncentral_3d(P)
    assert not cal.ok and "coincident" in cal.reason


@pytest.mark.parametrize("kind", ["central", "axial"])
def test_central_or_axial_data_rejected_by_3d(kind):
    P, _, _ = data("3d", 80, 9, kind=kind)
    cal = NC.calibrate_noncentral_3d(P)
    assert not cal.ok and "not unique" in cal.reason
    assert cal.fits[0].null_dim > 1


def test_central_2d_data_rejected():
    P, _, _ = data("2d", 60, 9, kind="central")
    cal = NC.calibrate_noncentral_2d(P)
    assert not cal.ok and "not unique" in cal.reason


def test_parallel_lines_linear_object():
    """Linear object with the third line parallel to the second (seed 10): ok False."""
    rng = np.random.default_rng(10)
    cam = S.random_camera_2d("non-central", 30, rng, fov_deg=90)
    poses = S.random_poses_2d(cam, 2, rng, linear=True)
    R2, t2 = poses[1]
    poses = poses + [(R2, t2 + R2 @ np.array([0.0, 0.0]) + np.array([0.0, 0.3]))]
    P = S.correspondences_2d(cam, poses, True, rng)
    (cal,) = NC.calibrate_noncentral_2d_linear(P)
    assert not cal.ok and "parallel" in cal.reason


# ---------------------------------------------------------------------------- bad input


def test_bad_shapes_raise_input_error():
    P3, _, _ = data("3d", 40, 12)
    P2, _, _ = data("2d", 40, 12)
    with pytest.raises(InputError):
        NC.calibrate_noncentral_3d(P3[:, :2])
    with pytest.raises(InputError):
        NC.calibrate_noncentral_3d(P2)
    with pytest.raises(InputError):
        NC.calibrate_noncentral_2d(P3)
    with pytest.raises(InputError):
        NC.calibrate_noncentral_2d(P2[0])
    bad = P3.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError):
        NC.calibrate_noncentral_3d(bad)
    with pytest.raises(InputError):  # not planar
        NC.calibrate_noncentral_planar(P3)
    with pytest.raises(InputError):  # not on the line Y = 0
        NC.calibrate_noncentral_2d_linear(P2)
    with pytest.raises(InputError):
        NC.noncentral_tensor_fits(P3, "4d")
    with pytest.raises(InputError):
        NC.coefficient_matrix(NC.TABLE3_V, P2)
    with pytest.raises(InputError):
        NC.tensor_from_motions(NC.TABLE3_V, np.zeros((3, 2, 2)), np.zeros((3, 2)))
    with pytest.raises(InputError):
        NC.NonCentralOptions(camera_side=0)
    with pytest.raises(InputError):
        NC.NonCentralOptions(rel_tol=-1.0)


# ------------------------------------------------------------------------- Table 6 (r / n)


@pytest.mark.parametrize("kind,planar,alg,expected", [
    # the paper's Table 6, rows NC-3D and NC-2D (n = 30 and 14 coefficients)
    ("central", True, "3d", 21), ("axial", True, "3d", 18), ("non-central", True, "3d", 17),
    ("non-central", False, "3d", 1),
    ("central", True, "planar", 5), ("axial", True, "planar", 2), ("non-central", True, "planar", 1),
    # not in Table 6 as measured here: central camera, 3D object. The paper prints 19/30; the
    # null space found is 5-dimensional: (central bifocal constraint of Q, Q') x Q''_4,
    # (of Q, Q'') x Q'_4, and the 3 independent ones of Q', Q'' times Q_4.
    ("central", False, "3d", 5), ("axial", False, "3d", 2),
])
def test_table6_null_space_dimensions(kind, planar, alg, expected):
    P, _, _ = data("planar" if planar else "3d", 80, 13, kind=kind)
    fits = NC.noncentral_tensor_fits(P, alg)
    n = 30 if alg == "3d" else 14
    for f in fits[:2]:  # V and W alike
        assert f.n_coefficients == n
        assert f.null_dim == expected, (kind, planar, alg, f.null_dim)
        s = f.singular_values
        if expected < n:  # a clear gap between the zero and the non-zero singular values
            assert s[n - expected - 1] > 1e6 * max(s[n - expected], 1e-300)


def test_2d_algorithms_on_central_2d_data():
    """Not in Table 6: the 2D algorithms on a central 2D camera leave a 3-dimensional null space
    (Table 1: 3/13; Table 2: 3/7), a non-central one 1 (seed 14)."""
    for kind, expected in (("central", 3), ("non-central", 1)):
        P, _, _ = data("2d", 60, 14, kind=kind)
        assert NC.noncentral_tensor_fits(P, "2d")[0].null_dim == expected
        P, _, _ = data("2d-linear", 60, 14, kind=kind)
        assert NC.noncentral_tensor_fits(P, "2d-linear")[0].null_dim == expected


def test_central_3d_null_space_is_spanned_by_bifocal_constraints():
    """Central camera, 3D object (seed 13): Table 3's V null space (5-dimensional) is spanned by
    products of the central two-view collinearity with O (the centre): minor without row 1 of
    [O, Q, M'Q'] times Q''_4, of [O, Q, M''Q''] times Q'_4, and the four minors of
    [O, M'Q', M''Q''] times Q_4 (three independent); the true V lies in that span."""
    rng = np.random.default_rng(13)
    cam = S.random_camera("central", 80, rng)
    poses = S.random_poses(cam, 3, rng, planar=False)
    P = S.correspondences(cam, poses, False, rng)
    Rt, tt = truth_motions(poses)
    R0, t0 = poses[0]
    O = np.r_[R0 @ cam.centre + t0, 1.0]
    M = [NC._hom(Rt[v].T, -Rt[v].T @ tt[v]) for v in range(3)]
    E = np.eye(4)

    def minor(cols, r):
        A = np.column_stack(cols)
        return np.linalg.det(A[[x for x in range(4) if x != r]])

    def tens(f):
        return np.array([f(*tr) for tr in NC.TABLE3_V.triples])

    B = [tens(lambda i, j, k: minor([O, E[:, i], M[1][:, j]], 0) * (k == 3)),
         tens(lambda i, j, k: minor([O, E[:, i], M[2][:, k]], 0) * (j == 3))]
    B += [tens(lambda i, j, k, r=r: minor([O, M[1][:, j], M[2][:, k]], r) * (i == 3)) for r in range(4)]
    B = np.array(B).T
    A = NC.coefficient_matrix(NC.TABLE3_V, P)
    assert np.abs(A @ B).max() < 1e-12 * np.abs(A).max() * np.abs(B).max()
    assert np.linalg.matrix_rank(B, 1e-9) == 5
    V = NC.tensor_from_motions(NC.TABLE3_V, Rt, tt)
    assert np.linalg.matrix_rank(np.column_stack([B, V]), 1e-9) == 5
    assert NC.noncentral_tensor_fits(P, "3d")[0].null_dim == 5


def test_planar_rays_oriented_towards_objects():
    """Planar object (seed 15): the returned rays point from the camera towards the objects (the
    true directions, not only the true lines), for camera_side +1; camera_side -1 gives the mirror
    with its rays oriented the mirrored way."""
    P, cam, poses = data("planar", 60, 15)
    cal = NC.calibrate_noncentral_planar(P)
    _, d = truth_rays(cam, poses)
    assert np.einsum("ni,ni->n", d, cal.directions).min() > 1 - 1e-12
    other = NC.calibrate_noncentral_planar(P, NC.NonCentralOptions(camera_side=-1))
    D = np.diag([1.0, 1.0, -1.0])
    assert np.einsum("ni,ni->n", d @ D, other.directions).min() > 1 - 1e-12
