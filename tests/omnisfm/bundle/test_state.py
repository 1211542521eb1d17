"""The Schur stepper's state as arrays (omnisfm.bundle.factor.RoundState): schur.Columns.retract
against gtsam.Values.retract of the same step, and the Values made of a state."""
from dataclasses import replace

import gtsam
import numpy as np
import pytest

from omnisfm.bundle import adjust as bundle
from omnisfm.bundle import optimise
from omnisfm.bundle.factor import pose_key
from omnisfm.bundle.problem import BundleProblem, ScaleGauge
from omnisfm.bundle.rig import rig_constraints
from omnisfm.sim.scenes import observed_scene
from omnisfm.sim.sequences import catadioptric_camera, corridor_rig, perturbed_rig_problem


def _first_linearisation(monkeypatch, prob, opts, **kw):
    """(stepper, state) of the first linearisation of a run."""
    seen = []
    orig = optimise.SchurStepper.linearise

    def linearise(self, state, which=None):
        seen.append((self, state))
        return orig(self, state, which)

    monkeypatch.setattr(optimise.SchurStepper, "linearise", linearise)
    bundle.run(replace(opts, max_iterations=1, compute_covariances=False), prob, **kw)
    return seen[0]


def _scene(seed):
    cam, poses, X, oi, op, uv, _ = observed_scene(seed, n_images=6, n_points=150)
    rng = np.random.default_rng(seed)
    poses0 = [poses[0]] + [(R, t + rng.normal(0, 0.01, 3)) for R, t in poses[1:]]
    return BundleProblem(cameras=[cam], poses=poses0, image_camera=np.zeros(6, int),
                         points_in_world=X + rng.normal(0, 0.02, X.shape), obs_image=oi, obs_point=op,
                         obs_pixels=uv + rng.normal(0, 0.5, uv.shape))


def _rig():
    # seed 4: a stereo rig whose cam_from_rig is a variable (an extra Pose3 of the round)
    cam = catadioptric_camera()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.01]))}
    rs = corridor_rig(8, {0: cam, 1: cam.replace(fx=cam.fx * 1.02)}, truth, seed=4)
    prob, names, frames = perturbed_rig_problem(rs, 104)
    members = [[(a, (np.eye(3), np.zeros(3))), (b, truth[1], 1)] for a, b in frames.values()]
    return prob, dict(constraints=rig_constraints(members, prob.poses, 1e-5, 1e-5))


CASES = {
    # seed 11: free intrinsics and the point-distance gauge (its two points are reduced-system columns)
    "gauge points": lambda: (_scene(11), bundle.BundleOptions(free_intrinsics=("xi", "fx", "fy"),
                                                               scale_gauge=ScaleGauge.POINT_DISTANCE,
                                                               scale_points=(3, 40)), {}),
    "rig variable": lambda: (_rig()[0], bundle.BundleOptions(free_intrinsics=("fx", "fy", "cx", "cy")), _rig()[1]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_retract_is_gtsam_values_retract(monkeypatch, case):
    prob, opts, kw = CASES[case]()
    stepper, state = _first_linearisation(monkeypatch, prob, opts, **kw)
    cols, cache = stepper.cols, stepper.rnd.setup.cache
    assert len(cols.extra_points) == 2 if case == "gauge points" else len(cols.extra_keys) == 1
    dc, dx = stepper.ne.solve(1e-2)
    dc, dx = 50 * dc, 50 * dx  # a long step: the retraction's curvature shows
    vv = gtsam.VectorValues()
    for key, o, d in zip(cols.keys, cols.offsets.tolist(), cols.dims):
        vv.insert(key, dc[o:o + d])
    for key, row in zip(cols.elim_keys, dx):
        vv.insert(key, row)
    ref = cache.read_state(cache.values_of(state).retract(vv), cols.extra_keys)
    new = cols.retract(state, dc, dx)
    for a, b in zip(new.arrays, ref.arrays):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))
    moved = [not np.array_equal(a, b) for a, b in zip(new.arrays, state.arrays)]
    assert moved == [True, True, True, True]
    if cols.extra_keys:
        k = cols.extra_keys[0]
        np.testing.assert_allclose(new.extra.atPose3(k).matrix(), ref.extra.atPose3(k).matrix(), rtol=0, atol=1e-14)
        assert not new.extra.atPose3(k).equals(state.extra.atPose3(k), 1e-9)


def test_values_of_a_state_read_back(monkeypatch):
    prob, opts, kw = CASES["gauge points"]()
    stepper, state = _first_linearisation(monkeypatch, prob, opts, **kw)
    cache = stepper.rnd.setup.cache
    back = cache.read_state(cache.values_of(state))
    for a, b in zip(back.arrays, state.arrays):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15 * max(1.0, np.abs(b).max()))
    # a subset of the variables; image 0 is held, so it is not one of them
    some = cache.values_of(state, cache.variables_of([pose_key(2)]))
    assert some.size() == 1 and some.atPose3(pose_key(2)).equals(cache.values_of(state).atPose3(pose_key(2)), 0.0)
    with pytest.raises(KeyError, match="not a variable"):
        cache.variables_of([pose_key(0)])


def test_retract_kernel_checks_its_images():
    from omnisfm.bundle import kernels

    R, t = np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 3))
    with pytest.raises(ValueError, match="outside the 3 poses"):
        kernels.retract_poses(R, t, np.zeros(6), np.array([3], np.int64))
    with pytest.raises(ValueError, match="expected"):
        kernels.retract_poses(R, t, np.zeros(5), np.array([1], np.int64))
    kernels.retract_poses(R, t, np.r_[0.0, 0.0, np.pi / 2, 1.0, 0.0, 0.0], np.array([1], np.int64))
    # image 1's world_from_cam turned by 90 deg about z and moved along its x: cam_from_world
    # R' = Rz(90)^T, t' = -R' (J_l v), J_l v = (2 / pi) (1, 1, 0) for this rotation
    np.testing.assert_allclose(R[1], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(t[1], -R[1] @ (np.array([1.0, 1.0, 0.0]) * 2 / np.pi), atol=1e-15)
    assert np.array_equal(R[0], np.eye(3)) and not t[[0, 2]].any()
