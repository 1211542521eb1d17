"""Corner detection on rendered catadioptric images and on a real data set; bad input."""
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.camera import so3
from calib.camera.sphere import SphereCamera
from calib.io.correspondences import read_csv, write_csv
from calib.errors import InputError
from calib.detect import (
    aruco_detector, charuco_geometry, detect_charuco_opencv, detect_image, detect_images, draw_detections,
    estimate_mirror_mask,
)
from calib.targets.definitions import load_target
from calib.sim.render import render, trace, visible_markers
from calib.sim.three_planes import camera_pose, look_at
from calib.io.manifest import data_root

DATASETS = data_root()
CATA = SphereCamera(width=1000, height=1000, xi=0.9, fx=300, fy=300, cx=500, cy=500, k1=-0.05, k2=0.01,
                    p1=0.001, p2=-0.001, tilt_x=0.01)
MIRROR, BLIND = 480.0, 60.0
POSES = {"a": camera_pose(0.5, 60, azimuth_deg=30), "b": camera_pose(0.55, 30, azimuth_deg=120)}


@pytest.fixture(scope="module")
def scenes():
    tgt = load_target()
    out = {}
    for name, (R, t) in POSES.items():
        im = render(CATA, tgt, R, t, supersample=2, blur_sigma=0.7, noise_sigma=2.0, vignetting=0.3,
                    mirror_radius=MIRROR, blind_radius=BLIND, seed=1)
        out[name] = (R, t, im)
    return tgt, out


def fully_visible_corners(tgt, R, t, margin=10.0, min_border_px=3.0):
    """Corners of the squares of markers whose four corners are visible (inside the mirror, outside
    the blind spot, unoccluded), themselves inside the mirror by `margin` and with a projected white
    border (corner to marker edge) of at least min_border_px."""
    expected = set()
    for f in tgt.faces:
        geo, inner = charuco_geometry(f)
        bo = 0.5 * (f.square - f.marker)
        for mid, (obj, near) in geo.items():
            P = np.c_[obj, np.zeros(4)] @ f.R_target_from_face.T + f.t_target_from_face
            px, ok = CATA.project_world(P, R, t)
            r = np.hypot(px[:, 0] - CATA.cx, px[:, 1] - CATA.cy)
            if not (ok.all() and np.all(r < MIRROR - 5) and np.all(r > BLIND + 5)):
                continue
            idx, _, _, _ = trace(CATA, tgt, R, t, px)
            if not all(i >= 0 and tgt.faces[i].label == f.label for i in idx):
                continue
            for j in near:
                q = inner[j]
                Q = np.array([[q[0] + dx, q[1] + dy, 0] for dx, dy in ((0, 0), (bo, 0), (0, bo), (-bo, 0), (0, -bo))])
                qp, _ = CATA.project_world(Q @ f.R_target_from_face.T + f.t_target_from_face, R, t)
                b = np.min(np.linalg.norm(qp[1:] - qp[0], axis=1))
                rq = np.hypot(qp[0, 0] - CATA.cx, qp[0, 1] - CATA.cy)
                if b >= min_border_px and BLIND + margin < rq < MIRROR - margin:
                    expected.add(int(f.corner_ids[j]))
    return expected


@pytest.mark.parametrize("scene", sorted(POSES))
def test_charuco_detection_on_rendered_catadioptric_image(scenes, scene):
    tgt, sc = scenes
    R, t, im = sc[scene]
    det = detect_image(im, tgt)
    assert det.status == "ok"
    truth, _ = CATA.project_world(tgt.points, R, t)
    err = np.linalg.norm(det.pixels - truth[det.ids], axis=1)
    expected = fully_visible_corners(tgt, R, t)
    found = set(det.ids.tolist())
    missing = expected - found
    # Measured (1000 x 1000, xi 0.9, fx 300): scene a 85 corners, median 0.071 px, max 0.37 px,
    # none of 85 expected missing; scene b 91 corners, median 0.063 px, max 0.28 px, none of 89.
    print(f"scene {scene}: {len(found)} corners, median {np.median(err):.3f} px, max {err.max():.3f} px, "
          f"{len(missing)} of {len(expected)} fully visible missing {sorted(missing)}")
    assert len(expected) > 60
    assert len(missing) <= 0.03 * len(expected)
    assert np.median(err) < 0.15 and err.max() < 0.6
    assert set(det.labels) == {"x0", "y0", "z0"}
    pts, labels = tgt.lookup(det.ids)
    assert np.array_equal(det.points, pts) and list(det.labels) == list(labels)
    assert len(np.unique(det.ids)) == len(det.ids)


