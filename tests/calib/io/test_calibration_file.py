"""calib.yaml: the covariance block written and read back (seeded simulation)."""
import numpy as np
import pytest

from calib import calibrate as C
from calib.errors import InputError
from calib.io.calibration import IntrinsicsCovariance, read_calibration, write_calibration
from calib.sim.three_planes import puig_setup


def test_covariance_written_and_read(tmp_path):
    # seed 8: the full covariance of the estimated intrinsics round-trips, std is its diagonal
    sim = puig_setup(xi=0.96, f=360.0, noise_px=0.5, seed=8)
    res = C.run(C.CalibrationOptions(width=sim.camera.width, height=sim.camera.height,
                                     distortion=C.Distortion.RADIAL, fixed={"k2": 0.0}), sim.correspondences)
    write_calibration(tmp_path / "calib.yaml", res)
    cam, doc = read_calibration(tmp_path / "calib.yaml")
    cov = doc["covariance"]
    assert isinstance(cov, IntrinsicsCovariance)
    assert cov.names == res.estimated == ("xi", "fx", "fy", "cx", "cy", "k1")
    np.testing.assert_allclose(cov.matrix, res.covariance, rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.sqrt(np.diag(cov.matrix)), [doc["std"][n] for n in cov.names], rtol=1e-12)
    np.testing.assert_allclose(cov.values, [getattr(res.camera, n) for n in cov.names], rtol=1e-15)
    assert doc["fixed"] == {"k2": 0.0} and doc["sigma0_px"] == pytest.approx(res.sigma0_px)
    # a malformed block is bad input
    text = (tmp_path / "calib.yaml").read_text().replace("  - fx\n", "  - fy\n", 1)
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(InputError):
        read_calibration(tmp_path / "bad.yaml")
