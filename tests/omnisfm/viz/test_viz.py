"""Every stage's recording, read back with rerun's own reader (rerun.chunk.RrdReader), has its
entities with the expected counts, so the logging cannot silently rot."""
import numpy as np
import pytest

from calib import calibrate as C
from omnisfm.sim.scenes import default_camera, random_scene
from calib.sim.three_planes import puig_setup
from omnisfm import measure as M
from omnisfm.sfm import incremental as RC
from omnisfm.sfm import refine as RF
from omnisfm.viz import log as viz


def test_calibration_recording(tmp_path):
    sim = puig_setup(n_images=2, seed=1)
    res = C.run(C.CalibrationOptions(width=1000, height=1000), sim.correspondences)
    with viz.recording(tmp_path / "c.rrd") as rec:
        viz.log_calibration(rec, res, sim.correspondences)
    n = viz.read_instances(tmp_path / "c.rrd")
    rows = viz.read_entities(tmp_path / "c.rrd")
    assert n["/world/target/points"] == len(np.unique(sim.correspondences.points.round(9), axis=0))
    for name, idx in sim.correspondences.by_image().items():
        for what in ("measured", "reprojected", "residuals", "ray_error_deg"):
            assert n[f"/images/{name}/{what}"] == len(idx)
        assert f"/world/cameras/{name}" in rows
    assert n["/plots/calibration/rms_px"] == 2
    assert rows["/plots/calibration/cost"] == len(res.cost_history)
    assert "/summary/calibration" in rows


@pytest.fixture(scope="module")
def refined():
    cam = default_camera()
    scene = random_scene(cam, n_points=200, n_images=4, seed=3)
    rec = RC.run(RC.ReconstructOptions(), cam, scene.tracks())
    return rec, RF.run(RF.RefineOptions(), rec.reconstruction)


def test_reconstruction_and_refinement_recording(tmp_path, refined):
    rec, ref = refined
    r = rec.reconstruction
    with viz.recording(tmp_path / "r.rrd") as rr_rec:
        viz.log_reconstruction(rr_rec, r, registration_order=rec.registration_order, n_ray_tracks=3)
        viz.log_refinement(rr_rec, r, ref)
    n = viz.read_instances(tmp_path / "r.rrd")
    rows = viz.read_entities(tmp_path / "r.rrd")
    assert n["/world/before/points"] == len(r.track_ids)
    assert n["/world/points"] == len(ref.reconstruction.track_ids) == n["/world/residuals"]
    assert sum(e.startswith("/world/cameras/") for e in rows) == len(r.images) == 4
    assert sum(e.startswith("/world/before/cameras/") for e in rows) == 4
    assert sum(e.startswith("/world/rays/") for e in rows) == 3
    assert n["/world/covariance"] == 50
    for name in r.images:
        assert n[f"/images/{name}/keypoints"] == int((ref.reconstruction.obs_image == name).sum())
    assert rows["/plots/refinement/cost"] == len(ref.reconstruction.summary["refinement"]["cost_history"])


def test_measurement_recording(tmp_path, refined):
    _, ref = refined
    meas = M.run(M.MeasureOptions(max_planes=2), ref.reconstruction)
    with viz.recording(tmp_path / "m.rrd") as rec:
        viz.log_measurements(rec, ref.reconstruction, meas)
    n = viz.read_instances(tmp_path / "m.rrd")
    assert n["/world/planes/points"] == len(ref.reconstruction.track_ids)
    for p in meas.planes:
        assert n[f"/world/planes/{p.label}"] == 4  # a quad per plane
    assert "/summary/measurement" in viz.read_entities(tmp_path / "m.rrd")


def test_recording_is_atomic(tmp_path):
    with pytest.raises(RuntimeError):
        with viz.recording(tmp_path / "x.rrd"):
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
