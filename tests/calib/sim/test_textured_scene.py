"""The textured room renderer: what a pixel shows is the texture where its ray meets the room,
for the true pose (seed 0)."""
import numpy as np

from calib.camera.sphere import SphereCamera
from calib.sim.textured_scene import _sample, catadioptric_sequence, dual_fisheye_cameras, make_room, render_room


def test_pixels_show_the_room_along_their_rays():
    room = make_room(length=4.0, width=3.0, height=2.5, texels_per_metre=40, seed=0)
    cam = SphereCamera(width=120, height=120, xi=0.9, fx=40, fy=40, cx=60, cy=60)
    images, poses = catadioptric_sequence(cam, room, 2)
    name = next(iter(images))
    R, t = poses[name]
    img = images[name]
    assert img.shape == (120, 120) and img.dtype == np.uint8 and img.std() > 30
    px = np.array([[10.0, 60.0], [60.0, 10.0], [100.0, 100.0], [60.0, 60.0]])
    rays, ok = cam.unproject(px)
    assert ok.all()
    expect = _sample(room, -R.T @ t, rays @ R)
    assert np.abs(img[px[:, 1].astype(int), px[:, 0].astype(int)] - expect).max() <= 0.5
    # another pose sees another image
    moved = render_room(cam, room, R, t + np.array([0.0, 0.0, 0.05]))
    assert np.mean(moved != img) > 0.2


def test_dual_fisheye_lenses_back_to_back():
    cam, R_back_from_front = dual_fisheye_cameras(size=200, fov_deg=190)
    assert np.allclose(R_back_from_front @ [0, 0, 1], [0, 0, -1])
    edge = np.array([[np.sin(np.radians(95)), 0, np.cos(np.radians(95))]])
    px, ok = cam.project(edge)
    assert ok.all() and abs(px[0, 0] - 100 - 0.48 * 200) < 1e-6
