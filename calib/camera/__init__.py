"""Camera models: the sphere model (pixels <-> unit rays), rotations, lifting pixels to
rays with their covariances, and the mirror relations of a real catadioptric system."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "sphere": "calib.camera.sphere",
    "so3": "calib.camera.so3",
    "rays": "calib.camera.rays",
    "mirror": "calib.camera.mirror",
    "SphereCamera": "calib.camera.sphere",
    "INTRINSIC_NAMES": "calib.camera.sphere",
    "angle_between_deg": "calib.camera.sphere",
    "lift_pixels": "calib.camera.rays",
    "ray_covariances": "calib.camera.rays",
    "project_rays": "calib.camera.rays",
})
