"""The COLMAP engine: its database written and read back, and COLMAP's incremental mapper on the
rays of a moving catadioptric camera (omnisfm.sim.sequences.corridor_loop, seed 1) and of a
two-camera rig (omnisfm.sim.sequences.corridor_rig, seed 2) against the truth."""
import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from omnisfm.geometry.equirect import EquirectMap, pole_rotation  # noqa: E402
from omnisfm.geometry.similarity import similarity_align  # noqa: E402
from omnisfm.sfm import colmap_db as DB  # noqa: E402
from omnisfm.sfm import colmap_engine as CE  # noqa: E402
from omnisfm.sim.sequences import corridor_loop  # noqa: E402


def _trajectory_rms(rec, poses) -> float:
    """RMS of the camera centres (metres) after the similarity that best aligns them to the truth."""
    names = list(rec.images)
    est = np.array([rec.images[n].center_in_world for n in names])
    true = np.array([-R.T @ t for R, t in (poses[n] for n in names)])
    s, R, t = similarity_align(est, true)
    return np.sqrt(np.mean(np.sum((s * est @ R.T + t - true) ** 2, axis=1)))


def test_database_written_and_read_back(tmp_path):
    rng = np.random.default_rng(0)
    eq = EquirectMap(width=992, height=496, R_eq_from_cam=pole_rotation(2))
    kps = [rng.uniform([0, 0], [992, 496], size=(n, 2)) for n in (30, 40, 50)]
    descs = [rng.integers(0, 256, size=(len(k), 128), dtype=np.uint8) for k in kps]
    with DB.open_database(tmp_path / DB.DB_NAME) as db:
        cid = DB.write_camera(db, eq)
        ids = [DB.write_image(db, f"im{i}", cid, k, d) for i, (k, d) in enumerate(zip(kps, descs))]
        m = np.column_stack([np.arange(20), np.arange(20)[::-1]])
        db.write_matches(ids[0], ids[1], m.astype(np.uint32))
        R = pole_rotation(1)
        DB.write_two_view(db, ids[0], ids[1], m[:15], R, np.array([0.6, 0.0, 0.8]))
    side = {f"im{i}": DB.ImageKeypoints(k * 1.5, rng.integers(0, 256, (len(k), 3)).astype(np.uint8),
                                        np.arange(len(k))) for i, k in enumerate(kps)}
    DB.write_sidecar(tmp_path / DB.SIDECAR_NAME, side)

    got = DB.read_database(tmp_path / DB.DB_NAME)
    assert got.cameras == {cid: ("EQUIRECTANGULAR", 992, 496, [992.0, 496.0])}
    assert list(got.image_ids) == ["im0", "im1", "im2"]
    for i, name in enumerate(got.image_ids):
        iid = got.image_ids[name]
        assert np.abs(got.keypoints[iid] - kps[i]).max() < 1e-3  # float32
        assert np.array_equal(got.descriptors[iid], descs[i])
    assert np.array_equal(got.matches[(ids[0], ids[1])], m)
    tv = got.two_views[(ids[0], ids[1])]
    assert tv.config == "CALIBRATED" and np.array_equal(tv.inliers, m[:15])
    assert np.allclose(tv.R_cam2_from_cam1, R) and np.allclose(tv.t_cam2_from_cam1, [0.6, 0, 0.8])
    back = DB.read_sidecar(tmp_path / DB.SIDECAR_NAME)
    for n in side:
        assert np.array_equal(back[n].pixels, side[n].pixels) and np.array_equal(back[n].colors, side[n].colors)
        assert np.array_equal(back[n].track, side[n].track)
    with DB.open_database(tmp_path / DB.DB_NAME) as db:  # every image in a frame of the camera's rig
        frames = db.read_all_frames()
        assert len(frames) == 3 and all(f.rig_id == db.read_all_rigs()[0].rig_id for f in frames)


