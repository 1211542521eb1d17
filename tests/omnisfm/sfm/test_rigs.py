"""Camera rigs in the incremental mapper (simulation): a stereo rig of two catadioptric cameras
with known cam_from_rig (metric scale) and a dual-fisheye 360 camera (two back-to-back fisheyes of
about 200 degrees each) whose cam_from_rig is estimated; rig poses and cam_from_rig against the
truth."""
import numpy as np
from scipy.spatial.transform import Rotation

from calib.camera.sphere import SphereCamera
from omnisfm.geometry.similarity import similarity_align
from omnisfm.io.reconstruction import Rig, RigCamera
from omnisfm.sfm import incremental as RC
from omnisfm.sim.sequences import catadioptric_camera, corridor_rig, rig_errors


def _run(rs, rig):
    res = RC.run(RC.ReconstructOptions(sigma_px=0.5), rs.cameras, rs.scene.tracks(), image_camera=rs.image_camera,
                 rigs=rig, image_frame=rs.image_frame)
    assert res.success, res.message
    rec = res.reconstruction
    assert len(rec.images) == len(rs.scene.poses) and len(rec.frames) == len(rs.rig_from_world)
    assert max(max(v) for v in rec.rig_residuals().values()) < 1e-9
    return (rec, *rig_errors(rs, rec.frames))


def test_stereo_rig_with_known_cam_from_rig_is_metric():
    # seed 2: two catadioptric cameras 30 cm apart, 16 frames around the corridor loop
    cam = catadioptric_camera()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.0]))}
    rs = corridor_rig(16, {0: cam, 1: cam}, truth, seed=2)
    rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: RigCamera(*truth[1])})}
    rec, s, traj, rot = _run(rs, rig)
    assert abs(s - 1) < 0.005  # the scale is the rig's: no similarity needed
    assert traj < 0.002 and rot < 0.1  # metres, degrees
    np.testing.assert_allclose(rec.rigs[0].cameras[1].t_cam_from_rig, truth[1][1], atol=1e-12)


def test_dual_fisheye_rig_estimates_cam_from_rig():
    # seed 3: two back-to-back fisheyes (xi 1.1, f 300, 700 x 700: about 200 degrees each), 3 cm
    # apart, 16 frames; cam_from_rig of the rear one unknown (identity given, refine: true)
    fish = SphereCamera(width=700, height=700, xi=1.1, fx=300, fy=300, cx=350, cy=350)
    R_back = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (R_back, np.array([0.0, 0.0, -0.03]))}
    rs = corridor_rig(16, {0: fish, 1: fish}, truth, forward=True, seed=3)
    rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: RigCamera(np.eye(3), np.zeros(3), True)})}
    rec, s, traj, rot = _run(rs, rig)
    # cam_from_rig a joint variable of the adjustments: 0.52 mm, 0.031 deg measured (re-estimated
    # between adjustments instead: 0.69 mm, 0.046 deg)
    assert traj < 0.001 and rot < 0.04
    est = rec.rigs[0].cameras[1]
    assert est.refine
    assert np.degrees(Rotation.from_matrix(est.R_cam_from_rig @ R_back.T).magnitude()) < 0.01
    assert np.linalg.norm(s * est.t_cam_from_rig - truth[1][1]) < 0.0005  # metres, of a 3 cm offset


def test_stereo_rig_estimates_cam_from_rig():
    # seed 2: the stereo rig of the first test with cam_from_rig of camera 1 unknown (identity
    # given, refine: true): the scale is arbitrary, the rig's offset is found up to it
    cam = catadioptric_camera()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.0]))}
    rs = corridor_rig(16, {0: cam, 1: cam}, truth, seed=2)
    rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: RigCamera(np.eye(3), np.zeros(3), True)})}
    rec, s, traj, rot = _run(rs, rig)
    assert traj < 0.001 and rot < 0.04  # 0.31 mm, 0.015 deg measured
    est = rec.rigs[0].cameras[1]
    assert np.degrees(Rotation.from_matrix(est.R_cam_from_rig).magnitude()) < 0.01
    assert np.linalg.norm(s * est.t_cam_from_rig - truth[1][1]) < 0.001  # metres, of a 30 cm baseline


