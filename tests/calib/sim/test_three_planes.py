"""Puig et al.'s simulated setup: target geometry and camera placement (Puig et al. 2011, Sect. 5)."""
import numpy as np

from calib.sim.three_planes import camera_pose, puig_setup, puig_target


def test_seed_target_is_three_faces_of_121_points():
    pts, labels = puig_target()
    assert pts.shape == (363, 3)
    for i, face in enumerate(("x0", "y0", "z0")):
        sel = labels == face
        assert sel.sum() == 121
        assert np.all(pts[sel, i] == 0)
        assert pts[sel].min() == 0 and pts[sel].max() == 0.5
        steps = np.unique(np.round(np.diff(np.unique(pts[sel][:, (i + 1) % 3])), 12))
        np.testing.assert_allclose(steps, [0.05])


def test_camera_on_diagonal_looks_at_corner():
    R, t = camera_pose(0.45)
    C = -R.T @ t
    np.testing.assert_allclose(C, np.full(3, 0.45 / np.sqrt(3)), atol=1e-12)
    np.testing.assert_allclose(R @ np.zeros(3) + t, [0, 0, 0.45], atol=1e-12)  # corner on the optical axis
    R2, t2 = camera_pose(0.45, rotation_deg=30.0)
    corner_dir = (R2 @ np.zeros(3) + t2) / 0.45
    assert abs(np.degrees(np.arccos(corner_dir[2])) - 30.0) < 1e-9


def test_noise_and_visibility():
    sim = puig_setup(noise_px=1.0, seed=1)
    clean = puig_setup(noise_px=0.0, seed=1)
    assert len(sim.correspondences) >= 350
    cam = sim.camera
    assert cam.in_image(sim.correspondences.pixels).all()
    R, t = sim.poses["img00"]
    proj, valid = cam.project_world(sim.correspondences.points, R, t)
    assert valid.all()
    d = sim.correspondences.pixels - proj
    assert 0.9 < d.std() < 1.1 and abs(d.mean()) < 0.1
    np.testing.assert_allclose(clean.correspondences.pixels,
                               cam.project_world(clean.correspondences.points, R, t)[0], atol=1e-9)