def test_incremental_on_corridor_loop_tracks(tmp_path):
    scene = corridor_loop(16, seed=1)
    cam = scene.camera
    tracks = scene.tracks(0.05, np.random.default_rng(1))  # 5 % outlier observations
    opts = CE.ColmapOptions(mapper=CE.Mapper.INCREMENTAL)
    res = CE.run(opts, cam, tmp_path, tracks=tracks)
    assert res.success, res.message
    rec = res.reconstruction
    assert set(rec.images) == set(scene.poses)
    rms = _trajectory_rms(rec, scene.poses)
    assert 0 < rms < 0.01  # metres, on a 12 m loop at 0.5 px noise
    # observations are the ORIGINAL pixels of the input tracks, and COLMAP dropped the outliers
    clean = {(i, tuple(uv)) for i, uv, uv_in in zip(scene.obs_image, scene.obs_pixels, tracks.pixels)
             if np.array_equal(uv, uv_in)}
    exact = np.array([(i, tuple(uv)) in clean for i, uv in zip(rec.obs_image, rec.obs_pixels)])
    assert len(exact) > 0.8 * len(clean) and exact.mean() > 0.998
    ids = set(rec.track_ids.tolist())
    assert len(ids & set(tracks.track.tolist())) > 0.98 * len(ids)  # points keep their input track ids
    # a second run reuses the database and the mapped model
    again = CE.run(opts, cam, tmp_path, tracks=tracks)
    assert again.success and again.reconstruction.summary["verified_pairs"] == rec.summary["verified_pairs"]
    assert again.reconstruction.summary["timings"]["mapping_s"] < 0.2 * rec.summary["timings"]["mapping_s"]
    assert np.allclose(again.reconstruction.points_in_world, rec.points_in_world)


def test_python_driven_incremental_pipeline_on_corridor_loop_tracks(tmp_path, monkeypatch):
    """Above COLMAP's 1000 images the engine drives COLMAP's incremental pipeline from Python
    (_incremental_mapping, direct sparse solver in the global bundle adjustments): forced here on 16."""
    scene = corridor_loop(16, seed=1)
    tracks = scene.tracks(0.05, np.random.default_rng(1))
    calls = []
    driver = CE._incremental_mapping
    monkeypatch.setattr(CE, "_PIPELINE_DIRECT_MAX_IMAGES", 8)
    monkeypatch.setattr(CE, "_incremental_mapping", lambda *a: calls.append(a[2]) or driver(*a))
    res = CE.run(CE.ColmapOptions(mapper=CE.Mapper.INCREMENTAL), scene.camera, tmp_path, tracks=tracks)
    assert res.success, res.message
    assert calls == [CE.ColmapOptions().ba_direct_max_images]
    rec = res.reconstruction
    assert set(rec.images) == set(scene.poses)
    rms = _trajectory_rms(rec, scene.poses)
    assert 0 < rms < 0.01  # metres, on a 12 m loop at 0.5 px noise, as COLMAP's own pipeline


def test_rendered_sequence_end_to_end_through_cli(tmp_path):
    """A rendered catadioptric sequence of a textured room (seed 0): reconstruct --images --engine
    colmap-incremental; every frame registered, the trajectory against the truth after a
    similarity, and the workspace reused by a second run."""
    import cv2
    import yaml

    from calib.io.calibration import camera_to_dict
    from omnisfm.cli import main
    from omnisfm.io import reconstruction as recon_io

    cam, mask, images, poses = _rendered_sequence(8)
    (tmp_path / "imgs").mkdir()
    for name, im in images.items():
        cv2.imwrite(str(tmp_path / "imgs" / name), im)
    cv2.imwrite(str(tmp_path / "mask.png"), mask.astype(np.uint8) * 255)
    (tmp_path / "calib.yaml").write_text(yaml.safe_dump({"model": "sphere", **camera_to_dict(cam)}))
    args = ["reconstruct", "--calib", str(tmp_path / "calib.yaml"), "--images", str(tmp_path / "imgs"),
            "--mask", str(tmp_path / "mask.png"), "--out", str(tmp_path / "rec"), "--engine", "colmap-incremental"]
    assert main(args) == 0
    assert (tmp_path / "rec.colmap" / "database.db").exists()
    rec = recon_io.read(tmp_path / "rec")
    assert set(rec.images) == set(poses)
    names = list(rec.images)
    est = np.array([rec.images[n].center_in_world for n in names])
    true = np.array([-R.T @ t for R, t in (poses[n] for n in names)])
    s, R, t = similarity_align(est, true)
    rms = np.sqrt(np.mean(np.sum((s * est @ R.T + t - true) ** 2, axis=1)))
    assert 0 < rms < 0.01  # metres, on a 3 m path
    assert len(rec.track_ids) > 500 and np.median(rec.error_deg) < 0.2
    assert main(args) == 0  # resumes from the workspace
    again = recon_io.read(tmp_path / "rec")
    assert set(again.images) == set(poses) and len(again.track_ids) == pytest.approx(len(rec.track_ids), rel=0.02)


