"""End-to-end runs of `omnisfm simulate` and `omnisfm calibrate`, and every kind of bad input."""
import numpy as np
import pytest
import yaml

from calib.io.calibration import read_calibration
from omnisfm.cli import main
from omnisfm.viz.log import read_entities

HEADER = "image,plane,X,Y,Z,u,v\n"


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    assert main(["simulate", "--out", str(d), "--images", "2", "--seed", "4"]) == 0
    return d


def test_simulate_then_calibrate(sim_dir, tmp_path, capsys):
    out = tmp_path / "calib.yaml"
    rrd = tmp_path / "calib.rrd"
    rc = main(["calibrate", "--correspondences", str(sim_dir / "correspondences.csv"), "--image-size", "1000", "1000",
               "--out", str(out), "--rerun", str(rrd)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS" in text and "xi" in text and "+-" in text
    cam, d = read_calibration(out)
    truth = yaml.safe_load((sim_dir / "truth.yaml").read_text())
    for k in ("xi", "fx", "fy", "cx", "cy"):
        assert abs(d[k] - truth[k]) < 4 * d["std"][k]
    assert set(d["images"]) == {"img00", "img01"}
    R = np.array(d["images"]["img00"]["R_cam_from_world"])
    np.testing.assert_allclose(R, np.array(truth["images"]["img00"]["R_cam_from_world"]), atol=5e-3)
    for key in ("model", "image_width", "image_height", "skew", "k1", "k2", "p1", "p2", "tilt_x", "tilt_y", "rms_px"):
        assert key in d
    # reading back gives the same camera
    assert cam.params.tolist() == [d[k] for k in ("xi", "fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2",
                                                   "tilt_x", "tilt_y")]
    ents = read_entities(rrd)
    assert ents["/world/target/points"] == 1
    assert {"/world/cameras/img00", "/world/cameras/img01", "/images/img00/residuals"} <= set(ents)
    assert ents["/plots/calibration/cost"] >= 3


def test_calibrate_with_distortion_option(sim_dir, tmp_path):
    out = tmp_path / "c.yaml"
    assert main(["calibrate", "--correspondences", str(sim_dir / "correspondences.csv"), "--image-size", "1000", "1000",
                 "--out", str(out), "--distortion", "radtan", "--robust", "--report", str(tmp_path / "rep")]) == 0
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["ray_error.png", "residual_radius.png",
                                                                   "residuals.png", "rms_per_image.png"]
    _, d = read_calibration(out)
    assert {"k1", "k2", "p1", "p2"} <= set(d["std"])


def _rows(sim_dir):
    return (sim_dir / "correspondences.csv").read_text().splitlines()


def _bad_cases(sim_dir):
    rows = _rows(sim_dir)
    body = rows[1:]
    img0 = [r for r in body if r.startswith("img00,")]
    cases = {
        "few points": (HEADER + "\n".join(img0[:19]) + "\n", "at least 20"),
        "one plane": (HEADER + "\n".join(r for r in img0 if ",x0," in r) + "\n", "one plane"),
        "two planes": (HEADER + "\n".join(r for r in img0 if ",z0," not in r) + "\n", "two planes"),
        "nan": (HEADER + "\n".join(img0[:-1] + [img0[-1].rsplit(",", 1)[0] + ",nan"]) + "\n", "non-finite"),
        "inf": (HEADER + "\n".join(img0[:-1] + [img0[-1].replace(",0.0,", ",inf,", 1)]) + "\n", "non-finite"),
        "duplicate": (HEADER + "\n".join(img0 + [img0[5]]) + "\n", "duplicate"),
        "missing column": ("image,plane,X,Y,Z,u\n" + "\n".join(r.rsplit(",", 1)[0] for r in img0) + "\n", "missing column"),
        "extra column": ("image,plane,X,Y,Z,u,v,w\n" + "\n".join(r + ",1" for r in img0) + "\n", "unexpected column"),
        "ragged row": (HEADER + "\n".join(img0 + ["img00,x0,1,2"]) + "\n", "fields"),
        "non-numeric": (HEADER + "\n".join(img0 + ["img00,x0,a,0,0,1,1"]) + "\n", "non-numeric"),
        "far outside": (HEADER + "\n".join(img0 + ["img00,x0,0.3,0.3,0.3,5000,10"]) + "\n", "outside"),
        "empty": ("", "empty"),
        "header only": (HEADER, "no data rows"),
        "binary": (b"\xff\xfe\x00garbage", "cannot read"),
    }
    return cases


@pytest.mark.parametrize("case", ["few points", "one plane", "two planes", "nan", "inf", "duplicate", "missing column",
                                  "extra column", "ragged row", "non-numeric", "far outside", "empty", "header only",
                                  "binary"])
def test_bad_correspondences(sim_dir, tmp_path, capsys, case):
    content, expected = _bad_cases(sim_dir)[case]
    f = tmp_path / "bad.csv"
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    out = tmp_path / "calib.yaml"
    rc = main(["calibrate", "--correspondences", str(f), "--image-size", "1000", "1000", "--out", str(out),
               "--rerun", str(tmp_path / "x.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("omnisfm: error:") and expected in err[0], err
    assert not out.exists() and not (tmp_path / "x.rrd").exists()
    assert list(tmp_path.iterdir()) == [f]


@pytest.mark.parametrize("size", [["0", "1000"], ["-5", "100"]])
def test_bad_image_size(sim_dir, tmp_path, capsys, size):
    rc = main(["calibrate", "--correspondences", str(sim_dir / "correspondences.csv"), "--image-size", *size,
               "--out", str(tmp_path / "c.yaml")])
    assert rc == 2 and "image size" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


def test_unreadable_file(tmp_path, capsys):
    rc = main(["calibrate", "--correspondences", str(tmp_path / "missing.csv"), "--image-size", "10", "10",
               "--out", str(tmp_path / "c.yaml")])
    assert rc == 2 and "cannot read" in capsys.readouterr().err


def test_tilt_with_radtan_refused(sim_dir, tmp_path, capsys):
    rc = main(["calibrate", "--correspondences", str(sim_dir / "correspondences.csv"), "--image-size", "1000", "1000",
               "--out", str(tmp_path / "c.yaml"), "--tilt", "--distortion", "radtan"])
    assert rc == 2 and "tilt and tangential" in capsys.readouterr().err


def test_simulate_bad_input(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path / "s"), "--distance", "-1"]) == 2
    assert not (tmp_path / "s").exists()
    assert main(["simulate", "--out", str(tmp_path / "s"), "--images", "0"]) == 2
