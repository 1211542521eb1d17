"""End-to-end runs of the smaller subcommands: detect, target, view."""
import cv2
import numpy as np

from calib.camera.sphere import SphereCamera
from calib.io.correspondences import read_csv
from calib.targets.definitions import load_target
from calib.sim.render import render
from calib.sim.three_planes import look_at
from omnisfm.cli import main
from omnisfm.viz.log import read_entities


def test_detect_writes_csv_pictures_and_recording(tmp_path, capsys):
    cam = SphereCamera(width=500, height=500, xi=0.9, fx=150, fy=150, cx=250, cy=250)
    target = load_target("corner-charuco")
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    R, t = look_at(0.45 * np.ones(3) / np.sqrt(3))
    cv2.imwrite(str(imgs / "a.png"), render(cam, target, R, t, supersample=2, blur_sigma=0.5, noise_sigma=1.0, seed=4))
    assert main(["detect", "--images", str(imgs), "--out", str(tmp_path / "c.csv"), "--rerun", str(tmp_path / "d.rrd")]) == 0
    corr = read_csv(tmp_path / "c.csv")
    assert len(corr) > 60 and set(corr.plane) == {"x0", "y0", "z0"}
    px, valid = cam.project_world(corr.points, R, t)
    assert valid.all() and np.median(np.linalg.norm(px - corr.pixels, axis=1)) < 0.3
    assert (tmp_path / "c_detections" / "a.png").exists()
    assert "/images/a.png/measured" in read_entities(tmp_path / "d.rrd")


def test_target_render_and_list(tmp_path, capsys):
    assert main(["target", "list"]) == 0
    assert "corner-charuco" in capsys.readouterr().out.split()
    assert main(["target", "render", "checkerboard:8x6:0.03", "--out", str(tmp_path / "t.png"), "--dpi", "60"]) == 0
    img = cv2.imread(str(tmp_path / "t.png"), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.min() < 50 and img.max() > 200
    assert main(["target", "render", "nonsense:1", "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()


def test_view_saves_or_refuses_without_display(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["simulate", "--out", str(tmp_path / "s")]) == 0
    assert main(["calibrate", "--correspondences", str(tmp_path / "s" / "correspondences.csv"), "--image-size", "1000",
                 "1000", "--out", str(tmp_path / "c.yaml"), "--rerun", str(tmp_path / "c.rrd")]) == 0
    assert main(["view", str(tmp_path / "c.yaml"), "--save", str(tmp_path / "v.rrd")]) == 0
    ents = read_entities(tmp_path / "v.rrd")
    assert "/world/cameras/img00" in ents and "/camera/rays" in ents
    capsys.readouterr()
    assert main(["view", str(tmp_path / "c.rrd")]) == 2
    assert "no display" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.rrd")]) == 2
    assert main(["calibrate", "--correspondences", str(tmp_path / "s" / "correspondences.csv"), "--image-size", "1000",
                 "1000", "--out", str(tmp_path / "c2.yaml"), "--rerun-spawn"]) == 2
    assert not (tmp_path / "c2.yaml").exists()


def test_reconstruct_from_real_images(tmp_path, capsys):
    """calibrate --images then reconstruct --images on five MiniOmni images (catadioptric, moving
    camera in a static room); skipped without ../shared/datasets."""
    import shutil
    from pathlib import Path

    import pytest

    from calib.io.manifest import real_set

    src = real_set("ocamcalib_miniomni").path()
    if not src.is_dir():
        pytest.skip("../shared/datasets/ocamcalib_miniomni is absent")
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k in (1, 2, 3, 4, 5):
        shutil.copy(src / f"MiniOmni{k}.jpg", imgs)
    assert main(["calibrate", "--images", str(imgs), "--target", "checkerboard:11x7:0.03", "--distortion", "radtan",
                 "--out", str(tmp_path / "c.yaml")]) == 0
    capsys.readouterr()
    assert main(["reconstruct", "--calib", str(tmp_path / "c.yaml"), "--images", str(imgs),
                 "--out", str(tmp_path / "recon")]) == 0
    out = capsys.readouterr().out
    assert "images registered 5" in out
    from omnisfm.io.reconstruction import read

    rec = read(tmp_path / "recon")
    assert len(rec.track_ids) > 150 and rec.summary["refinement"]["final_rms_px"] < 1.5
