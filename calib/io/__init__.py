"""Files: atomic writes (the one helper), checked CSV reading, image folders, the
calibration file (calib.yaml), correspondence CSVs and the data-set manifests."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "atomic": "calib.io.atomic",
    "csvfile": "calib.io.csvfile",
    "images": "calib.io.images",
    "calibration": "calib.io.calibration",
    "correspondences": "calib.io.correspondences",
    "manifest": "calib.io.manifest",
    "atomic_write_text": "calib.io.atomic",
    "atomic_folder": "calib.io.atomic",
    "read_calibration": "calib.io.calibration",
    "write_calibration": "calib.io.calibration",
    "IntrinsicsCovariance": "calib.io.calibration",
    "Correspondences": "calib.io.correspondences",
})