def test_reconstruct_command_with_two_cameras_and_a_rig(tmp_path):
    # seed 5: the stereo rig of the first test, 10 frames, through `omnisfm reconstruct --calib
    # cam0=... --calib cam1=... --rig rigs.yaml --tracks`
    import yaml

    from calib.io.atomic import atomic_write_text
    from calib.io.calibration import camera_to_dict
    from omnisfm.cli import main
    from omnisfm.io import reconstruction as recon_io
    from omnisfm.sfm.tracks import write_tracks_csv

    cam = catadioptric_camera()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.0]))}
    rs = corridor_rig(10, {0: cam, 1: cam}, truth, seed=5)
    for k in (0, 1):
        atomic_write_text(tmp_path / f"c{k}.yaml", yaml.safe_dump(camera_to_dict(cam)))
    rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: RigCamera(*truth[1])})}
    atomic_write_text(tmp_path / "rigs.yaml", yaml.safe_dump(recon_io.rigs_to_dict(rig)))
    write_tracks_csv(tmp_path / "tracks.csv", rs.scene.tracks())
    code = main(["reconstruct", "--calib", f"cam0={tmp_path / 'c0.yaml'}", "--calib", f"cam1={tmp_path / 'c1.yaml'}",
                 "--rig", str(tmp_path / "rigs.yaml"), "--tracks", str(tmp_path / "tracks.csv"), "--sigma-px", "0.5",
                 "--out", str(tmp_path / "r")])
    assert code == 0
    rec = recon_io.read(tmp_path / "r")
    assert len(rec.frames) == 10 and set(rec.frames["0003"].images) == {0, 1}
    assert rec.images["cam1/0003"].frame == "0003" and rec.images["cam1/0003"].camera == 1
    assert max(max(v) for v in rec.rig_residuals().values()) < 1e-9
    C0 = rec.images["cam0/0000"].center_in_world
    C9 = rec.images["cam0/0009"].center_in_world
    T0, T9 = (-rs.scene.poses[n][0].T @ rs.scene.poses[n][1] for n in ("cam0/0000", "cam0/0009"))
    assert abs(np.linalg.norm(C9 - C0) / np.linalg.norm(T9 - T0) - 1) < 0.01  # metric


def _rig_reconstruction(seed: int, n_frames: int, right: "RigCamera", scale: float, pose_noise: float):
    """A Reconstruction of the simulated stereo rig (catadioptric cameras 30 cm apart, the right
    one turned 3 deg about y) at the truth scaled by `scale`, the right images' poses and the
    points perturbed; rig camera 1 as `right`. Returns it, the true cam_from_rig of camera 1
    and the true distance between the first and the last left camera centre."""
    from omnisfm.io.reconstruction import Frame, ImagePose, Reconstruction

    cam = catadioptric_camera()
    R1 = Rotation.from_rotvec([0, np.radians(3), 0]).as_matrix()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (R1, np.array([-0.3, 0.0, 0.01]))}
    rs = corridor_rig(n_frames, {0: cam, 1: cam}, truth, seed=seed)
    sc = rs.scene
    rng = np.random.default_rng(seed + 100)
    images = {}
    for n, (R, t) in sc.poses.items():
        if rs.image_camera[n] == 1:
            R, t = Rotation.from_rotvec(rng.normal(0, pose_noise, 3)).as_matrix() @ R, t + rng.normal(0, pose_noise, 3)
        images[n] = ImagePose(rs.image_camera[n], R, scale * t, rs.image_frame[n])
    frames = {}
    for f, (R, t) in rs.rig_from_world.items():
        frames[f] = Frame(0, R, scale * t, {c: n for n, c in rs.image_camera.items() if rs.image_frame[n] == f})
    P, M = len(sc.points_in_world), len(sc.obs_point)
    X = scale * (sc.points_in_world + rng.normal(0, 0.005, (P, 3)))
    rec = Reconstruction({0: cam, 1: cam}, images, np.arange(P), X, np.zeros((P, 3), np.uint8), np.zeros(P),
                         np.full(P, "", dtype=object), sc.obs_image.astype(object), sc.obs_point.copy(),
                         sc.obs_pixels.copy(), rigs={0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: right})},
                         frames=frames)
    C = [-R.T @ t for R, t in (sc.poses[f"cam0/{k:04d}"] for k in (0, n_frames - 1))]
    return rec, truth[1], float(np.linalg.norm(C[1] - C[0]))


def _left_distance(rec, n_frames):
    return float(np.linalg.norm(rec.images[f"cam0/{n_frames - 1:04d}"].center_in_world
                                - rec.images["cam0/0000"].center_in_world))


def test_refinement_keeps_a_known_rig_and_its_metric_scale():
    # seed 6: 10 frames, the reconstruction 3 % too large, the known rig's baseline brings it back
    from omnisfm.sfm import refine as RF

    R1 = Rotation.from_rotvec([0, np.radians(3), 0]).as_matrix()
    rec, _, d_true = _rig_reconstruction(6, 10, RigCamera(R1, np.array([-0.3, 0.0, 0.01])), 1.03, 0.002)
    res = RF.run(RF.RefineOptions(intrinsics=RF.IntrinsicsMode.FIXED, pixel_sigma=0.5), rec)
    assert res.success, res.message
    out = res.reconstruction
    assert abs(_left_distance(out, 10) / d_true - 1) < 0.002  # metric again (3 % before)
    assert max(max(v) for v in out.rig_residuals().values()) < 1e-9
    assert set(out.frames) == set(rec.frames)