def _rendered_sequence(n_frames: int):
    """(camera, mask, images, poses) of a rendered catadioptric sequence of a textured room (seed 0)."""
    from calib.camera.sphere import SphereCamera
    from calib.sim.textured_scene import catadioptric_sequence, make_room

    S = 400
    cam = SphereCamera(width=S, height=S, xi=0.9, fx=S / 3.2, fy=S / 3.2, cx=S / 2, cy=S / 2)
    vv, uu = np.mgrid[0:S, 0:S]
    r = np.hypot(uu - S / 2, vv - S / 2)
    mask = (r < 0.48 * S) & (r > 0.08 * S)  # mirror rim and the central blind spot
    images, poses = catadioptric_sequence(cam, make_room(length=6.0, width=3.0, height=2.5, seed=0), n_frames,
                                          mask=mask)
    return cam, mask, images, poses


def test_retrieval_matching_reconstructs_a_shuffled_sequence(tmp_path):
    """The rendered sequence in shuffled order (seed 5: sequential pairs would be meaningless),
    pairs chosen by the bag of words: every frame registered, the trajectory against the truth."""
    from omnisfm.sfm.retrieval import RetrievalOptions

    cam, mask, images, poses = _rendered_sequence(10)
    names = list(images)
    order = np.random.default_rng(5).permutation(len(names))
    shuffled = {names[k]: images[names[k]] for k in order}
    opts = CE.ColmapOptions(matcher=CE.Matcher.RETRIEVAL, sigma_px=1.0,
                            retrieval=RetrievalOptions(neighbours=4, n_words=256, train_descriptors=20_000))
    res = CE.run(opts, cam, tmp_path / "ws", images=shuffled, mask=mask)
    assert res.success, res.message
    pairs = (tmp_path / "ws" / "pairs.txt").read_text().split("\n")
    assert 10 <= len([p for p in pairs if p]) < 45  # fewer than all 45 pairs
    assert set(res.reconstruction.images) == set(poses)
    assert 0 < _trajectory_rms(res.reconstruction, poses) < 0.01  # metres, on a 3 m path