def test_no_fully_visible_marker_missed_at_800_px():
    """800 x 800, f 240, xi 0.9 (markers of 9 to 16 px, about 2 px per code cell), two views of
    scripts/rendered_calibration.py, noise seed 1: ArUco alone misses 57 (first view) and 48, 102
    and 117 (second); the marker retry finds every fully visible marker, with its corners near
    the truth, and reports no marker that is not visible, no id twice and none misplaced."""
    tgt = load_target("corner-charuco")
    cam = SphereCamera(width=800, height=800, xi=0.9, fx=240, fy=240, cx=402.3, cy=398.3)
    rim, blind = 392.0, 40.0
    aruco_missed = 0
    for c in ([1, 1, 1.1], [1.15, 0.95, 1]):
        R, t = look_at(0.45 * np.array(c) / np.linalg.norm(c))
        im = render(cam, tgt, R, t, supersample=2, blur_sigma=0.6, noise_sigma=2.0, mirror_radius=rim,
                    blind_radius=blind, seed=1)
        det = detect_image(im, tgt)
        vis = visible_markers(cam, tgt, R, t, rim, blind, margin_px=4.0)
        partly = visible_markers(cam, tgt, R, t, rim, blind, partly=True)
        found = [int(m) for m in det.marker_ids]
        assert len(vis) == 108 and vis <= set(found), sorted(vis - set(found))
        assert set(found) <= partly and len(found) == len(set(found))
        for m, mc in zip(found, det.marker_corners):
            f = tgt.faces[[k for k, fc in enumerate(tgt.faces) if m in fc.marker_ids][0]]
            obj = np.asarray(f.charuco_board().getObjPoints())[list(f.marker_ids).index(m)]
            truth, _ = cam.project_world(obj @ f.R_target_from_face.T + f.t_target_from_face, R, t)
            assert np.linalg.norm(mc - truth, axis=1).max() < 4.0, m  # ArUco's corners are up to 3 px off
        _, ids, _ = aruco_detector("DICT_4X4_250").detectMarkers(im)
        aruco_missed += len(vis - set(np.ravel(ids).tolist()))
    assert aruco_missed >= 3  # the case the retry is for


def test_more_corners_than_plain_charuco_detector(scenes):
    tgt, sc = scenes
    for R, t, im in sc.values():
        ours = detect_image(im, tgt)
        n_ocv = sum(len(detect_charuco_opencv(im, f)[0]) for f in tgt.faces)
        assert ours.n_corners >= n_ocv


def test_mirror_mask_estimate(scenes):
    _, sc = scenes
    mask, circle = estimate_mirror_mask(sc["a"][2])
    cx, cy, r = circle
    assert abs(cx - 500) < 2 and abs(cy - 500) < 2 and abs(r - MIRROR) < 3
    assert mask[500, 500] == 0 and mask[500, 500 + int(BLIND) + 10] > 0  # the blind spot is masked
    assert mask[5, 5] == 0
    flat = np.full((100, 120), 128, np.uint8)
    assert estimate_mirror_mask(flat) == (None, None)


def test_detect_images_folder_report_csv_and_drawing(scenes, tmp_path):
    tgt, sc = scenes
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), sc["a"][2])
    cv2.imwrite(str(folder / "blank.png"), np.full((1000, 1000), 90, np.uint8))
    (folder / "broken.jpg").write_bytes(b"not a jpeg")
    (folder / "notes.txt").write_text("ignored")
    calls = []
    corr, report = detect_images(folder, "corner-charuco", progress=lambda i, n, name: calls.append((i, n, name)))
    assert [c[2] for c in calls] == ["a.png", "blank.png", "broken.jpg"]
    by = {d.name: d for d in report.images}
    assert by["a.png"].status == "ok" and by["a.png"].n_corners > 60
    assert by["blank.png"].status == "nothing detected"
    assert by["broken.jpg"].status == "unreadable"
    assert report.n_usable == 1 and "a.png" in str(report) and "unusable" in str(report)
    assert set(corr.image) == {"a.png"} and len(corr) == by["a.png"].n_corners
    write_csv(tmp_path / "c.csv", corr)
    back = read_csv(tmp_path / "c.csv")
    assert np.allclose(back.pixels, corr.pixels) and list(back.plane) == list(corr.plane)
    pic = draw_detections(sc["a"][2], by["a.png"])
    assert pic.shape == (1000, 1000, 3) and pic.dtype == np.uint8
    assert report.as_dict()["images"]["blank.png"]["status"] == "nothing detected"


