"""Rig constraints for the bundle adjustment: the images of one frame (taken at one instant by
the cameras of a rig) keep their relative poses, and cam_from_rig may be a variable.

Notation: GTSAM's world_from_cam Pose3 variables T_i (omnisfm.bundle.factor) and per camera c
of a rig Q_c = rig_from_cam_c = (cam_from_rig)^-1 (the reference camera's is the identity). For
two images a, j of one frame (cameras c_a, c_j) both give the frame's world_from_rig,
T_a Q_a^-1 = T_j Q_j^-1, i.e. the relative pose a_from_j = T_a^-1 T_j = Q_a^-1 Q_j =
a_from_rig o (j_from_rig)^-1, constant over the frames. One factor per non-anchor image of a
frame (the anchor: its first image), with sigmas (rad, metres) on the tangent (omega, v):

- cam_from_rig known for both (RigCamera.refine False, or held): the BetweenFactorPose3
  T_a^-1 T_j = a_from_j; a held image is a constant, so its partner gets the PriorFactorPose3
  T_a = T_j o j_from_a (or T_j = T_a o a_from_j);
- cam_from_rig a variable for either (the joint model of COLMAP's bundle adjuster: rig_from_world
  per frame, cam_from_rig per camera, here with per-image poses and a stiff constraint): the
  factor `frame_pair_factor` with error

      e = Log(X^-1 Y),   X = T_a Q_a^-1,   Y = T_j Q_j^-1            (6,) (omega, v)

  over the keys that are variables among T_a, T_j, Q_a, Q_j (key `rig_key(c)`, a Pose3). With
  GTSAM's right perturbations T Exp(xi), Q Exp(eta), X Exp(Ad_Qa xi_a - Ad_Qa eta_a) and likewise
  Y, so with E = X^-1 Y and J = Pose3.LogmapDerivative(E) (the inverse right Jacobian):

      de/dxi_a = -J Ad_{E^-1} Ad_{Q_a},   de/deta_a = J Ad_{E^-1} Ad_{Q_a},
      de/dxi_j =  J Ad_{Q_j},             de/deta_j = -J Ad_{Q_j}.

  The cam_from_rig variables are camera-side columns of the reduced system
  (omnisfm.bundle.schur.Columns extra keys); they are determined by the frames alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from calib.camera.so3 import project_to_rotation
from omnisfm.bundle.factor import cam_from_world_from_pose3, pose3_from_cam_from_world, pose_key

__all__ = ["relative_pose", "mean_cam_from_rig", "rig_key", "cam_from_rig_of", "frame_pair_error", "frame_pair_factor",
           "RigConstraints", "rig_constraints"]


def rig_key(c: int) -> int:
    """Key of camera c's rig_from_cam Pose3 variable (its cam_from_rig to be refined)."""
    return gtsam.symbol("r", int(c))


def cam_from_rig_of(values: gtsam.Values) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Camera index -> cam_from_rig (R, t) of every rig_key variable in `values` (e.g.
    BundleResult.constraint_values)."""
    out = {}
    for k in values.keys():
        s = gtsam.Symbol(k)
        if chr(s.chr()) == "r":
            out[int(s.index())] = cam_from_world_from_pose3(values.atPose3(k))
    return out


def relative_pose(cam_a_from_rig, cam_j_from_rig) -> tuple[np.ndarray, np.ndarray]:
    """a_from_j = a_from_rig o (j_from_rig)^-1 as (R, t)."""
    Ra, ta = (np.asarray(v, float) for v in cam_a_from_rig)
    Rj, tj = (np.asarray(v, float) for v in cam_j_from_rig)
    R = Ra @ Rj.T
    return R, ta - R @ tj


def mean_cam_from_rig(pairs) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_rig (R, t) estimated from frames: pairs [((R_cam, t_cam), (R_ref, t_ref)), ...] of
    the camera's and the rig reference camera's cam_from_world in one frame each; the rotation
    nearest to the mean of R_cam R_ref^T and the mean of t_cam - R_cam R_ref^T t_ref."""
    Rs, ts = [], []
    for (Rc, tc), (Rr, tr) in pairs:
        R = np.asarray(Rc) @ np.asarray(Rr).T
        Rs.append(R)
        ts.append(np.asarray(tc) - R @ np.asarray(tr))
    return project_to_rotation(np.mean(Rs, axis=0)), np.mean(ts, axis=0)


def frame_pair_error(T_a: gtsam.Pose3, T_j: gtsam.Pose3, Q_a: gtsam.Pose3, Q_j: gtsam.Pose3):
    """e = Log((T_a Q_a^-1)^-1 T_j Q_j^-1) (6,) and its Jacobians (6, 6) with respect to the right
    perturbations of T_a, T_j, Q_a, Q_j (module docstring)."""
    E = Q_a.compose(T_a.between(T_j)).compose(Q_j.inverse())
    e = gtsam.Pose3.Logmap(E)
    J = gtsam.Pose3.LogmapDerivative(E)
    Aa = J @ E.inverse().AdjointMap() @ Q_a.AdjointMap()
    Aj = J @ Q_j.AdjointMap()
    return e, (-Aa, Aj, Aa, -Aj)


