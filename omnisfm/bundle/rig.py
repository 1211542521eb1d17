"""Rig constraints for the bundle adjustment: the images of one frame (taken at one instant by
the cameras of a rig) keep their relative poses.

For two images a, j of one frame with cam_from_rig transforms (R_a, t_a), (R_j, t_j), the
relative pose is a_from_j = a_from_rig o (j_from_rig)^-1 = (R_a R_j^T, t_a - R_a R_j^T t_j),
constant over the frames. With GTSAM's world_from_cam Pose3 variables T_a, T_j
(omnisfm.bundle.factor) it is the BetweenFactorPose3 T_a^-1 T_j = a_from_j, one per non-anchor
image of a frame (the anchor: its first image), with sigmas (rad, metres) on the tangent
(omega, v); a held image is a constant, so its partner gets the PriorFactorPose3 T_a = T_j o
j_from_a (or T_j = T_a o a_from_j). With small sigmas this is the rig model of COLMAP's
bundle adjuster (rig_from_world per frame, cam_from_rig per camera) as a stiff soft constraint on
per-image poses; omnisfm.sfm.incremental re-estimates cam_from_rig between adjustments when the
rig file says it may be refined.
"""
from __future__ import annotations

import gtsam
import numpy as np

from omnisfm.bundle.factor import pose3_from_cam_from_world, pose_key

__all__ = ["relative_pose", "rig_constraints"]


def relative_pose(cam_a_from_rig, cam_j_from_rig) -> tuple[np.ndarray, np.ndarray]:
    """a_from_j = a_from_rig o (j_from_rig)^-1 as (R, t)."""
    Ra, ta = (np.asarray(v, float) for v in cam_a_from_rig)
    Rj, tj = (np.asarray(v, float) for v in cam_j_from_rig)
    R = Ra @ Rj.T
    return R, ta - R @ tj


def rig_constraints(frames: list[list[tuple[int, tuple]]], poses: list, sigma_rad: float, sigma_m: float):
    """frames: per frame [(problem image index, (R_cam_from_rig, t_cam_from_rig)), ...] (two or
    more images); poses: the problem's cam_from_world per image (the held ones are read from
    it). Returns the `constraints` callable of omnisfm.bundle.adjust.run: free_image (n_images,)
    bool -> gtsam.NonlinearFactorGraph (module docstring)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, sigma_rad), np.full(3, sigma_m)])

    def build(free_image: np.ndarray) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for members in frames:
            if len(members) < 2:
                continue
            a, cfr_a = members[0]
            for j, cfr_j in members[1:]:
                R, t = relative_pose(cfr_a, cfr_j)
                a_from_j = gtsam.Pose3(gtsam.Rot3(R), t)
                if free_image[a] and free_image[j]:
                    g.add(gtsam.BetweenFactorPose3(pose_key(a), pose_key(j), a_from_j, noise))
                elif free_image[a]:
                    T_j = pose3_from_cam_from_world(*poses[j])
                    g.add(gtsam.PriorFactorPose3(pose_key(a), T_j.compose(a_from_j.inverse()), noise))
                elif free_image[j]:
                    T_a = pose3_from_cam_from_world(*poses[a])
                    g.add(gtsam.PriorFactorPose3(pose_key(j), T_a.compose(a_from_j), noise))
        return g

    return build
