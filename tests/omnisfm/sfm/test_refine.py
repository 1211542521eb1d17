"""Refinement stage over reconstructions: accuracy gain, covariances, outliers, the refine command."""
import numpy as np
import pytest
import yaml

from calib.io.atomic import atomic_write_text
from calib.io.calibration import camera_to_dict
from omnisfm.sim.scenes import behind_fraction, default_camera, random_scene
from omnisfm.geometry.similarity import similarity_align
from omnisfm.bundle import adjust as B
from omnisfm.sfm import incremental as RC
from omnisfm.io import reconstruction as recon_io
from omnisfm.sfm import refine as RF
from omnisfm.cli import main
from omnisfm.sfm.tracks import write_tracks_csv


def _errors(scene, rec):
    names = list(rec.images)
    C_est = np.array([rec.images[n].center_in_world for n in names])
    C_true = np.array([-scene.poses[n][0].T @ scene.poses[n][1] for n in names])
    s, R, t = similarity_align(C_est, C_true)
    rot = max(np.degrees(np.arccos(np.clip((np.trace(rec.images[n].R_cam_from_world @ R.T @ scene.poses[n][0].T) - 1) / 2,
                                           -1, 1))) for n in names)
    P = s * rec.points_in_world @ R.T + t
    return rot, np.median(np.linalg.norm(P - scene.points_in_world[rec.track_ids], axis=1))


def test_refinement_improves_and_reports_honest_intrinsics():
    cam = default_camera(xi=1.0, f=200)
    scene = random_scene(cam, n_points=500, n_images=6, seed=31)
    assert behind_fraction(scene) > 0.4
    start = RC.run(RC.ReconstructOptions(), cam, scene.tracks()).reconstruction
    res = RF.run(RF.RefineOptions(), start)
    assert res.success, res.message
    rec = res.reconstruction
    rot0, pt0 = _errors(scene, start)
    rot1, pt1 = _errors(scene, rec)
    assert rot1 <= rot0 and pt1 <= pt0
    std = rec.camera_std[0]
    for n in ("xi", "fx", "fy", "cx", "cy"):
        assert abs(getattr(rec.cameras[0], n) - getattr(cam, n)) < 4 * std[n], n
    hist = rec.summary["refinement"]["cost_history"]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(hist, hist[1:]))
    assert res.point_covariances.shape == (len(rec.track_ids), 3, 3)


def test_outliers_removed_and_counted():
    cam = default_camera()
    scene = random_scene(cam, n_points=300, n_images=4, seed=6)
    start = RC.run(RC.ReconstructOptions(), cam, scene.tracks()).reconstruction
    clean = RF.run(RF.RefineOptions(), start).reconstruction
    rng = np.random.default_rng(6)
    # one gross error (8-15 px per axis) in each of 20 tracks of 4 views
    counts = dict(zip(*np.unique(start.obs_track, return_counts=True)))
    tracks = rng.choice([t for t, c in counts.items() if c >= 4], 20, replace=False)
    bad = np.array([rng.choice(np.flatnonzero(start.obs_track == t)) for t in tracks])
    start.obs_pixels[bad] += rng.choice([-1, 1], size=(20, 2)) * rng.uniform(8, 15, size=(20, 2))
    res = RF.run(RF.RefineOptions(outlier_threshold_px=4.0, loss=B.Loss.HUBER, loss_scale_px=2.0), start)
    assert res.success
    # most injected errors are found; where the point fits the wrong pair of a 4-view track, its good
    # observations go instead - either way the result is back to the clean one
    assert (~res.bundle.used[bad]).sum() >= 16
    assert 20 <= res.bundle.n_outliers_removed <= 50
    rec = res.reconstruction
    assert rec.summary["refinement"]["final_rms_px"] < 1.5
    for n in ("xi", "fx", "cx"):
        assert abs(getattr(rec.cameras[0], n) - getattr(clean.cameras[0], n)) < 1.5 * clean.camera_std[0][n]


def test_bad_options():
    with pytest.raises(ValueError, match="unknown intrinsic"):
        RF.RefineOptions(free_intrinsics=("xi", "f"))


def test_refine_command(tmp_path, capsys):
    cam = default_camera()
    scene = random_scene(cam, n_points=200, n_images=4, seed=9)
    write_tracks_csv(tmp_path / "tracks.csv", scene.tracks())
    atomic_write_text(tmp_path / "calib.yaml", yaml.safe_dump(camera_to_dict(cam)))
    assert main(["reconstruct", "--calib", str(tmp_path / "calib.yaml"), "--tracks", str(tmp_path / "tracks.csv"),
                 "--out", str(tmp_path / "recon"), "--no-refine"]) == 0
    rc = main(["refine", str(tmp_path / "recon"), "--out", str(tmp_path / "ref"), "--refine-intrinsics", "fx,fy",
               "--robust", "huber", "--rerun", str(tmp_path / "r.rrd")])
    out = capsys.readouterr().out
    assert rc == 0 and "refined: RMS" in out and "fx" in out
    doc = yaml.safe_load((tmp_path / "ref" / "cameras.yaml").read_text())
    assert set(doc["cameras"][0]["std"]) == {"fx", "fy"}
    from omnisfm.viz.log import read_entities

    ents = read_entities(tmp_path / "r.rrd")
    assert {"/world/before/points", "/world/points", "/world/residuals", "/world/covariance"} <= set(ents)
    assert ents["/plots/refinement/cost"] >= 2
    assert main(["refine", str(tmp_path / "missing"), "--out", str(tmp_path / "x")]) == 2
    assert main(["refine", str(tmp_path / "recon"), "--out", str(tmp_path / "x"), "--refine-intrinsics", "zz"]) == 2
    assert not (tmp_path / "x").exists()


def test_the_calibration_prior_is_carried_and_disagreement_warned(tmp_path):
    # seed 21: the prior (the truth, or xi 10 calibration sigmas off) survives the folder; the
    # default refinement uses it, reports the moves in calibration sigmas and warns on the wrong one
    from dataclasses import replace

    from calib.io.calibration import IntrinsicsCovariance

    cam = default_camera()
    scene = random_scene(cam, n_points=150, n_images=4, seed=21)
    start = RC.run(RC.ReconstructOptions(), cam, scene.tracks()).reconstruction
    names = ("xi", "fx", "fy", "cx", "cy")
    sd = np.array([0.005, 1.0, 1.0, 1.0, 1.0])
    good = IntrinsicsCovariance(names, cam.params[:5], np.diag(sd ** 2))
    recon_io.write(tmp_path / "rec", replace(start, camera_prior={0: good}))
    back = recon_io.read(tmp_path / "rec")
    assert back.camera_prior[0].names == names
    np.testing.assert_allclose(back.camera_prior[0].matrix, good.matrix, rtol=1e-12)
    res = RF.run(RF.RefineOptions(), back)
    assert res.success and res.reconstruction.summary["refinement"]["intrinsics"] == "prior"
    ag = res.agreement[0]
    assert ag["agree"] and set(ag["moved_sigmas"]) == set(names)
    assert not any("disagree" in w for w in res.warnings)
    bad = replace(good, values=good.values + np.array([10 * sd[0], 0, 0, 0, 0]))
    res = RF.run(RF.RefineOptions(), replace(start, camera_prior={0: bad}))
    assert not res.agreement[0]["agree"] and any("disagree with the calibration" in w for w in res.warnings)
    fixed = RF.run(RF.RefineOptions(intrinsics=RF.IntrinsicsMode.FIXED), replace(start, camera_prior={0: bad}))
    assert fixed.reconstruction.cameras[0] == start.cameras[0]
