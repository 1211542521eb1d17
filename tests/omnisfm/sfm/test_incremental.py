"""Incremental reconstruction on rays: accuracy against the truth (seeded scenes with z < 0),
file round trip, degenerate input, the reconstruct command."""
import numpy as np
import pytest
import yaml

from calib.io.atomic import atomic_write_text
from calib.io.calibration import camera_to_dict
from omnisfm.sim.scenes import behind_fraction, default_camera, random_scene
from omnisfm.geometry.similarity import similarity_align
from omnisfm.sfm import incremental as RC
from omnisfm.io import reconstruction as recon_io
from omnisfm.cli import main
from omnisfm.sfm.tracks import Tracks, tracks_from_matches, write_tracks_csv


def _rot_err_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1)))


def _check_against_truth(scene, rec, max_rot_deg, max_center_rel):
    names = list(rec.images)
    C_est = np.array([rec.images[n].center_in_world for n in names])
    C_true = np.array([-scene.poses[n][0].T @ scene.poses[n][1] for n in names])
    s, R, t = similarity_align(C_est, C_true)
    spread = np.linalg.norm(C_true - C_true.mean(axis=0), axis=1).mean()
    assert np.linalg.norm(s * C_est @ R.T + t - C_true, axis=1).max() < max_center_rel * spread
    for n in names:  # orientation: R_true = R_est R^T in the aligned frame
        assert _rot_err_deg(rec.images[n].R_cam_from_world @ R.T, scene.poses[n][0]) < max_rot_deg
    P_est = s * rec.points_in_world @ R.T + t
    err = np.linalg.norm(P_est - scene.points_in_world[rec.track_ids], axis=1)
    depth = np.linalg.norm(scene.points_in_world[rec.track_ids], axis=1)
    return np.median(err / depth)


def _rms_reprojection_px(rec, cam):
    index = rec.point_index()
    d = []
    for name, im in rec.images.items():
        sel = rec.obs_image == name
        X = rec.points_in_world[[index[int(t)] for t in rec.obs_track[sel]]]
        px, ok = cam.project_world(X, im.R_cam_from_world, im.t_cam_from_world)
        assert ok.all()
        d.append(np.linalg.norm(px - rec.obs_pixels[sel], axis=1))
    return float(np.sqrt(np.mean(np.concatenate(d) ** 2)))


@pytest.mark.parametrize("xi", [0.0, 0.6, 1.0])
def test_reconstructs_scene_with_points_behind(xi):
    cam = default_camera(xi=xi, f={0.0: 250.0, 0.6: 120.0, 1.0: 250.0}[xi])
    scene = random_scene(cam, n_points=500, n_images=5, seed=21, rotation_sigma=0.3 if xi == 0 else 0.5)
    if xi > 0:
        assert behind_fraction(scene) > 0.25
    res = RC.run(RC.ReconstructOptions(), cam, scene.tracks())
    assert res.success, res.message
    rec = res.reconstruction
    assert len(rec.images) == 5 and len(rec.track_ids) > 0.6 * len(np.unique(scene.obs_point))
    # Sanity bounds for the incremental estimate before joint refinement (the refined precision is
    # asserted in the refinement tests): every pose and point right to within a few percent.
    rel = _check_against_truth(scene, rec, max_rot_deg=1.0, max_center_rel=0.1)
    assert rel < 0.03
    # reprojection residuals at the noise level: below the RMS distance sqrt(2) px of the added 1 px
    # noise itself (the fit absorbs part of it), far above zero
    assert 0.8 < _rms_reprojection_px(rec, cam) < np.sqrt(2)


def test_outliers_are_rejected():
    cam = default_camera()
    scene = random_scene(cam, n_points=400, n_images=4, seed=5)
    rng = np.random.default_rng(5)
    res = RC.run(RC.ReconstructOptions(), cam, scene.tracks(outlier_fraction=0.2, rng=rng))
    assert res.success, res.message
    assert _check_against_truth(scene, res.reconstruction, max_rot_deg=1.0, max_center_rel=0.1) < 0.03
    assert np.sqrt(np.mean(res.reconstruction.error_deg**2)) < 0.5  # the outliers did not get in


def test_file_round_trip(tmp_path):
    cam = default_camera()
    scene = random_scene(cam, n_points=200, n_images=3, seed=2)
    rec = RC.run(RC.ReconstructOptions(), cam, scene.tracks()).reconstruction
    recon_io.write(tmp_path / "r", rec)
    recon_io.write(tmp_path / "r", rec)  # replacing an existing folder
    back = recon_io.read(tmp_path / "r")
    assert set(back.images) == set(rec.images)
    for n in rec.images:
        np.testing.assert_allclose(back.images[n].R_cam_from_world, rec.images[n].R_cam_from_world, atol=1e-12)
        np.testing.assert_allclose(back.images[n].t_cam_from_world, rec.images[n].t_cam_from_world, atol=1e-12)
    np.testing.assert_allclose(back.points_in_world, rec.points_in_world)
    np.testing.assert_array_equal(back.track_ids, rec.track_ids)
    assert back.cameras[0] == cam
    header = (tmp_path / "r" / "images.csv").read_text().splitlines()[0]
    assert header.startswith("image,qw,qx,qy,qz,tx,ty,tz")
    assert (tmp_path / "r" / "points.csv").read_text().startswith("track,X,Y,Z,n_obs,error_deg")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]


def test_quaternion_convention():
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # +90 deg about z
    np.testing.assert_allclose(recon_io.quat_from_R(R), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)
    np.testing.assert_allclose(recon_io.R_from_quat(recon_io.quat_from_R(R)), R, atol=1e-12)


