"""Synthetic renderer: ray geometry, rendered corner positions, masks, determinism, speed."""

import cv2
import numpy as np
import pytest

from calib.camera import so3
from calib.camera.sphere import SphereCamera
from calib.targets.definitions import load_target
from calib.sim.render import render, trace, visible_corners
from calib.sim.three_planes import camera_pose

CATA = SphereCamera(width=320, height=240, xi=0.9, fx=278, fy=274, cx=161.3, cy=118.7, k1=-0.05, k2=0.01,
                    p1=0.001, p2=-0.0005, tilt_x=0.01, tilt_y=-0.01)
BOARD_POSE = (so3.exp(np.array([0.15, -0.2, 0.1])), np.array([0.12, 0.1, -0.25]))


def _pose():
    R, C = BOARD_POSE
    return R, -R @ C


def test_trace_hits_the_projected_corners():
    """Ray-face intersection directly: the ray through a corner's projection hits that corner."""
    for name, (R, t) in [("corner-charuco", camera_pose(0.6, 40, azimuth_deg=30)),
                         ("checkerboard:4x3:0.05", _pose())]:
        tgt = load_target(name)
        cam = CATA if name.startswith("checker") else CATA.replace(width=1000, height=1000, cx=500, cy=500, fx=300,
                                                                     fy=300)
        px, ok = cam.project_world(tgt.points, R, t)
        ok &= cam.in_image(px)
        assert ok.sum() >= 10
        idx, xy, val, rok = trace(cam, tgt, R, t, px[ok])
        labels = np.array([tgt.faces[i].label if i >= 0 else "" for i in idx], dtype=object)
        hit_own = labels == tgt.labels[ok]
        assert hit_own.mean() > 0.8  # the rest are hidden behind another face
        face_pts = np.vstack([tgt.face(lab).corners_face[list(tgt.face(lab).corner_ids).index(i)]
                              for lab, i in zip(tgt.labels[ok][hit_own], tgt.ids[ok][hit_own])])
        assert np.max(np.abs(xy[hit_own] - face_pts[:, :2])) < 1e-9


def test_rendered_checkerboard_corners_land_where_project_says():
    tgt = load_target("checkerboard:4x3:0.05")
    R, t = _pose()
    cam = CATA.replace(fx=CATA.fx * 1.6, fy=CATA.fy * 1.6)
    im = render(cam, tgt, R, t, supersample=6, blur_sigma=1.0, background="plain")
    gt, ok = cam.project_world(tgt.points, R, t)
    assert ok.all() and cam.in_image(gt, margin=-15).all()
    c = (gt + 0.6).astype(np.float32).reshape(-1, 1, 2)  # start 0.85 px away
    cv2.cornerSubPix(im, c, (7, 7), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))
    err = np.linalg.norm(c.reshape(-1, 2) - gt, axis=1)
    # Measured: mean 0.025 px, max 0.057 px (6 x 6 supersampling quantises the edges a little).
    assert err.mean() < 0.05 and err.max() < 0.1, err


def test_render_board_colours_and_orientation():
    """Square (0, 0) of a checkerboard is black, and the image is the board seen from the front."""
    tgt = load_target("checkerboard:4x3:0.05")
    R, t = _pose()
    im = render(CATA, tgt, R, t, supersample=2, background="plain", black=20, white=220)
    G, _ = CATA.project_world(np.array([[0.025, 0.025, 0], [0.075, 0.025, 0], [0.025, 0.075, 0]]), R, t)
    vals = [im[int(round(v)), int(round(u))] for u, v in G]
    assert vals[0] < 60 and vals[1] > 180 and vals[2] > 180


def test_catadioptric_mask_and_determinism():
    cam = CATA.replace(width=200, height=200, cx=100, cy=100, fx=90, fy=90)
    tgt = load_target()
    R, t = camera_pose(0.6, 0)
    kw = dict(supersample=1, mirror_radius=90, blind_radius=15, noise_sigma=3.0, vignetting=0.3, blur_sigma=0.8)
    a = render(cam, tgt, R, t, seed=4, **kw)
    b = render(cam, tgt, R, t, seed=4, **kw)
    c = render(cam, tgt, R, t, seed=5, **kw)
    assert a.shape == (200, 200) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a[2, 2] < 20 and a[100, 100] < 20  # outside the mirror, blind spot
    assert a[100, 100 + 50].std() >= 0 and a[40:160, 40:160].max() > 150
    plain = render(cam, tgt, R, t, supersample=1, background="plain", background_level=77)
    assert np.median(plain) == 77


def test_visible_corners_respects_mask():
    cam = CATA.replace(width=400, height=400, cx=200, cy=200, fx=120, fy=120)
    tgt = load_target()
    R, t = camera_pose(0.6, 0)
    ids, labels, px, P = visible_corners(cam, tgt, R, t, mirror_radius=180, blind_radius=30)
    r = np.hypot(px[:, 0] - 200, px[:, 1] - 200)
    assert len(ids) > 50 and np.all((r < 180) & (r > 30))
    assert set(labels) == {"x0", "y0", "z0"}


def test_bad_arguments():
    with pytest.raises(ValueError):
        render(CATA, load_target(), *_pose(), supersample=0)
    with pytest.raises(ValueError):
        render(CATA, load_target(), *_pose(), background="sky")