def test_checkerboard_orientation_is_resolved():
    """A 7 x 6 board (8 x 7 squares) seen upside down still gets the target's corner ids."""
    cam = SphereCamera(width=400, height=300, xi=0.9, fx=250, fy=250, cx=200, cy=150)
    tgt = load_target("checkerboard:7x6:0.03")
    for roll in (0, 180):
        R = so3.rot_z(np.deg2rad(roll)) @ so3.exp(np.array([0.2, -0.1, 0]))
        t = -R @ np.array([0.12, 0.105, -0.25])
        im = render(cam, tgt, R, t, supersample=2, blur_sigma=0.7, background="plain")
        det = detect_image(im, tgt, mask=False)
        truth, _ = cam.project_world(tgt.points, R, t)
        assert det.n_corners == 42 and not det.notes
        assert np.linalg.norm(det.pixels - truth[det.ids], axis=1).max() < 0.6


def test_even_checkerboard_is_flagged_ambiguous():
    cam = SphereCamera(width=400, height=300, xi=0.9, fx=250, fy=250, cx=200, cy=150)
    tgt = load_target("checkerboard:6x4:0.03")
    R = so3.exp(np.array([0.2, -0.1, 0]))
    im = render(cam, tgt, R, -R @ np.array([0.105, 0.075, -0.25]), supersample=2, blur_sigma=0.7, background="plain")
    det = detect_image(im, tgt, mask=False)
    assert det.n_corners == 24 and any("ambiguous 180" in n for n in det.notes)


def test_bad_input(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images"):
        detect_images(empty, "corner-charuco")
    with pytest.raises(InputError, match="no such"):
        detect_images(tmp_path / "missing", "corner-charuco")
    with pytest.raises(InputError, match="no such image"):
        detect_images([tmp_path / "missing.png"], "corner-charuco")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    cv2.imwrite(str(mixed / "a.png"), np.zeros((40, 50), np.uint8))
    cv2.imwrite(str(mixed / "b.png"), np.zeros((40, 60), np.uint8))
    with pytest.raises(InputError, match="all images must have one size") as e:
        detect_images(mixed, "corner-charuco")
    assert "\n" not in str(e.value)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.png").write_bytes(b"garbage")
    with pytest.raises(InputError, match="can be read"):
        detect_images(bad, "corner-charuco")
    with pytest.raises(InputError, match="mask is"):
        detect_images([mixed / "a.png"], "corner-charuco", mask=np.ones((10, 10), bool))
    with pytest.raises(InputError):
        detect_images([mixed / "a.png"], "no-such-target")


@pytest.mark.skipif(not (DATASETS / "ocamcalib_vmr").is_dir(), reason="shared data set ocamcalib_vmr absent")
def test_real_catadioptric_checkerboard_ocamcalib_vmr():
    """OCamCalib VMRImage: 7 x 6 inner corners, 30 mm squares (SOURCE.txt)."""
    folder = DATASETS / "ocamcalib_vmr"
    paths = [folder / f"VMRImage{i}.jpg" for i in (0, 3, 7)]
    corr, report = detect_images(paths, "checkerboard:7x6:0.03")
    assert report.n_usable == 3, str(report)
    assert "auto (circle" in report.mask
    for d in report.images:
        assert d.n_corners == 42 and not d.notes  # 8 x 7 squares: ordering resolved
        # Order-free agreement with OpenCV's classic detector plus cornerSubPix.
        g = cv2.imread(str(d.path), cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (7, 6))
        assert ok
        c = cv2.cornerSubPix(g, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01))
        dist = np.linalg.norm(d.pixels[:, None, :] - c.reshape(1, -1, 2), axis=2).min(axis=1)
        assert np.median(dist) < 0.5 and dist.max() < 1.5
        # Square (0, 0) is black: the cell diagonally outside corner 0 is darker than the one
        # outside the last corner.
        G = d.pixels.reshape(6, 7, 2)
        a = G[0, 0] + 0.5 * ((G[0, 0] - G[0, 1]) + (G[0, 0] - G[1, 0]))
        b = G[-1, -1] + 0.5 * ((G[-1, -1] - G[-1, -2]) + (G[-1, -1] - G[-2, -1]))
        assert g[int(a[1]), int(a[0])] < g[int(b[1]), int(b[0])]
    assert len(corr) == 126 and np.allclose(corr.points[:, 2], 0)
    assert np.allclose(corr.points[1] - corr.points[0], [0.03, 0, 0])
