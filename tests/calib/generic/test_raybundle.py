"""Tests of calib.generic.raybundle (ray-point bundle adjustment, Ramalingam and Sturm 2017 Sect. 7)."""
import dataclasses

import numpy as np
import pytest

from calib.errors import InputError
from calib.generic import synthetic as syn
from calib.generic.central import calibrate_central_3d
from calib.generic.raybundle import (RayBundleOptions, closest_point_to_rays, pluecker_from_point_dir,
                                     refine_rays)
from calib.generic.result import GenericCalibration

EXACT_DEG = np.degrees(1e-8)


def _truth_calibration(cam, poses):
    R, t, o, u, c, ap, ad = syn.truth_in_ref(cam, poses)
    return GenericCalibration(ok=True, reason="", kind=cam.kind, R_obj_from_ref=R, t_obj_from_ref=t,
                              origins=o, directions=u, centre=c, axis_point=ap, axis_dir=ad)


def _perturbed(cal, rng, rot=0.01, trans=0.01, ray=0.01, pos=0.005):
    """The truth moved off: small rotations/translations of views 1.., tilted rays, moved origins
    (and centre / axis)."""
    from scipy.spatial.transform import Rotation
    R = cal.R_obj_from_ref.copy()
    t = cal.t_obj_from_ref.copy()
    for v in range(1, len(R)):
        R[v] = Rotation.from_rotvec(rng.normal(scale=rot, size=3)).as_matrix() @ R[v]
        t[v] = t[v] + rng.normal(scale=trans, size=3)
    u = cal.directions + rng.normal(scale=ray, size=cal.directions.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = cal.origins + rng.normal(scale=pos, size=cal.origins.shape)
    kw = {}
    if cal.centre is not None:
        kw["centre"] = cal.centre + rng.normal(scale=pos, size=3)
        o = np.tile(kw["centre"], (len(o), 1))
    if cal.axis_point is not None:
        kw["axis_point"] = cal.axis_point + rng.normal(scale=pos, size=3)
        a = cal.axis_dir + rng.normal(scale=ray, size=3)
        kw["axis_dir"] = a / np.linalg.norm(a)
    return dataclasses.replace(cal, R_obj_from_ref=R, t_obj_from_ref=t, origins=o, directions=u, **kw)


@pytest.mark.parametrize("kind, seed", [("central", 1), ("axial", 2), ("non-central", 3)])
def test_converges_to_truth_from_perturbed_start(kind, seed):
    # exact data, start 0.6 deg and 1 cm off: back to the truth to 1e-8 (motions, rays)
    rng = np.random.default_rng(seed)
    cam = syn.random_camera(kind, 40, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng)
    init = _perturbed(_truth_calibration(cam, poses), rng)
    out = refine_rays(P, init)
    c = out.calibration
    assert c.ok and c.kind == kind
    assert out.initial_rms > 1e-3
    e = syn.calibration_errors(c, cam, poses)
    assert e["rot_deg"] < EXACT_DEG and e["trans"] < 1e-8 and e["ray_deg"] < EXACT_DEG
    assert e["ray_offset"] < 1e-8
    assert c.rms_distance < 1e-10
    assert np.allclose(c.R_obj_from_ref[0], np.eye(3)) and np.allclose(c.t_obj_from_ref[0], 0)
    if kind == "central":
        assert e["centre"] < 1e-8
    if kind == "axial":
        # the refined axis is the true one: true axis points lie on it, directions parallel
        _, _, _, _, _, ap, ad = syn.truth_in_ref(cam, poses)
        w = ap - c.axis_point
        assert np.linalg.norm(w - (w @ c.axis_dir) * c.axis_dir) < 1e-8
        assert abs(abs(ad @ c.axis_dir) - 1) < 1e-12


def test_noise_refinement_reduces_the_cost_and_keeps_the_accuracy():
    # seeds 10-12: central camera, 1 mm noise: the bundle adjustment of the linear estimate lowers
    # the RMS point-ray distance (it minimises it), and its ray errors stay of the linear
    # estimate's order (no worse than twice)
    for seed in (10, 11, 12):
        rng = np.random.default_rng(seed)
        cam = syn.random_camera("central", 80, rng)
        poses = [syn.random_pose(rng) for _ in range(3)]
        P = syn.correspondences(cam, poses, False, rng, 1e-3)
        lin = calibrate_central_3d(P)
        ba = refine_rays(P, lin).calibration
        assert ba.rms_distance < lin.rms_distance
        e_lin = syn.calibration_errors(lin, cam, poses)
        e_ba = syn.calibration_errors(ba, cam, poses)
        assert e_ba["ray_deg_median"] < 2 * e_lin["ray_deg_median"]
        assert e_ba["ray_deg_median"] > 0


def test_kind_override_and_helpers():
    # seed 20: a central calibration refined as non-central keeps the exact solution
    rng = np.random.default_rng(20)
    cam = syn.random_camera("central", 30, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng)
    lin = calibrate_central_3d(P)
    out = refine_rays(P, lin, RayBundleOptions(kind="non-central")).calibration
    assert out.kind == "non-central" and out.centre is None
    assert syn.calibration_errors(out, cam, poses)["ray_deg"] < EXACT_DEG
    # origins moved along their rays: the closest point to the lines is still the centre
    c = closest_point_to_rays(lin.origins + rng.uniform(0.1, 1.0, (30, 1)) * lin.directions, lin.directions)
    assert np.allclose(c, lin.centre, atol=1e-12)
    L = pluecker_from_point_dir(np.array([1.0, 2, 3]), np.array([0, 0, 2.0]))
    assert np.allclose(L, [0, 0, 1, 2, -1, 0])


def test_bad_input_raises():
    rng = np.random.default_rng(30)
    cam = syn.random_camera("central", 20, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng)
    lin = calibrate_central_3d(P)
    with pytest.raises(InputError, match=r"\(20, 3, 2\)"):
        refine_rays(P[:, :, :2], lin)
    with pytest.raises(InputError, match="init has"):
        refine_rays(P[:10], lin)
    with pytest.raises(InputError, match="failed"):
        refine_rays(P, GenericCalibration.failure("x", "central"))
    with pytest.raises(InputError, match="axis"):
        refine_rays(P, lin, RayBundleOptions(kind="axial"))
    with pytest.raises(InputError, match="kind"):
        refine_rays(P, lin, RayBundleOptions(kind="pinhole"))
    P[0, 0, 0] = np.inf
    with pytest.raises(InputError, match="non-finite"):
        refine_rays(P, lin)


@pytest.mark.parametrize("kind", ["central", "axial", "non-central"])
def test_analytic_jacobian_matches_finite_differences(kind):
    # seed 40: 8 rays, 3 views, noisy data, at a random point near the start
    rng = np.random.default_rng(40)
    cam = syn.random_camera(kind, 8, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng, 1e-3)
    init = _perturbed(_truth_calibration(cam, poses), rng)
    out = refine_rays(P, init, RayBundleOptions(check_jacobian=True))
    assert out.jacobian_error < 1e-7


def test_sparse_solver_path_converges():
    # seed 41: the iterative (LSMR) trust-region path for big problems reaches the same truth
    rng = np.random.default_rng(41)
    cam = syn.random_camera("axial", 40, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng)
    init = _perturbed(_truth_calibration(cam, poses), rng)
    out = refine_rays(P, init, RayBundleOptions(dense_max_params=0, max_nfev=200))
    e = syn.calibration_errors(out.calibration, cam, poses)
    assert e["ray_deg"] < EXACT_DEG and e["trans"] < 1e-8
