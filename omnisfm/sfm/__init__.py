"""Structure from motion: features and matching on rays, tracks, scene masks, the
incremental mapper, the COLMAP engine, its database and image retrieval, the refinement stage and the pipeline
that chains them."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "features": "omnisfm.sfm.features",
    "tracks": "omnisfm.sfm.tracks",
    "masks": "omnisfm.sfm.masks",
    "incremental": "omnisfm.sfm.incremental",
    "refine": "omnisfm.sfm.refine",
    "pipeline": "omnisfm.sfm.pipeline",
    "colmap_db": "omnisfm.sfm.colmap_db",
    "colmap_engine": "omnisfm.sfm.colmap_engine",
    "retrieval": "omnisfm.sfm.retrieval",
    "Tracks": "omnisfm.sfm.tracks",
    "MatchingOptions": "omnisfm.sfm.features",
    "MatchingReport": "omnisfm.sfm.features",
})
