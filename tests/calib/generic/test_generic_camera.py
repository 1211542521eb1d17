"""Tests of calib.generic.camera.GenericCamera: interpolation, projection, conversions, .npz files."""
import os

import numpy as np
import pytest

from calib.camera import SphereCamera, angle_between_deg
from calib.errors import InputError
from calib.generic.camera import GenericCamera, classify_centres

FISHEYE = SphereCamera(width=640, height=480, xi=0.9, fx=300, fy=300, cx=320, cy=240, k1=-0.05)
PINHOLE = SphereCamera(width=320, height=240, xi=0.0, fx=250, fy=250, cx=160, cy=120)


def _grid(cam, step):
    u, v = np.meshgrid(np.arange(0, cam.width, step), np.arange(0, cam.height, step))
    return np.stack([u.ravel(), v.ravel()], axis=1).astype(float)


@pytest.fixture(scope="module")
def fisheye_generic():
    return GenericCamera.from_sphere_camera(FISHEYE, _grid(FISHEYE, 20))


def test_from_sphere_camera_rays_at_samples(fisheye_generic):
    g = fisheye_generic
    assert g.kind == "central" and np.allclose(g.centre, 0)
    rays, ok = FISHEYE.unproject(g.pixels)
    assert ok.all()
    o, d, valid = g.rays(g.pixels)
    assert valid.all()
    assert np.abs(d - rays).max() < 1e-15
    assert np.abs(o).max() == 0


def test_interpolation_error_bounded_and_nonzero(fisheye_generic):
    # seed 1: between samples the interpolated ray differs from the model's by a second-order
    # term: at a 20 px spacing and 300 px focal length (0.067 rad between neighbours) the chord
    # error is of the order of the curvature times spacing^2 / 8 -- below 0.2 deg, and not zero
    # for a distorted fisheye (the interpolation is not exact)
    rng = np.random.default_rng(1)
    q = rng.uniform([0, 0], [620, 460], (400, 2))
    _, d, valid = fisheye_generic.rays(q)
    truth, _ = FISHEYE.unproject(q)
    assert valid.all()
    err = angle_between_deg(d, truth)
    assert 1e-4 < err.max() < 0.2
    # halving the spacing reduces the error about fourfold (second order): between 2.5x and 6x
    fine = GenericCamera.from_sphere_camera(FISHEYE, _grid(FISHEYE, 10))
    err_fine = angle_between_deg(fine.rays(q)[1], truth)
    assert 2.5 < np.median(err) / np.median(err_fine) < 6.0


def test_outside_hull_has_no_ray(fisheye_generic):
    _, d, valid = fisheye_generic.rays(np.array([[-5.0, 10.0], [10.0, 500.0], [1e4, 1e4]]))
    assert not valid.any() and np.isnan(d).all()


def test_project_round_trip(fisheye_generic):
    # seed 2: points along interpolated rays project back to their pixels
    rng = np.random.default_rng(2)
    q = rng.uniform([0, 0], [620, 460], (300, 2))
    o, d, _ = fisheye_generic.rays(q)
    X = o + d * rng.uniform(0.2, 5.0, (300, 1))
    px, valid = fisheye_generic.project(X)
    assert valid.all()
    assert np.abs(px - q).max() < 1e-6
    # the sample pixels themselves
    Xs = fisheye_generic.origins + 2.0 * fisheye_generic.directions
    ps, vs = fisheye_generic.project(Xs)
    assert vs.all() and np.abs(ps - fisheye_generic.pixels).max() < 1e-6


def test_project_unseen_points(fisheye_generic):
    # behind the fisheye (outside its field of view), at the centre, not finite
    X = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [0.0, 0.1, 1.0]])
    px, valid = fisheye_generic.project(X)
    assert valid.tolist() == [False, False, False, True]
    assert np.isnan(px[:3]).all() and np.isfinite(px[3]).all()


def test_project_bad_shape(fisheye_generic):
    with pytest.raises(InputError, match=r"\(m, 3\)"):
        fisheye_generic.project(np.zeros((3, 2)))
    with pytest.raises(InputError, match=r"\(m, 2\)"):
        fisheye_generic.rays(np.zeros(3))


