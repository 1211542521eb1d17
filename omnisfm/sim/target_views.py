"""The three-plane target and two-view setup of Puig et al. 2011, Sect. 6.3 (Fig. 6), in simulation.

Three planar grids of 210 x 294 mm meet at a corner; each carries 6 x 8 points at 42 mm (144 in
all). The angles between the planes' normals are Puig et al.'s measured ones, alpha = 90.06,
beta = 89.60, gamma = 90.54 degrees (between faces a-b, a-c and b-c). The camera is Puig et al.'s
hyper-catadioptric one (Table 3: f = 279.84, c = (531.83, 407.98), xi = 0.96, 1024 x 768).
"""
from __future__ import annotations

import numpy as np

from calib.camera.sphere import SphereCamera
from calib.camera import so3
from calib.sim.three_planes import look_at

ANGLES_DEG = {("a", "b"): 90.06, ("a", "c"): 89.60, ("b", "c"): 90.54}


def puig_sfm_camera() -> SphereCamera:
    return SphereCamera(width=1024, height=768, xi=0.96, fx=279.84, fy=279.84, cx=531.83, cy=407.98)


def _normals(angles_deg: dict | None = None) -> dict[str, np.ndarray]:
    angles_deg = ANGLES_DEG if angles_deg is None else angles_deg
    na = np.array([1.0, 0.0, 0.0])
    ab = np.radians(angles_deg[("a", "b")])
    nb = np.array([np.cos(ab), np.sin(ab), 0.0])
    ca, cb = np.cos(np.radians(angles_deg[("a", "c")])), np.cos(np.radians(angles_deg[("b", "c")]))
    x = ca
    y = (cb - nb[0] * x) / nb[1]
    nc = np.array([x, y, np.sqrt(1 - x * x - y * y)])
    return {"a": na, "b": nb, "c": nc}


def puig_sfm_target(angles_deg: dict | None = None) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Points (144, 3) in metres, face labels (144,) and the unit normals of the faces.

    angles_deg: the angles between the normals {("a", "b"): .., ("a", "c"): .., ("b", "c"): ..}
    (default ANGLES_DEG, Puig et al.'s); other values give targets with non-perpendicular faces.

    Face k lies in the plane through the origin with normal n_k; its grid spans 210 mm along one
    in-plane axis and 294 mm along the other, starting 20 mm from the corner. The in-plane axes
    are those of the perpendicular corner (faces x = 0, y = 0, z = 0) projected onto each plane."""
    normals = _normals(angles_deg)
    axes = {"a": (np.array([0.0, 1, 0]), np.array([0.0, 0, 1])), "b": (np.array([0.0, 0, 1]), np.array([1.0, 0, 0])),
            "c": (np.array([1.0, 0, 0]), np.array([0.0, 1, 0]))}
    pts, labels = [], []
    g1, g2 = np.arange(6) * 0.042, np.arange(8) * 0.042
    for lab in ("a", "b", "c"):
        n = normals[lab]
        u, v = axes[lab]
        u = u - (u @ n) * n
        u /= np.linalg.norm(u)
        v = np.cross(n, u) if np.cross(n, u) @ v > 0 else -np.cross(n, u)
        A, B = np.meshgrid(0.02 + g1, 0.02 + g2)
        pts.append(A.reshape(-1, 1) * u + B.reshape(-1, 1) * v)
        labels += [lab] * A.size
    return np.vstack(pts), np.array(labels, dtype=object), normals


def puig_sfm_poses(distance: float = 0.40, baseline: float = 0.15) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Two cameras at `distance` from the corner, looking at it from the octant of the faces,
    `baseline` metres apart (Fig. 6b's configuration, approximately)."""
    diag = np.ones(3) / np.sqrt(3)
    side = np.cross(diag, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    half = np.arcsin(0.5 * baseline / distance)
    return {name: look_at(distance * (so3.exp(sign * half * np.cross(diag, side)) @ diag))
            for name, sign in (("left", 1.0), ("right", -1.0))}
