"""calib.generic.camera_type: camera-type detection on seeded synthetic data (0.1 px equivalent
noise: 0.1 / 300 m at 1 m) and exact data, planar and 3D objects."""
import numpy as np
import pytest

from calib.errors import InputError
from calib.generic.camera_type import (
    MODELS,
    axis_from_rays,
    calibrate_model,
    detect_camera_type,
    model_parameters,
)
from calib.generic.dense import synthetic_correspondences
from calib.generic.synthetic import calibration_errors

NOISE = 0.1 / 300.0


@pytest.mark.parametrize("planar", [False, True])
@pytest.mark.parametrize("name, kind", [("central", "central"), ("axial-stereo", "axial"),
                                        ("non-central-random", "non-central")])
def test_verdict_under_noise(name, kind, planar):
    rng = np.random.default_rng(11)
    P, cam, poses = synthetic_correspondences(name, 100, 3, rng, planar=planar, noise=NOISE)
    res = detect_camera_type(P)
    assert res.verdict == kind
    assert res.planar == planar and res.n_samples == 100 and res.n_views == 3
    assert 0.5 * NOISE < res.sigma < 1.5 * NOISE
    ev = {e.model: e for e in res.evidence}
    assert ev["central"].rss >= ev["axial"].rss * 0.999 >= ev["non-central"].rss * 0.998
    assert min(MODELS, key=lambda k: ev[k].bic) == kind
    true = ev[kind]
    assert true.rms < 1.5 * NOISE


def test_exact_data_ranks_and_verdict():
    rng = np.random.default_rng(12)
    P, cam, poses = synthetic_correspondences("central", 60, 3, rng, planar=False)
    res = detect_camera_type(P)
    ev = {e.model: e for e in res.evidence}
    assert res.verdict == "central"
    assert ev["central"].linear_ok and ev["central"].null_dim == 1 and ev["central"].n_coefficients == 12
    assert ev["non-central"].null_dim == 5 and ev["non-central"].n_coefficients == 30  # Table 6: NS
    assert not ev["non-central"].linear_ok
    assert ev["central"].rms < 1e-9


def test_calibrate_model_recovers_truth():
    rng = np.random.default_rng(13)
    P, cam, poses = synthetic_correspondences("axial-stereo", 60, 3, rng, planar=True)
    cal = calibrate_model(P, "axial")
    assert cal.ok and cal.kind == "axial" and cal.rms_distance < 1e-8
    err = calibration_errors(cal, cam, poses, oriented=False)
    assert err["rot_deg"] < 1e-6 and err["ray_deg"] < 1e-6


def test_axis_from_rays_exact():
    rng = np.random.default_rng(14)
    p, a = np.array([0.1, -0.2, 0.3]), np.array([0.6, 0.0, 0.8])
    o = p + rng.uniform(-1, 1, (20, 1)) * a
    u = rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    q, b = axis_from_rays(o + 0.7 * u, u)
    assert abs(abs(b @ a) - 1) < 1e-12
    assert np.linalg.norm(np.cross(q - p, a)) < 1e-12


def test_bad_input():
    with pytest.raises(InputError, match="at least 3 views"):
        detect_camera_type(np.zeros((10, 2, 3)))
    P = np.random.default_rng(0).normal(size=(10, 3, 3))
    P[:, 0, 2] = 0
    with pytest.raises(InputError, match="mix planar"):
        detect_camera_type(P)
    P[0, 1, 1] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        detect_camera_type(P)
    with pytest.raises(InputError):
        model_parameters("pinhole", 10, 3)


@pytest.mark.parametrize("planar", [False, True])
def test_five_views_exact(planar):
    # seed 15: views 3 and 4 get their poses from the rays (view_pose); the truth comes back
    # exactly. Planar: exact axial data leave the non-central planar tensor rank deficient (Table
    # 6: 2/14), so the start comes from the pixel clusters (the two cameras' pixels apart)
    rng = np.random.default_rng(15)
    P, cam, poses = synthetic_correspondences("axial-stereo", 60, 5, rng, planar=planar)
    c2 = np.linalg.norm(cam.origins, axis=1) > 1e-9
    px = rng.uniform(0, 500, (60, 2)) + np.where(c2, 1000.0, 0.0)[:, None] * [1, 0]
    cal = calibrate_model(P, "axial", pixels=px if planar else None)
    assert cal.ok and cal.R_obj_from_ref.shape == (5, 3, 3) and cal.rms_distance < 1e-9
    err = calibration_errors(cal, cam, poses, oriented=False)
    assert err["rot_deg"] < 1e-6 and err["trans"] < 1e-8


def test_pixel_cluster_starts_side_by_side_rig():
    # seed 16: a stereo pair shown side by side (camera 2's pixels shifted by 1000 px); with the
    # pixels, the central calibration of each half is a start, and the verdict is axial
    rng = np.random.default_rng(16)
    P, cam, poses = synthetic_correspondences("axial-stereo", 100, 3, rng, planar=True, noise=NOISE)
    c2 = np.linalg.norm(cam.origins, axis=1) > 1e-9
    px = rng.uniform(0, 500, (100, 2)) + np.where(c2, 1000.0, 0.0)[:, None] * [1, 0]
    res = detect_camera_type(P, pixels=px)
    assert res.verdict == "axial"
    with pytest.raises(InputError):
        detect_camera_type(P, pixels=px[:10])
