"""Rigs and frames in the reconstruction folder: rigs.yaml, frames.csv, the images.csv frame column."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.camera.sphere import SphereCamera
from calib.errors import InputError
from omnisfm.io import reconstruction as R


def _rig_recon(seed=3):
    rng = np.random.default_rng(seed)
    cam = SphereCamera(xi=0.9, fx=300, fy=300, cx=500, cy=500, width=1000, height=1000)
    R_c1 = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()  # back-to-back
    rig = R.Rig(0, {0: R.RigCamera(np.eye(3), np.zeros(3)), 1: R.RigCamera(R_c1, np.array([0.0, 0, -0.02]), True)})
    images, frames = {}, {}
    for f in range(3):
        Rf = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
        tf = rng.normal(0, 1, 3)
        fid = f"f{f}"
        frames[fid] = R.Frame(0, Rf, tf, {0: f"a{f}", 1: f"b{f}"})
        for c, name in ((0, f"a{f}"), (1, f"b{f}")):
            Rc, tc = R.compose(rig.cameras[c].R_cam_from_rig, rig.cameras[c].t_cam_from_rig, Rf, tf)
            images[name] = R.ImagePose(c, Rc, tc, fid)
    X = rng.normal(0, 1, (2, 3))
    return R.Reconstruction({0: cam, 1: cam}, images, np.array([4, 7]), X, np.full((2, 3), 9, np.uint8),
                            np.zeros(2), np.array(["", ""], dtype=object), np.array(["a0", "b1"], dtype=object),
                            np.array([4, 7]), np.array([[1.0, 2.0], [3.0, 4.0]]), rigs={0: rig}, frames=frames)


def test_rig_folder_round_trip(tmp_path):
    rec = _rig_recon()
    assert max(max(v) for v in rec.rig_residuals().values()) < 1e-12
    R.write(tmp_path / "r", rec)
    assert (tmp_path / "r" / "rigs.yaml").exists() and (tmp_path / "r" / "frames.csv").exists()
    back = R.read(tmp_path / "r")
    assert set(back.frames) == {"f0", "f1", "f2"} and back.frames["f1"].images == {0: "a1", 1: "b1"}
    rc = back.rigs[0].cameras[1]
    assert rc.refine and np.allclose(rc.R_cam_from_rig, rec.rigs[0].cameras[1].R_cam_from_rig, atol=1e-12)
    assert back.images["b2"].frame == "f2"
    assert max(max(v) for v in back.rig_residuals().values()) < 1e-9


def test_rig_inconsistency_is_input_error(tmp_path):
    rec = _rig_recon()
    R.write(tmp_path / "r", rec)
    text = (tmp_path / "r" / "frames.csv").read_text().replace("f1,0,", "f1,5,")
    (tmp_path / "r" / "frames.csv").write_text(text)
    with pytest.raises(InputError, match="unknown rig"):
        R.read(tmp_path / "r")
    with pytest.raises(InputError, match="reference camera"):
        R.rigs_from_dict({"rigs": {0: {"ref_camera": 3, "cameras": {0: {}}}}}, "x.yaml")
