"""Plane measurement on synthetic reconstructions with known angles (seeded)."""
import numpy as np
import pytest
import yaml

from calib.camera.sphere import SphereCamera
from omnisfm import measure as M
from omnisfm.io import reconstruction as recon_io
from omnisfm.cli import main
from omnisfm.io.reconstruction import ImagePose, Reconstruction

SEED = 17


def _plane_points(normal, n, rng, size=0.4, noise=0.0005):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(normal, [0.3, 0.5, 0.8])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    uv = rng.uniform(0.05, size, size=(n, 2))
    return uv[:, :1] * a + uv[:, 1:] * b + rng.normal(scale=noise, size=(n, 3))


def _recon(normals, labelled=True, n=80, seed=SEED, noise=0.0005, with_cov=True):
    rng = np.random.default_rng(seed)
    pts, labels = [], []
    for k, nrm in enumerate(normals):
        pts.append(_plane_points(nrm, n, rng, noise=noise))
        labels += [f"f{k}" if labelled else ""] * n
    X = np.vstack(pts)
    cam = SphereCamera(width=100, height=100, xi=0.9, fx=50, fy=50, cx=50, cy=50)
    images = {"a": ImagePose(0, np.eye(3), -np.array([0.3, 0.3, 0.3])), "b": ImagePose(0, np.eye(3), -np.array([0.5, 0.3, 0.3]))}
    P = len(X)
    cov = np.repeat((noise**2 * np.eye(3))[None], P, axis=0) if with_cov else None
    return Reconstruction({0: cam}, images, np.arange(P), X, np.zeros((P, 3), np.uint8), np.zeros(P),
                          np.array(labels, dtype=object), np.array([], dtype=object), np.array([], dtype=int),
                          np.zeros((0, 2)), point_covariances=cov)


def _true_angle(n1, n2):
    n1, n2 = np.asarray(n1, float) / np.linalg.norm(n1), np.asarray(n2, float) / np.linalg.norm(n2)
    return np.degrees(np.arccos(abs(n1 @ n2)))


@pytest.mark.parametrize("labelled", [True, False])
def test_angles_of_non_perpendicular_planes(labelled):
    normals = [(1, 0, 0), (np.cos(np.radians(70)), np.sin(np.radians(70)), 0), (0.2, 0.1, 1.0)]
    res = M.run(M.MeasureOptions(), _recon(normals, labelled))
    assert len(res.planes) == 3 and all(p.n_points >= 70 for p in res.planes)
    truth = sorted(_true_angle(a, b) for i, a in enumerate(normals) for b in normals[i + 1:])
    got = sorted(min(a.deg, 180 - a.deg) for a in res.angles)
    for g, t, a in zip(got, truth, sorted(res.angles, key=lambda a: min(a.deg, 180 - a.deg))):
        assert abs(g - t) < 4 * a.sigma_deg + 1e-9, (g, t, a)
        assert 0.005 < a.sigma_deg < 0.5
    for p in res.planes:
        assert 0.3 < p.rms / 0.0005 < 1.5


def test_reported_sigma_matches_scatter():
    """Over repeated noisy draws the angle's spread agrees with its reported 1-sigma."""
    normals = [(1, 0, 0), (0, 1, 0)]
    devs, sig = [], []
    for s in range(60):
        a = M.run(M.MeasureOptions(), _recon(normals, seed=100 + s)).angles[0]
        devs.append(a.deg - 90.0)
        sig.append(a.sigma_deg)
    ratio = np.std(devs) / np.mean(sig)
    assert 0.7 < ratio < 1.3


def test_target_alignment_gives_mm_errors():
    normals = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
    rec = _recon(normals, noise=0.0)
    target = {int(t): x for t, x in zip(rec.track_ids, rec.points_in_world)}
    # the reconstruction in another frame and scale
    from calib.camera.so3 import exp
    R = exp(np.array([0.3, -0.2, 0.5]))
    moved = Reconstruction(rec.cameras, rec.images, rec.track_ids, 2.5 * rec.points_in_world @ R.T + 1.0, rec.colors,
                           rec.error_deg, rec.plane, rec.obs_image, rec.obs_track, rec.obs_pixels)
    res = M.run(M.MeasureOptions(distances=((0, 100),)), moved, target)
    assert res.alignment["scale"] == pytest.approx(1 / 2.5)
    assert res.point_errors_mm.max() < 1e-6
    assert res.distances[0].unit == "mm"
    assert res.distances[0].value == pytest.approx(1000 * np.linalg.norm(target[0] - target[100]))
    assert sorted(round(a.deg, 6) for a in res.angles) == [90.0, 90.0, 90.0]


def test_bad_input():
    rec = _recon([(1, 0, 0), (0, 1, 0)], n=2)
    with pytest.raises(ValueError, match="only 2 reconstructed points"):
        M.run(M.MeasureOptions(), rec)
    with pytest.raises(ValueError, match="matches only"):
        M.run(M.MeasureOptions(), _recon([(1, 0, 0)]), {10000 + i: np.zeros(3) for i in range(10)})


def test_measure_planes_command(tmp_path, capsys):
    normals = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
    recon_io.write(tmp_path / "r", _recon(normals))
    out = tmp_path / "m.yaml"
    assert main(["measure-planes", str(tmp_path / "r"), "--out", str(out), "--rerun", str(tmp_path / "m.rrd")]) == 0
    d = yaml.safe_load(out.read_text())
    assert [p["label"] for p in d["planes"]] == ["f0", "f1", "f2"]
    assert all({"label", "normal", "n_points", "rms_mm"} <= set(p) for p in d["planes"])
    assert len(d["angles"]) == 3 and all({"planes", "deg", "sigma_deg"} <= set(a) for a in d["angles"])
    from omnisfm.viz.log import read_entities
    ents = read_entities(tmp_path / "m.rrd")
    assert {"/world/planes/f0", "/world/planes/f1", "/world/planes/f2", "/world/planes/points"} <= set(ents)
    capsys.readouterr()
    assert main(["measure-planes", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["measure-planes", str(tmp_path / "r"), "--target", "corner-charuco", "--out", str(tmp_path / "x.yaml")]) == 2
    assert "does not match the target" in capsys.readouterr().err
    assert not (tmp_path / "x.yaml").exists()
