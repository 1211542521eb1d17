"""Calibration from rendered images of the default target (seeded renders with blur and noise),
and the image-input errors of the calibrate and detect commands."""
import cv2
import numpy as np
import pytest

from calib import calibrate as C
from calib import image_calibration as IC
from calib.camera.sphere import SphereCamera, ray_angles_deg
from calib.targets.definitions import load_target
from calib.sim.render import render
from calib.sim.three_planes import look_at
from omnisfm.cli import main


def _render_set(folder, cam, centres, seed):
    target = load_target("corner-charuco")
    for k, c in enumerate(centres):
        R, t = look_at(c)
        img = render(cam, target, R, t, supersample=2, blur_sigma=0.6, noise_sigma=2.0, vignetting=0.15,
                     mirror_radius=0.49 * cam.width, blind_radius=0.05 * cam.width, seed=seed + k)
        cv2.imwrite(str(folder / f"v{k}.png"), img)
    return target


def _ray_errors_deg(a: SphereCamera, b: SphereCamera, radius: float):
    u, v = np.meshgrid(np.linspace(0, a.width - 1, 40), np.linspace(0, a.height - 1, 40))
    px = np.c_[u.ravel(), v.ravel()]
    return ray_angles_deg(a, b, px[np.hypot(px[:, 0] - a.cx, px[:, 1] - a.cy) < radius])


@pytest.mark.parametrize("xi,f,n_views", [(0.9, 200.0, 2), (1.0, 180.0, 3)])
def test_rendered_images_calibrate_to_the_truth(tmp_path, xi, f, n_views):
    cam = SphereCamera(width=640, height=640, xi=xi, fx=f, fy=f, cx=322.0, cy=318.0)
    d = 0.45
    centres = [d * np.array(v) / np.linalg.norm(v) for v in ([1, 1, 1.1], [1.15, 0.95, 1], [0.9, 1.2, 1])][:n_views]
    target = _render_set(tmp_path, cam, centres, seed=50)
    res = IC.run(IC.ImageCalibrationOptions(calibration=C.CalibrationOptions(width=640, height=640)), tmp_path, target)
    assert not res.unusable and len(res.correspondences) > 80 * n_views
    est = res.result
    for name in ("xi", "fx", "fy", "cx", "cy"):
        assert abs(getattr(est.camera, name) - getattr(cam, name)) < 3 * est.std[name], name
    # Over the disc the target covers the ray errors are at the noise floor the reported
    # uncertainty predicts: near the centre 1 px is (1 + xi) / f rad, so the principal point's
    # 1-sigma alone gives floor = |sigma_c| (1 + xi) / f. (On these 640 px images that is about
    # 0.03 deg; the 0.02 deg needs larger images or more views.)
    reach = np.hypot(*(res.correspondences.pixels - [cam.cx, cam.cy]).T).max()
    ang = _ray_errors_deg(cam, est.camera, reach)
    floor = np.degrees(np.hypot(est.std["cx"], est.std["cy"]) * (1 + xi) / f)
    assert np.median(ang) < 3 * floor and ang.max() < 6 * floor, (np.median(ang), floor)
    assert 0.05 < est.rms_px < 0.3


def _write(folder, name, img):
    folder.mkdir(exist_ok=True)
    cv2.imwrite(str(folder / name), img)


@pytest.mark.parametrize("case", ["empty", "unreadable", "bad target", "nothing detected", "mixed sizes", "missing"])
def test_image_input_errors(tmp_path, capsys, case):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    target = None
    if case == "unreadable":
        (imgs / "a.png").write_bytes(b"not a png")
    elif case == "bad target":
        _write(imgs, "a.png", np.zeros((50, 50), np.uint8))
        target = tmp_path / "t.yaml"
        target.write_text("faces: [{label: x, type: charuco, squares: [7], square: -1}]\n")
    elif case == "nothing detected":
        _write(imgs, "a.png", np.full((120, 160), 128, np.uint8))
        _write(imgs, "b.png", np.full((120, 160), 90, np.uint8))
    elif case == "mixed sizes":
        _write(imgs, "a.png", np.zeros((50, 50), np.uint8))
        _write(imgs, "b.png", np.zeros((60, 50), np.uint8))
    elif case == "missing":
        imgs = tmp_path / "nope"
    extra = ["--target", str(target)] if target else []
    for cmd in (["calibrate", "--images", str(imgs), "--out", str(tmp_path / "c.yaml")],
                ["detect", "--images", str(imgs), "--out", str(tmp_path / "c.csv")]):
        rc = main(cmd + extra)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2, (case, cmd[0], err)
        assert len(err) == 1 and err[0].startswith("omnisfm: error:"), err
    assert not (tmp_path / "c.yaml").exists() and not (tmp_path / "c.csv").exists()
    assert not (tmp_path / "c_detections").exists()
