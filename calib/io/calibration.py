"""The calibration file (calib.yaml).

calib.yaml holds (YAML mapping):
  model: sphere
  image_width, image_height: pixels
  xi, fx, fy, cx, cy, skew, k1, k2, p1, p2, tilt_x, tilt_y: the intrinsics (calib.camera)
  rms_px: overall RMS reprojection error in pixels
  std: {name: 1-sigma} for every estimated intrinsic
  images: {image id: {R_cam_from_world: 3x3 list, t_cam_from_world: 3 list, rms_px, n_points}}
  warnings: list of strings (optional)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from calib.camera.sphere import INTRINSIC_NAMES, SphereCamera
from calib.errors import InputError
from calib.io.atomic import atomic_write_text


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
    d["std"] = {k: float(v) for k, v in result.std.items()}
    d["images"] = {
        str(name): {"R_cam_from_world": np.asarray(im.R_cam_from_world).tolist(),
                    "t_cam_from_world": np.asarray(im.t_cam_from_world).tolist(),
                    "rms_px": float(im.rms_px), "n_points": int(im.n_points)}
        for name, im in result.images.items()}
    if result.warnings:
        d["warnings"] = list(result.warnings)
    atomic_write_text(path, yaml.safe_dump(d, sort_keys=False))


def read_calibration(path) -> tuple[SphereCamera, dict]:
    """Read calib.yaml: the camera and the whole mapping."""
    try:
        with open(path, encoding="utf-8") as f:
            d = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as e:
        raise InputError(f"cannot read calibration {path}: {getattr(e, 'strerror', None) or e}") from None
    return camera_from_dict(d, str(path)), d