def test_from_rig_kinds_and_projection():
    # seed 3: two cameras -> axial (stereo), two at one centre -> central, three off a line ->
    # non-central; rays in the rig frame; a point projects to a pixel whose ray passes through it
    rng = np.random.default_rng(3)
    px = _grid(PINHOLE, 16)
    I, z = np.eye(3), np.zeros(3)
    R2 = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # camera 2 looks along rig +x
    stereo = GenericCamera.from_rig([PINHOLE, FISHEYE], [(I, z), (R2, np.array([0.0, 0, -0.3]))],
                                    [px, _grid(FISHEYE, 40)])
    assert stereo.kind == "axial"
    assert sorted(np.unique(stereo.segments)) == [0, 1]
    c2 = -R2.T @ np.array([0.0, 0, -0.3])
    assert np.allclose(stereo.origins[stereo.segments == 1], c2)
    rays2, _ = FISHEYE.unproject(_grid(FISHEYE, 40))
    assert np.allclose(stereo.directions[stereo.segments == 1], rays2 @ R2)
    assert stereo.pixels[stereo.segments == 1, 0].min() >= PINHOLE.width
    q = np.concatenate([rng.uniform([0, 0], [300, 220], (50, 2)),
                        rng.uniform([PINHOLE.width, 0], [PINHOLE.width + 600, 440], (50, 2))])
    o, d, valid = stereo.rays(q)
    assert valid.all()
    X = o + d * rng.uniform(0.5, 3.0, (100, 1))
    pp, pv = stereo.project(X)
    assert pv.all()
    o2, d2, _ = stereo.rays(pp)
    w = X - o2
    dist = np.linalg.norm(w - np.einsum("ni,ni->n", w, d2)[:, None] * d2, axis=1)
    assert dist.max() < 1e-7
    assert GenericCamera.from_rig([PINHOLE, PINHOLE], [(I, z), (R2, z)], [px, px]).kind == "central"
    three = GenericCamera.from_rig([PINHOLE] * 3, [(I, z), (I, np.array([0.2, 0, 0])), (I, np.array([0, 0.2, 0]))],
                                   [px] * 3)
    assert three.kind == "non-central"


def test_classify_centres():
    assert classify_centres(np.zeros((3, 3))) == "central"
    assert classify_centres(np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]])) == "axial"
    assert classify_centres(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])) == "non-central"
    with pytest.raises(InputError):
        classify_centres(np.zeros((3, 2)))


def test_npz_round_trip(tmp_path, fisheye_generic):
    path = tmp_path / "cam.npz"
    fisheye_generic.save(path)
    assert sorted(os.listdir(tmp_path)) == ["cam.npz"]  # no temporary file left
    g = GenericCamera.load(path)
    for name in ("pixels", "origins", "directions", "segments"):
        assert np.array_equal(getattr(g, name), getattr(fisheye_generic, name))
    assert g.kind == fisheye_generic.kind
    # overwrite atomically with another camera
    other = GenericCamera.from_sphere_camera(PINHOLE, _grid(PINHOLE, 40))
    other.save(str(path))
    assert GenericCamera.load(path).n == other.n


def test_load_bad_files(tmp_path, fisheye_generic):
    with pytest.raises(InputError, match="not found"):
        GenericCamera.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(InputError, match="not a generic camera"):
        GenericCamera.load(junk)
    partial = tmp_path / "partial.npz"
    np.savez(partial, pixels=np.zeros((3, 2)))
    with pytest.raises(InputError, match="lacks"):
        GenericCamera.load(partial)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, format=np.array("something-else"), version=np.array(1), kind=np.array("central"),
             pixels=np.zeros((3, 2)), origins=np.zeros((3, 3)), directions=np.ones((3, 3)),
             segments=np.zeros(3, dtype=np.int64))
    with pytest.raises(InputError, match="format"):
        GenericCamera.load(wrong)
    shapes = tmp_path / "shapes.npz"
    np.savez(shapes, format=np.array("omnisfm-generic-camera"), version=np.array(1),
             kind=np.array("central"), pixels=np.zeros((3, 2)), origins=np.zeros((4, 3)),
             directions=np.ones((3, 3)), segments=np.zeros(3, dtype=np.int64))
    with pytest.raises(InputError, match=r"shapes\.npz.*\(4, 3\)"):
        GenericCamera.load(shapes)


def test_constructor_rejects_bad_input():
    px = np.array([[0.0, 0], [1, 0], [0, 1]])
    o = np.zeros((3, 3))
    d = np.array([[0, 0, 1.0]] * 3)
    with pytest.raises(InputError, match=r"\(2, 3\)"):
        GenericCamera(px, o[:2], d, "central")
    with pytest.raises(InputError, match="kind"):
        GenericCamera(px, o, d, "pinhole")
    with pytest.raises(InputError, match="zero"):
        GenericCamera(px, o, np.zeros((3, 3)), "central")
    with pytest.raises(InputError, match="repeated"):
        GenericCamera(np.zeros((3, 2)), o, d, "central")
    with pytest.raises(InputError, match="finite"):
        GenericCamera(px, o + np.nan, d, "central")
    g = GenericCamera(px, o, 2 * d, "central")
    assert np.allclose(np.linalg.norm(g.directions, axis=1), 1)
    with pytest.raises(InputError, match="none of"):
        GenericCamera.from_sphere_camera(PINHOLE, np.array([[np.nan, 0.0]]))
    with pytest.raises(InputError, match="rotation"):
        GenericCamera.from_rig([PINHOLE], [(2 * np.eye(3), np.zeros(3))], [px])
    with pytest.raises(InputError, match="as many"):
        GenericCamera.from_rig([PINHOLE, PINHOLE], [(np.eye(3), np.zeros(3))], [px])