def test_refinement_refines_an_estimated_cam_from_rig():
    # seed 6: cam_from_rig of camera 1 to be refined, given 1 deg and 2 cm off the truth; the right
    # images' poses 0.002 rad / 2 mm off; the scale gauge keeps the (true) left-camera distance
    from omnisfm.sfm import refine as RF

    R1 = Rotation.from_rotvec([0, np.radians(3), 0]).as_matrix()
    given = RigCamera(Rotation.from_rotvec([np.radians(1.0), 0, 0]).as_matrix() @ R1, np.array([-0.28, 0.01, 0.0]), True)
    rec, (Rt, tt), d_true = _rig_reconstruction(6, 10, given, 1.0, 0.002)
    res = RF.run(RF.RefineOptions(intrinsics=RF.IntrinsicsMode.FIXED, pixel_sigma=0.5), rec)
    assert res.success, res.message
    est = res.reconstruction.rigs[0].cameras[1]
    assert est.refine
    assert np.degrees(Rotation.from_matrix(est.R_cam_from_rig @ Rt.T).magnitude()) < 0.02
    assert np.linalg.norm(est.t_cam_from_rig - tt) < 0.001  # metres
    assert max(max(v) for v in res.reconstruction.rig_residuals().values()) < 1e-9


def test_reconstruct_command_from_the_images_of_a_two_camera_rig(tmp_path):
    # A stereo rig of two 190-degree fisheyes (256 x 256, 15 cm apart, looking sideways at the
    # wall) moving 15 cm per frame through the textured room of calib.sim.textured_scene (seed
    # 0), 5 frames rendered: `omnisfm reconstruct --images ROOT --calib left=... --calib right=...
    # --rig rigs.yaml` (ROOT/left, ROOT/right); features per camera, every pair matched, the
    # known rig fixes the scale
    import cv2
    import yaml

    from calib.camera import so3
    from calib.io.atomic import atomic_write_text
    from calib.io.calibration import camera_to_dict
    from calib.sim.textured_scene import dual_fisheye_cameras, make_room, render_room
    from omnisfm.cli import main
    from omnisfm.io import reconstruction as recon_io

    cam, _ = dual_fisheye_cameras(size=256, fov_deg=190.0)
    room = make_room(length=6.0, width=3.0, height=2.5, seed=0)
    base = np.array([-0.15, 0.0, 0.0])
    vv, uu = np.mgrid[0:256, 0:256]
    circle = (uu - cam.cx) ** 2 + (vv - cam.cy) ** 2 <= (0.48 * 256) ** 2
    truth = {}
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        atomic_write_text(tmp_path / f"{side}.yaml", yaml.safe_dump(camera_to_dict(cam)))
    for i in range(5):
        C = np.array([1.5 + 0.15 * i, 0.2 * np.sin(0.5 * i), 0.05 * np.cos(i)])
        R = so3.exp(np.array([np.pi / 2, 0.0, 0.0])) @ so3.exp(np.array([0.02 * np.sin(i), 0.02 * np.cos(i), 0.04 * i])).T
        truth[f"frame{i}.png"] = C
        for side, tc in (("left", np.zeros(3)), ("right", base)):
            cv2.imwrite(str(tmp_path / side / f"frame{i}.png"),
                        render_room(cam, room, R, -R @ C + tc, supersample=2, mask=circle))
    rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: RigCamera(np.eye(3), base)})}
    atomic_write_text(tmp_path / "rigs.yaml", yaml.safe_dump(recon_io.rigs_to_dict(rig)))
    code = main(["reconstruct", "--images", str(tmp_path), "--calib", f"left={tmp_path / 'left.yaml'}",
                 "--calib", f"right={tmp_path / 'right.yaml'}", "--rig", str(tmp_path / "rigs.yaml"),
                 "--intrinsics", "fixed", "--out", str(tmp_path / "r")])
    assert code == 0
    rec = recon_io.read(tmp_path / "r")
    assert len(rec.images) == 10 and len(rec.frames) == 5
    assert set(rec.frames["frame3.png"].images.values()) == {"left/frame3.png", "right/frame3.png"}
    assert max(max(v) for v in rec.rig_residuals().values()) < 1e-9
    fids = sorted(rec.frames)
    Ce = np.array([-rec.frames[f].R_rig_from_world.T @ rec.frames[f].t_rig_from_world for f in fids])
    s, Rs, ts = similarity_align(Ce, np.array([truth[f] for f in fids]))
    assert abs(s - 1) < 0.02  # metric from the rig (0.17 % and 0.2 mm measured)
    assert np.sqrt(np.mean(np.sum((s * Ce @ Rs.T + ts - np.array([truth[f] for f in fids])) ** 2, axis=1))) < 0.003
