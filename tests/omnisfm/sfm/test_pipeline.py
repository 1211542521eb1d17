"""The pipeline chains the stages: tracks or images -> reconstruction -> refinement -> measurement."""
from __future__ import annotations

import numpy as np
import pytest

from calib.errors import InputError
from omnisfm import measure as M
from omnisfm.geometry.similarity import similarity_align
from omnisfm.sfm import pipeline as P
from omnisfm.sfm import refine as RF
from omnisfm.sim.scenes import default_camera, random_scene


def _trajectory_error(scene, rec) -> float:
    """RMS camera-centre error after a similarity alignment, relative to the scene's spread."""
    names = sorted(rec.images)
    est = np.array([-rec.images[n].R_cam_from_world.T @ rec.images[n].t_cam_from_world for n in names])
    tru = np.array([-scene.poses[n][0].T @ scene.poses[n][1] for n in names])
    s, R, t = similarity_align(est, tru)
    err = np.linalg.norm(s * est @ R.T + t - tru, axis=1)
    return float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(np.sum((tru - tru.mean(0)) ** 2, axis=1))))


def test_tracks_through_reconstruction_refinement_and_measurement():
    # seed 4: 4 images of 300 points around a xi 0.9 camera, 1 px noise
    cam = default_camera()
    scene = random_scene(cam, n_points=300, n_images=4, seed=4)
    seen = []
    out = P.run(P.PipelineOptions(mask=P.MaskMode.NONE, refine=RF.RefineOptions(free_intrinsics=()),
                                  measure=M.MeasureOptions(distances=((0, 1),))),
                P.PipelineInputs(camera=cam, tracks=scene.tracks()), progress=lambda *a: seen.append(a[0]))
    assert out.success, out.message
    assert out.matching is None and out.mask is None
    assert len(out.final.images) == 4 and out.final is out.refinement.reconstruction
    assert 0 < _trajectory_error(scene, out.final) < 0.02
    assert out.measurements is not None and out.measurements.distances[0].unit == "units"
    assert "refine" in seen


def test_each_later_step_is_optional():
    cam = default_camera()
    scene = random_scene(cam, n_points=200, n_images=3, seed=2)
    out = P.run(P.PipelineOptions(mask=P.MaskMode.NONE, refine=None), P.PipelineInputs(camera=cam, tracks=scene.tracks()))
    assert out.success and out.refinement is None and out.measurements is None
    assert out.final is out.reconstruction.reconstruction


def test_failed_stage_is_a_result_not_an_exception():
    cam = default_camera()
    scene = random_scene(cam, n_points=200, n_images=3, seed=2)
    tracks = scene.tracks()
    one = tracks.image == tracks.image[0]  # a single image cannot be reconstructed
    from omnisfm.sfm.tracks import Tracks

    single = Tracks(tracks.image[one], tracks.track[one], tracks.pixels[one], tracks.plane[one])
    out = P.run(P.PipelineOptions(mask=P.MaskMode.NONE), P.PipelineInputs(camera=cam, tracks=single))
    assert not out.success and out.message.startswith("reconstruction failed")
    assert out.final is None and out.refinement is None


def test_featureless_images_end_with_the_matching_reason():
    cam = default_camera(size=200, f=60)
    images = {f"im{k}.png": np.full((200, 200), 128, np.uint8) for k in range(3)}
    out = P.run(P.PipelineOptions(mask=P.MaskMode.NONE), P.PipelineInputs(camera=cam, images=images))
    assert not out.success and "no image pair" in out.message
    assert out.matching is not None and out.matching.n_used == 0 and len(out.matching.pairs) == 3


def test_bad_inputs():
    cam = default_camera()
    scene = random_scene(cam, n_points=50, n_images=2, seed=1)
    with pytest.raises(InputError, match="exactly one"):
        P.run(P.PipelineOptions(), P.PipelineInputs(camera=cam))
    with pytest.raises(InputError, match="exactly one"):
        P.run(P.PipelineOptions(), P.PipelineInputs(camera=cam, tracks=scene.tracks(), images={"a": np.zeros((4, 4))}))
    with pytest.raises(InputError, match="calibration is for 1000 x 1000"):
        P.run(P.PipelineOptions(), P.PipelineInputs(camera=cam, images={"a.png": np.zeros((480, 640), np.uint8)}))
    with pytest.raises(InputError, match="mask"):
        P.run(P.PipelineOptions(mask=P.MaskMode.GIVEN), P.PipelineInputs(camera=cam, tracks=scene.tracks(),
                                                                          mask=np.ones((10, 10), bool)))
