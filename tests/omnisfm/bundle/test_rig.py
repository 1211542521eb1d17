"""Rig factors of omnisfm.bundle.rig: the Jacobians of the frame-pair factor against finite
differences, and cam_from_rig as a joint variable of the bundle adjustment (Schur stepper, GTSAM
linear solver, gtsam.LevenbergMarquardtOptimizer) against the truth of a simulated stereo rig."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib.camera import so3
from omnisfm.bundle import adjust as bundle
from omnisfm.bundle import schur
from omnisfm.bundle.rig import frame_pair_error, frame_pair_factor, rig_constraints, rig_key
from omnisfm.sim.sequences import catadioptric_camera, corridor_rig, perturbed_rig_problem


def test_frame_pair_jacobians_match_finite_differences():
    # seed 0: four random poses far from the identity (E is not near the identity either)
    rng = np.random.default_rng(0)
    poses = [gtsam.Pose3.Expmap(rng.normal(0, 1.0, 6)) for _ in range(4)]
    e, jac = frame_pair_error(*poses)
    X = poses[0].compose(poses[2].inverse())
    Y = poses[1].compose(poses[3].inverse())
    np.testing.assert_allclose(e, gtsam.Pose3.Logmap(X.between(Y)), atol=1e-12)
    eps = 1e-6
    for s in range(4):
        num = np.empty((6, 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = eps
            hi, lo = list(poses), list(poses)
            hi[s], lo[s] = poses[s].retract(d), poses[s].retract(-d)
            num[:, k] = (frame_pair_error(*hi)[0] - frame_pair_error(*lo)[0]) / (2 * eps)
        np.testing.assert_allclose(jac[s], num, atol=1e-7)
        assert np.abs(jac[s]).max() > 0.1
    # the CustomFactor hands GTSAM the same Jacobians for the keys that are variables
    keys = [gtsam.symbol("x", 0), gtsam.symbol("x", 1), None, gtsam.symbol("r", 1)]
    v = gtsam.Values()
    for k, p in zip(keys, poses):
        if k is not None:
            v.insert(k, p)
    f = frame_pair_factor([(k, None) if k is not None else (None, p) for k, p in zip(keys, poses)],
                          gtsam.noiseModel.Unit.Create(6))
    A, b = f.linearize(v).jacobian()
    np.testing.assert_allclose(A, np.hstack([jac[0], jac[1], jac[3]]), atol=1e-12)
    np.testing.assert_allclose(b, -e, atol=1e-12)


def _rig_problem(seed: int, n_frames: int):
    """A stereo rig (two catadioptric cameras 30 cm apart, the right one turned 5 deg about y) on
    the corridor loop; the bundle problem at the truth with perturbed poses and points, and the
    true cam_from_rig of camera 1."""
    cam = catadioptric_camera()
    R1 = Rotation.from_rotvec([0, np.radians(5), 0]).as_matrix()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (R1, np.array([-0.3, 0.0, 0.01]))}
    rs = corridor_rig(n_frames, {0: cam, 1: cam}, truth, seed=seed)
    prob, names, frames = perturbed_rig_problem(rs, seed + 100)
    return prob, names, rs.scene, frames, truth[1]


@pytest.mark.parametrize("optimizer,solver,sparse", [(bundle.Optimizer.LM, bundle.LinearSolver.SCHUR, False),
                                                     (bundle.Optimizer.LM, bundle.LinearSolver.SCHUR, True),
                                                     (bundle.Optimizer.LM, bundle.LinearSolver.GTSAM, False),
                                                     (bundle.Optimizer.GTSAM_LM, bundle.LinearSolver.SCHUR, False)])
def test_cam_from_rig_as_a_joint_variable_reaches_the_truth(optimizer, solver, sparse, monkeypatch):
    # seed 4: 8 frames; cam_from_rig of camera 1 starts 2 deg and 3 cm off the truth; sparse: the
    # Schur stepper's sparse reduced system (its limit set to 0 columns)
    if sparse:
        monkeypatch.setattr(schur, "SPARSE_REDUCED_LIMIT", 0)
    prob, names, sc, frames, (R1, t1) = _rig_problem(4, 8)
    R0 = so3.exp(np.radians(2.0) * np.array([0.6, 0.0, 0.8])) @ R1
    t0 = t1 + np.array([0.02, -0.02, 0.01])
    members = [[(a, (np.eye(3), np.zeros(3))), (b, (R0, t0), 1)] for a, b in frames.values()]
    cons = rig_constraints(members, prob.poses, 1e-5, 1e-5)
    assert cons.variables.size() == 1 and cons.variables.exists(rig_key(1))
    C = [-R.T @ t for R, t in (sc.poses[n] for n in names)]
    far = int(np.argmax([np.linalg.norm(c - C[0]) for c in C]))
    opts = bundle.BundleOptions(free_intrinsics=(), pixel_sigma=0.5, outlier_threshold_px=None, optimizer=optimizer,
                                linear_solver=solver, scale_image=far, scale_distance=float(np.linalg.norm(C[far] - C[0])),
                                compute_covariances=False, max_iterations=50)
    res = bundle.run(opts, prob, constraints=cons)
    assert res.success, res.message
    (R, t), = cons.cam_from_rig(res.constraint_values).values()
    rot_err = np.degrees(Rotation.from_matrix(R @ R1.T).magnitude())
    assert 1e-5 < rot_err < 0.02  # deg (not exactly the truth: pixel noise 0.5 px; 0.009 measured)
    assert 1e-7 < np.linalg.norm(t - t1) < 0.001  # metres (0.2 mm measured)
    # every frame keeps the refined rig: cam_1_from_world = cam_1_from_rig o cam_0_from_world
    for a, b in frames.values():
        Ra, ta = res.poses[a]
        Rb, tb = res.poses[b]
        assert np.degrees(Rotation.from_matrix(Rb.T @ R @ Ra).magnitude()) < 1e-3
        assert np.linalg.norm(R @ ta + t - tb) < 1e-4
    assert res.final_rms_px < 0.8
