"""The calibration file (calib.yaml).

calib.yaml holds (YAML mapping):
  model: sphere
  image_width, image_height: pixels
  xi, fx, fy, cx, cy, skew, k1, k2, p1, p2, tilt_x, tilt_y: the intrinsics (calib.camera)
  rms_px: overall RMS reprojection error in pixels
  sigma0_px: the a-posteriori noise estimate sqrt(2 cost / (n_residuals - n_parameters)) in
      pixels (optional); `sigma_known: true` when the covariances use a given pixel noise instead
  std: {name: 1-sigma} for every estimated intrinsic
  covariance: {parameters: [names of the estimated intrinsics, in INTRINSIC_NAMES order
      (xi, fx, fy, cx, cy, skew, k1, k2, p1, p2, tilt_x, tilt_y)], matrix: n x n list} the full
      covariance of the estimated intrinsics (units of the parameters squared, poses
      marginalised), the same numbers as `std` on its diagonal (optional: older files lack it)
  fixed: {name: value} intrinsics held at a given value, not estimated (optional)
  images: {image id: {R_cam_from_world: 3x3 list, t_cam_from_world: 3 list, rms_px, n_points}}
  warnings: list of strings (optional)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import yaml

from calib.camera.sphere import INTRINSIC_NAMES, SphereCamera
from calib.errors import InputError
from calib.io.atomic import atomic_write_text


@dataclass(frozen=True)
class IntrinsicsCovariance:
    """A Gaussian on some intrinsics: names (in INTRINSIC_NAMES order), values (n,) its mean (the
    calibrated values), matrix (n, n) its covariance (units of the parameters squared)."""

    names: tuple[str, ...]
    values: np.ndarray
    matrix: np.ndarray

    def as_dict(self, with_values: bool = False) -> dict:
        d = {"parameters": list(self.names)}
        if with_values:
            d["values"] = [float(v) for v in self.values]
        d["matrix"] = [[float(v) for v in row] for row in np.asarray(self.matrix)]
        return d

    @staticmethod
    def from_dict(d, camera: SphereCamera, where: str) -> "IntrinsicsCovariance":
        """The block written by as_dict; values from the block or, without them, the camera's."""
        try:
            names = tuple(str(n) for n in d["parameters"])
            matrix = np.array(d["matrix"], dtype=float)
            values = (np.array(d["values"], dtype=float) if "values" in d
                      else np.array([getattr(camera, n) for n in names], dtype=float))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"{where}: bad covariance block ({e})") from None
        bad = [n for n in names if n not in INTRINSIC_NAMES]
        if bad or len(set(names)) != len(names):
            raise InputError(f"{where}: covariance parameters must be distinct names from {INTRINSIC_NAMES}, got {names}")
        if list(names) != sorted(names, key=INTRINSIC_NAMES.index):
            raise InputError(f"{where}: covariance parameters must follow the order {INTRINSIC_NAMES}")
        n = len(names)
        if matrix.shape != (n, n) or values.shape != (n,) or not np.isfinite(matrix).all():
            raise InputError(f"{where}: the covariance matrix must be a finite {n} x {n} matrix")
        sd = np.sqrt(np.abs(np.diag(matrix)))
        if np.any(np.diag(matrix) <= 0) or np.any(np.abs(matrix - matrix.T) > 1e-6 * np.outer(sd, sd)):
            raise InputError(f"{where}: the covariance matrix must be symmetric with a positive diagonal")
        return IntrinsicsCovariance(names, values, 0.5 * (matrix + matrix.T))


def camera_to_dict(camera: SphereCamera) -> dict:
    d = {"model": "sphere", "image_width": int(camera.width), "image_height": int(camera.height)}
    d.update({n: float(getattr(camera, n)) for n in INTRINSIC_NAMES})
    return d


def camera_from_dict(d: dict, where: str = "calibration") -> SphereCamera:
    if not isinstance(d, dict) or d.get("model") != "sphere":
        raise InputError(f"{where}: not a sphere-model calibration (need 'model: sphere')")
    try:
        vals = {n: float(d.get(n, 0.0)) for n in INTRINSIC_NAMES}
        for n in ("xi", "fx", "fy", "cx", "cy"):
            if n not in d:
                raise KeyError(n)
        return SphereCamera(width=int(d["image_width"]), height=int(d["image_height"]), **vals)
    except KeyError as e:
        raise InputError(f"{where}: missing field {e.args[0]}") from None
    except (TypeError, ValueError) as e:
        raise InputError(f"{where}: bad value ({e})") from None


def write_calibration(path, result) -> None:
    """Write a calib.CalibrationResult as calib.yaml, atomically."""
    d = camera_to_dict(result.camera)
    d["rms_px"] = float(result.rms_px)
    if getattr(result, "sigma0_px", None) is not None:
        d["sigma0_px"] = float(result.sigma0_px)
        if getattr(result, "sigma_known", False):
            d["sigma_known"] = True
    d["std"] = {k: float(v) for k, v in result.std.items()}
    cov = np.asarray(result.covariance, dtype=float)
    if len(result.estimated) and cov.shape == (len(result.estimated),) * 2 and np.isfinite(cov).all():
        d["covariance"] = IntrinsicsCovariance(tuple(result.estimated), np.zeros(len(result.estimated)), cov).as_dict()
    if getattr(result, "fixed", None):
        d["fixed"] = {k: float(v) for k, v in result.fixed.items()}
    d["images"] = {
        str(name): {"R_cam_from_world": np.asarray(im.R_cam_from_world).tolist(),
                    "t_cam_from_world": np.asarray(im.t_cam_from_world).tolist(),
                    "rms_px": float(im.rms_px), "n_points": int(im.n_points)}
        for name, im in result.images.items()}
    if result.warnings:
        d["warnings"] = list(result.warnings)
    atomic_write_text(path, yaml.safe_dump(d, sort_keys=False))


def read_calibration(path) -> tuple[SphereCamera, dict]:
    """Read calib.yaml: the camera and the whole mapping; its `covariance` entry, when present, is
    returned as an IntrinsicsCovariance (values: the file's intrinsics)."""
    try:
        with open(path, encoding="utf-8") as f:
            d = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as e:
        raise InputError(f"cannot read calibration {path}: {getattr(e, 'strerror', None) or e}") from None
    camera = camera_from_dict(d, str(path))
    if d.get("covariance") is not None:
        d["covariance"] = IntrinsicsCovariance.from_dict(d["covariance"], camera, str(path))
    return camera, d