def test_degenerate_inputs_fail_with_reason():
    cam = default_camera()
    scene = random_scene(cam, n_points=100, n_images=2, seed=3)
    one = scene.tracks().subset(scene.obs_image == "im00")
    res = RC.run(RC.ReconstructOptions(), cam, one)
    assert not res.success and "two images" in res.message
    # zero baseline: both images from one centre
    R, t = scene.poses["im00"]
    P = scene.points_in_world
    px0, ok0 = cam.project_world(P, R, t)
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    px1, ok1 = cam.project_world(P, Rz @ R, Rz @ t)  # same centre, rotated
    ok = ok0 & ok1 & cam.in_image(px0) & cam.in_image(px1)
    k = np.flatnonzero(ok)
    tr = Tracks(np.array(["a"] * len(k) + ["b"] * len(k), dtype=object), np.r_[k, k], np.vstack([px0[k], px1[k]]),
                np.full(2 * len(k), "", dtype=object))
    res = RC.run(RC.ReconstructOptions(), cam, tr)
    assert not res.success and "initial pair" in res.message
    # too few matches
    res = RC.run(RC.ReconstructOptions(), cam, tr.subset(np.isin(tr.track, k[:6])))
    assert not res.success


def test_union_find_tracks():
    kp = {"a": np.zeros((3, 2)), "b": np.ones((3, 2)), "c": np.full((3, 2), 2.0)}
    m = {("a", "b"): np.array([[0, 0], [1, 2]]), ("b", "c"): np.array([[0, 1], [2, 2]]), ("a", "c"): np.array([[1, 0]])}
    tr = tracks_from_matches(kp, m)
    groups = {}
    for im, t in zip(tr.image, tr.track):
        groups.setdefault(int(t), []).append(im)
    lengths = sorted(len(v) for v in groups.values())
    # a0-b0-c1 is one track; a1-b2-c2 plus a1-c0 would put two c's in one track: dropped
    assert lengths == [3]


def test_reconstruct_command(tmp_path, capsys):
    cam = default_camera()
    scene = random_scene(cam, n_points=300, n_images=4, seed=8)
    write_tracks_csv(tmp_path / "tracks.csv", scene.tracks())
    atomic_write_text(tmp_path / "calib.yaml", yaml.safe_dump(camera_to_dict(cam)))
    rc = main(["reconstruct", "--calib", str(tmp_path / "calib.yaml"), "--tracks", str(tmp_path / "tracks.csv"),
               "--out", str(tmp_path / "recon"), "--rerun", str(tmp_path / "r.rrd")])
    out = capsys.readouterr().out
    assert rc == 0 and "images registered 4" in out and "mean track length" in out
    from omnisfm.viz.log import read_entities

    ents = read_entities(tmp_path / "r.rrd")
    assert sum(e.startswith("/world/cameras/") for e in ents) == 4 and "/world/points" in ents


@pytest.mark.parametrize("args,msg", [
    (["--tracks", "missing.csv"], "cannot read tracks"),
    ([], "exactly one of"),
    (["--images", "nodir"], "does not exist"),
])
def test_reconstruct_bad_input(tmp_path, capsys, args, msg):
    atomic_write_text(tmp_path / "calib.yaml", yaml.safe_dump(camera_to_dict(default_camera())))
    args = [a if not a.endswith((".csv", "nodir")) else str(tmp_path / a) for a in args]
    rc = main(["reconstruct", "--calib", str(tmp_path / "calib.yaml"), *args, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and msg in err[0]
    assert not (tmp_path / "o").exists()


def test_export_colmap_is_exact_on_kept_observations(tmp_path, capsys):
    import pycolmap

    cam = default_camera()
    scene = random_scene(cam, n_points=200, n_images=3, seed=4)
    rec = RC.run(RC.ReconstructOptions(), cam, scene.tracks()).reconstruction
    recon_io.write(tmp_path / "r", rec)
    assert main(["export-colmap", str(tmp_path / "r"), "--out", str(tmp_path / "colmap")]) == 0
    out = capsys.readouterr().out
    assert "z <= 0" in out  # this scene has observations behind the image plane: reported as left out
    m = pycolmap.Reconstruction(str(tmp_path / "colmap"))
    assert m.num_reg_images() == 3 and 0 < m.num_points3D() <= len(rec.track_ids)
    c = m.camera(1)
    x = np.array([[0.3, -0.2, 1.0], [-1.0, 0.4, 0.2]])
    np.testing.assert_allclose(c.img_from_cam(x), cam.project(x)[0], atol=1e-9)
    # each point's error is its observations' mean reprojection error (here the camera is exact in EUCM)
    stored = np.array([p.error for p in m.points3D.values()])
    m.update_point_3d_errors()
    recomputed = np.array([p.error for p in m.points3D.values()])
    assert np.all(stored > 0) and np.allclose(stored, recomputed, rtol=1e-6, atol=1e-9)
    assert 0.5 < m.compute_mean_reprojection_error() < 2.0  # 1 px noise
    assert main(["export-colmap", str(tmp_path / "nope"), "--out", str(tmp_path / "c2")]) == 2
    assert not (tmp_path / "c2").exists()


@pytest.mark.parametrize("content,msg", [
    ("image,track,u,v\na,1,2,3\na,1,4,5\n", "observed twice"),
    ("image,track,u,v\na,x,2,3\n", "integer"),
    ("image,track,u\na,1,2\n", "missing column"),
    ("image,track,u,v\n", "no data rows"),
    ("image,track,u,v\na,1,nan,3\n", "non-finite"),
])
def test_bad_tracks_csv(tmp_path, content, msg):
    from calib.errors import InputError
    from omnisfm.sfm.tracks import read_tracks_csv

    (tmp_path / "t.csv").write_text(content)
    with pytest.raises(InputError, match=msg):
        read_tracks_csv(tmp_path / "t.csv")
