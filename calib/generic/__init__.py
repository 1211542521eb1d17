"""Generic (ray-based) camera calibration, after Ramalingam and Sturm 2017, "A Unifying Model for
Camera Calibration": a camera is a table of rays per sample point, calibrated from object points
seen by each sample in several views of a calibration object of unknown pose.

Modules: result (shared result types and helpers), synthetic (synthetic cameras and data),
camera (the generic camera: ray table, interpolation, projection, .npz files), central, axial,
noncentral (the calibration algorithms), raybundle (ray-point bundle adjustment, Sect. 7).
"""
from calib.generic.result import (
    DEFAULT_REL_TOL,
    GenericCalibration,
    TensorFit,
    fit_tensor,
    point_ray_distances,
    points_to_ref,
    rays_from_points,
)
from calib.generic.camera import FORMAT_NAME, FORMAT_VERSION, GenericCamera, classify_centres
from calib.generic.central import (
    CentralOptions,
    calibrate_central_2d,
    calibrate_central_3d,
    calibrate_central_planar,
)
from calib.generic.noncentral import (
    NonCentralOptions,
    calibrate_noncentral_2d,
    calibrate_noncentral_2d_linear,
    calibrate_noncentral_3d,
    calibrate_noncentral_planar,
    mirror_solution,
    noncentral_tensor_fits,
)
from calib.generic.raybundle import (
    RayBundleOptions,
    RayBundleResult,
    closest_point_to_rays,
    pluecker_from_point_dir,
    refine_rays,
)
from calib.generic.synthetic import (
    RayCamera,
    correspondences,
    correspondences_2d,
    misaligned_catadioptric,
    random_camera,
    random_camera_2d,
    random_pose,
    random_pose_2d,
    random_poses,
    random_poses_2d,
    rot2,
    sphere_camera_to_rays,
    stereo_pair,
    truth_in_ref,
    calibration_errors,
)

__all__ = [
    "DEFAULT_REL_TOL",
    "GenericCalibration",
    "TensorFit",
    "fit_tensor",
    "point_ray_distances",
    "points_to_ref",
    "rays_from_points",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "GenericCamera",
    "classify_centres",
    "CentralOptions",
    "calibrate_central_2d",
    "calibrate_central_3d",
    "calibrate_central_planar",
    "NonCentralOptions",
    "calibrate_noncentral_2d",
    "calibrate_noncentral_2d_linear",
    "calibrate_noncentral_3d",
    "calibrate_noncentral_planar",
    "mirror_solution",
    "noncentral_tensor_fits",
    "RayBundleOptions",
    "RayBundleResult",
    "closest_point_to_rays",
    "pluecker_from_point_dir",
    "refine_rays",
    "RayCamera",
    "correspondences",
    "correspondences_2d",
    "misaligned_catadioptric",
    "random_camera",
    "random_camera_2d",
    "random_pose",
    "random_pose_2d",
    "random_poses",
    "random_poses_2d",
    "rot2",
    "sphere_camera_to_rays",
    "stereo_pair",
    "truth_in_ref",
    "calibration_errors",
]
