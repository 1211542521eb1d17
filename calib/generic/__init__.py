"""Generic (ray-based) camera calibration, after Ramalingam and Sturm 2017, "A Unifying Model for
Camera Calibration": a camera is a table of rays per sample point, calibrated from object points
seen by each sample in several views of a calibration object of unknown pose.

Modules: result (shared result types and helpers), synthetic (synthetic cameras and data),
camera (the generic camera: ray table, interpolation, projection, .npz files), central, axial,
noncentral (the calibration algorithms), raybundle (ray-point bundle adjustment, Sect. 7).
"""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    # calib.generic.result
    "DEFAULT_REL_TOL": "calib.generic.result",
    "GenericCalibration": "calib.generic.result",
    "TensorFit": "calib.generic.result",
    "fit_tensor": "calib.generic.result",
    "point_ray_distances": "calib.generic.result",
    "points_to_ref": "calib.generic.result",
    "rays_from_points": "calib.generic.result",
    # calib.generic.axial
    "AxialOptions": "calib.generic.axial",
    "AxialPlanarTwoView": "calib.generic.axial",
    "AxialTwoView": "calib.generic.axial",
    "PlueckerLine": "calib.generic.axial",
    "axial_coefficient_matrix": "calib.generic.axial",
    "axial_planar_two_view": "calib.generic.axial",
    "axial_rank": "calib.generic.axial",
    "axial_two_view": "calib.generic.axial",
    "axis_frame": "calib.generic.axial",
    "calibrate_axial": "calib.generic.axial",
    "pluecker_matrix": "calib.generic.axial",
    # calib.generic.camera
    "FORMAT_NAME": "calib.generic.camera",
    "FORMAT_VERSION": "calib.generic.camera",
    "GenericCamera": "calib.generic.camera",
    "classify_centres": "calib.generic.camera",
    # calib.generic.central
    "CentralOptions": "calib.generic.central",
    "calibrate_central_2d": "calib.generic.central",
    "calibrate_central_3d": "calib.generic.central",
    "calibrate_central_planar": "calib.generic.central",
    # calib.generic.noncentral
    "NonCentralOptions": "calib.generic.noncentral",
    "calibrate_noncentral_2d": "calib.generic.noncentral",
    "calibrate_noncentral_2d_linear": "calib.generic.noncentral",
    "calibrate_noncentral_3d": "calib.generic.noncentral",
    "calibrate_noncentral_planar": "calib.generic.noncentral",
    "mirror_solution": "calib.generic.noncentral",
    "noncentral_tensor_fits": "calib.generic.noncentral",
    # calib.generic.raybundle
    "RayBundleOptions": "calib.generic.raybundle",
    "RayBundleResult": "calib.generic.raybundle",
    "closest_point_to_rays": "calib.generic.raybundle",
    "pluecker_from_point_dir": "calib.generic.raybundle",
    "refine_rays": "calib.generic.raybundle",
    # calib.generic.synthetic
    "RayCamera": "calib.generic.synthetic",
    "correspondences": "calib.generic.synthetic",
    "correspondences_2d": "calib.generic.synthetic",
    "misaligned_catadioptric": "calib.generic.synthetic",
    "random_camera": "calib.generic.synthetic",
    "random_camera_2d": "calib.generic.synthetic",
    "random_pose": "calib.generic.synthetic",
    "random_pose_2d": "calib.generic.synthetic",
    "random_poses": "calib.generic.synthetic",
    "random_poses_2d": "calib.generic.synthetic",
    "rot2": "calib.generic.synthetic",
    "sphere_camera_to_rays": "calib.generic.synthetic",
    "stereo_pair": "calib.generic.synthetic",
    "truth_in_ref": "calib.generic.synthetic",
    "calibration_errors": "calib.generic.synthetic",
})
