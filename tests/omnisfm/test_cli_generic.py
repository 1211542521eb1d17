"""The generic-calibration commands: camera-type, calibrate-generic, generic-correspondences and
view of a generic camera (seeded synthetic data; rendered checkerboard images)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.camera import SphereCamera
from calib.generic.camera import GenericCamera
from calib.generic.dense import synthetic_correspondences
from calib.generic.io import read_correspondences, write_correspondences
from omnisfm.cli import main


@pytest.fixture(scope="module")
def exact_csv(tmp_path_factory):
    rng = np.random.default_rng(23)
    P, cam, poses = synthetic_correspondences("axial-stereo", 40, 3, rng, planar=False)
    f = tmp_path_factory.mktemp("generic") / "exact.csv"
    write_correspondences(f, P, pixels=np.stack([np.arange(40.0), np.zeros(40)], axis=1))
    return f


def test_camera_type_last_line_is_verdict(exact_csv, capsys):
    assert main(["camera-type", "--correspondences", str(exact_csv)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[-1] == "axial"
    assert any(line.split()[:1] == ["central"] for line in out) and "BIC" in out[1]


def test_calibrate_generic_writes_camera(exact_csv, tmp_path, capsys):
    out = tmp_path / "cam.npz"
    assert main(["calibrate-generic", "--correspondences", str(exact_csv), "--model", "axial", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RMS point-ray distance" in text and "view 2" in text
    cam = GenericCamera.load(out)
    assert cam.kind == "axial" and cam.n == 40
    rrd = tmp_path / "cam.rrd"
    assert main(["view", str(out), "--save", str(rrd)]) == 0 and rrd.stat().st_size > 0


def test_bad_correspondences_exit_2(tmp_path, capsys):
    f = tmp_path / "bad.csv"
    f.write_text("sample,view,X,Y,Z\n0,0,1,2,3\n0,1,1,2,3\n1,0,1,2,3\n1,1,1,2,3\n")
    assert main(["camera-type", "--correspondences", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "need at least 3" in err[0]
    out = tmp_path / "c.npz"
    assert main(["calibrate-generic", "--correspondences", str(f), "--model", "central", "--out", str(out)]) == 2
    assert not out.exists()


def test_generic_correspondences_from_rendered_images(tmp_path, capsys):
    import cv2

    from calib.sim.render import render

    cam = SphereCamera(width=320, height=240, xi=0.0, fx=260, fy=260, cx=160, cy=120)
    rng = np.random.default_rng(22)
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k in range(3):
        R = Rotation.from_rotvec(rng.normal(scale=0.2, size=3)).as_matrix()
        t = np.array([-0.135, -0.105, 0.42]) + rng.normal(scale=0.02, size=3)
        cv2.imwrite(str(imgs / f"im{k}.png"), render(cam, "checkerboard:10x8:0.03", R, t, supersample=1))
    out = tmp_path / "dense.csv"
    assert main(["generic-correspondences", "--images", str(imgs), "--target", "checkerboard:10x8:0.03",
                 "--out", str(out), "--step", "16"]) == 0
    c = read_correspondences(out)
    assert c.planar and c.has_pixels and c.points.shape[1] == 3 and len(c.samples) >= 40
    assert main(["camera-type", "--correspondences", str(out)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "central"