def test_two_camera_rig_through_cli_colmap_incremental(tmp_path):
    """A stereo rig of two catadioptric cameras 30 cm apart (omnisfm.sim.sequences.corridor_rig,
    12 frames, seed 2), its cam_from_rig unknown (refine: true): `reconstruct --engine
    colmap-incremental --calib cam0=... --calib cam1=... --rig --tracks`; every frame registered
    and rig-consistent, the rig poses and cam_from_rig against the truth after a similarity."""
    import yaml
    from scipy.spatial.transform import Rotation

    from calib.io.atomic import atomic_write_text
    from calib.io.calibration import camera_to_dict
    from omnisfm.cli import main
    from omnisfm.io import reconstruction as recon_io
    from omnisfm.io.reconstruction import Rig, RigCamera
    from omnisfm.sfm.tracks import write_tracks_csv
    from omnisfm.sim.sequences import catadioptric_camera, corridor_rig

    cam = catadioptric_camera()
    t_true = np.array([-0.3, 0.0, 0.0])
    rs = corridor_rig(12, {0: cam, 1: cam}, {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), t_true)}, seed=2)
    for k in (0, 1):
        atomic_write_text(tmp_path / f"c{k}.yaml", yaml.safe_dump(camera_to_dict(cam)))
    rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: RigCamera(np.eye(3), np.zeros(3), True)})}
    atomic_write_text(tmp_path / "rigs.yaml", yaml.safe_dump(recon_io.rigs_to_dict(rig)))
    write_tracks_csv(tmp_path / "tracks.csv", rs.scene.tracks())
    code = main(["reconstruct", "--engine", "colmap-incremental", "--calib", f"cam0={tmp_path / 'c0.yaml'}",
                 "--calib", f"cam1={tmp_path / 'c1.yaml'}", "--rig", str(tmp_path / "rigs.yaml"),
                 "--tracks", str(tmp_path / "tracks.csv"), "--sigma-px", "0.5", "--intrinsics", "fixed",
                 "--out", str(tmp_path / "r")])
    assert code == 0
    rec = recon_io.read(tmp_path / "r")
    assert "refinement" in rec.summary and rec.summary["engine"] == "colmap-incremental"
    assert len(rec.images) == 24 and len(rec.frames) == 12 and set(rec.frames["0003"].images) == {0, 1}
    assert rec.images["cam1/0003"].frame == "0003" and rec.images["cam1/0003"].camera == 1
    assert max(max(v) for v in rec.rig_residuals().values()) < 1e-9
    fids = sorted(rec.frames)
    est = np.array([-rec.frames[f].R_rig_from_world.T @ rec.frames[f].t_rig_from_world for f in fids])
    true = {f"{int(f[5:]):04d}": rs.rig_from_world[f] for f in rs.rig_from_world}
    C = np.array([-true[f][0].T @ true[f][1] for f in fids])
    s, R, t = similarity_align(est, C)
    rms = np.sqrt(np.mean(np.sum((s * est @ R.T + t - C) ** 2, axis=1)))
    rot = max(Rotation.from_matrix(rec.frames[f].R_rig_from_world @ R.T @ true[f][0].T).magnitude() for f in fids)
    assert 0 < rms < 0.002 and 0 < np.degrees(rot) < 0.1  # metres, degrees (0.5 px noise)
    rc = rec.rigs[0].cameras[1]
    assert rc.refine and 0 < np.degrees(Rotation.from_matrix(rc.R_cam_from_rig).magnitude()) < 0.05
    assert 0 < np.linalg.norm(s * rc.t_cam_from_rig - t_true) < 0.002  # metres, of a 30 cm baseline


def test_two_camera_rig_through_python_driven_incremental_pipeline(tmp_path, monkeypatch):
    """The rig test above with the Python-driven pipeline forced (both runs: without the rigs, then
    with cam_from_rig refined and the known rigs held)."""
    calls = []
    driver = CE._incremental_mapping
    monkeypatch.setattr(CE, "_PIPELINE_DIRECT_MAX_IMAGES", 4)
    monkeypatch.setattr(CE, "_incremental_mapping", lambda *a: calls.append(a[2]) or driver(*a))
    test_two_camera_rig_through_cli_colmap_incremental(tmp_path)
    assert len(calls) == 2


def test_engine_choice_by_number_of_images():
    from omnisfm.sfm.pipeline import COLMAP_GLOBAL_FROM, Engine, colmap_mapper

    assert colmap_mapper(Engine.NATIVE, 10 ** 6) is None
    assert colmap_mapper(Engine.COLMAP, COLMAP_GLOBAL_FROM - 1) is CE.Mapper.INCREMENTAL
    assert colmap_mapper(Engine.COLMAP, COLMAP_GLOBAL_FROM) is CE.Mapper.GLOBAL
    assert colmap_mapper(Engine.COLMAP_HIERARCHICAL, 5) is CE.Mapper.HIERARCHICAL