def frame_pair_factor(slots, noise) -> gtsam.CustomFactor:
    """The factor of `frame_pair_error` over slots = 4 entries (T_a, T_j, Q_a, Q_j), each (key,
    None) for a variable or (None, Pose3) for a constant; at least one variable."""
    keys = [k for k, _ in slots if k is not None]
    if not keys:
        raise ValueError("a rig factor needs a variable")

    def err(this, v, H):
        poses = [v.atPose3(k) if k is not None else p for k, p in slots]
        e, jac = frame_pair_error(*poses)
        if H is not None:
            q = 0
            for (k, _), Jk in zip(slots, jac):
                if k is not None:
                    H[q] = Jk
                    q += 1
        return e

    return gtsam.CustomFactor(noise, keys, err)


@dataclass
class RigConstraints:
    """The `constraints` of omnisfm.bundle.adjust.run: calling it with free_image (n_images,) bool
    gives the rig factors (gtsam.NonlinearFactorGraph); `variables` holds the cam_from_rig
    variables (rig_key(c) -> Pose3 rig_from_cam, their initial values; empty when every
    cam_from_rig is known), and `with_variables(values)` the same constraints started from other
    values of them."""

    frames: list
    poses: list
    sigma_rad: float
    sigma_m: float
    variables: gtsam.Values

    def __call__(self, free_image: np.ndarray) -> gtsam.NonlinearFactorGraph:
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, self.sigma_rad), np.full(3, self.sigma_m)])
        g = gtsam.NonlinearFactorGraph()
        for members in self.frames:
            if len(members) < 2:
                continue
            a, cfr_a, var_a = _member(members[0])
            for j, cfr_j, var_j in (_member(mj) for mj in members[1:]):
                if var_a is None and var_j is None:
                    self._known_pair(g, a, cfr_a, j, cfr_j, free_image, noise)
                    continue
                slots = []
                for i in (a, j):
                    slots.append((pose_key(i), None) if free_image[i] else (None, pose3_from_cam_from_world(*self.poses[i])))
                for cfr, var in ((cfr_a, var_a), (cfr_j, var_j)):
                    slots.append((var, None) if var is not None else (None, pose3_from_cam_from_world(*cfr)))
                g.add(frame_pair_factor(slots, noise))
        return g

    def _known_pair(self, g, a, cfr_a, j, cfr_j, free_image, noise) -> None:
        R, t = relative_pose(cfr_a, cfr_j)
        a_from_j = gtsam.Pose3(gtsam.Rot3(R), t)
        if free_image[a] and free_image[j]:
            g.add(gtsam.BetweenFactorPose3(pose_key(a), pose_key(j), a_from_j, noise))
        elif free_image[a]:
            T_j = pose3_from_cam_from_world(*self.poses[j])
            g.add(gtsam.PriorFactorPose3(pose_key(a), T_j.compose(a_from_j.inverse()), noise))
        elif free_image[j]:
            T_a = pose3_from_cam_from_world(*self.poses[a])
            g.add(gtsam.PriorFactorPose3(pose_key(j), T_a.compose(a_from_j), noise))

    def with_variables(self, values: gtsam.Values | None) -> "RigConstraints":
        """The same constraints with the cam_from_rig variables started from `values` (those of
        its keys that are ours)."""
        if values is None:
            return self
        new = gtsam.Values()
        for k in self.variables.keys():
            new.insert(k, values.atPose3(k) if values.exists(k) else self.variables.atPose3(k))
        return RigConstraints(self.frames, self.poses, self.sigma_rad, self.sigma_m, new)

    def cam_from_rig(self, values: gtsam.Values) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Camera index -> cam_from_rig (R, t) of every variable, read from `values`."""
        return {int(gtsam.Symbol(k).index()): cam_from_world_from_pose3(values.atPose3(k))
                for k in self.variables.keys()}


def _member(m):
    """(image, cam_from_rig, variable key or None) of a frame member (image, cfr[, key])."""
    return (m[0], m[1], m[2] if len(m) > 2 else None)


def rig_constraints(frames: list[list[tuple]], poses: list, sigma_rad: float, sigma_m: float) -> RigConstraints:
    """frames: per frame [(problem image index, (R_cam_from_rig, t_cam_from_rig)[, camera index c
    when cam_from_rig is a variable]), ...] (two or more images; the given cam_from_rig of a
    variable is its initial value, the same for every frame of camera c); poses: the problem's
    cam_from_world per image (the held ones are read from it). Returns the RigConstraints
    (module docstring)."""
    variables = gtsam.Values()
    out = []
    for members in frames:
        row = []
        for m in members:
            if len(m) > 2 and m[2] is not None:
                key = rig_key(int(m[2]))
                if not variables.exists(key):
                    variables.insert(key, pose3_from_cam_from_world(*m[1]))
                row.append((m[0], m[1], key))
            else:
                row.append((m[0], m[1]))
        out.append(row)
    return RigConstraints(out, poses, float(sigma_rad), float(sigma_m), variables)
