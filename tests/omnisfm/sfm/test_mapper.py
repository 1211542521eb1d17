"""The incremental mapper's observation-level robustness: outlier observations leave a track's
inliers in place, track completion and merging, local bundle adjustment against drift."""
import numpy as np

from omnisfm.geometry.similarity import similarity_align
from omnisfm.sfm import incremental as RC
from omnisfm.sim.scenes import default_camera, random_scene
from omnisfm.sim.sequences import corridor_loop


def _long_tracks(scene, k, n_min):
    counts = np.bincount(scene.obs_point)
    return np.flatnonzero(counts >= n_min)[:k]


def test_tracks_with_outlier_observations_keep_their_inliers():
    # seed 4: 8 images, 400 points; 10 tracks get one outlier observation, 10 others three
    cam = default_camera()
    scene = random_scene(cam, n_points=400, n_images=8, seed=4)
    tracks = scene.tracks()
    rng = np.random.default_rng(4)
    long = _long_tracks(scene, 20, 7)
    assert len(long) == 20
    bad = {}
    px = tracks.pixels.copy()
    for j, t in enumerate(long):
        rows = np.flatnonzero(tracks.track == t)
        out = rng.choice(rows, 1 if j < 10 else 3, replace=False)
        # far from the true pixel: 80-200 px away, inside the image
        for r in out:
            d = rng.normal(size=2)
            px[r] = np.clip(px[r] + d / np.linalg.norm(d) * rng.uniform(80, 200), 5, cam.width - 6)
        bad[int(t)] = set(out.tolist())
    from omnisfm.sfm.tracks import Tracks

    tracks = Tracks(tracks.image, tracks.track, px, tracks.plane)
    res = RC.run(RC.ReconstructOptions(), cam, tracks)
    assert res.success, res.message
    rec = res.reconstruction
    key = {(str(i), float(u), float(v)): k for k, (i, (u, v)) in enumerate(zip(tracks.image, tracks.pixels))}
    for t, out in bad.items():
        rows = set(np.flatnonzero(tracks.track == t).tolist())
        sel = rec.obs_track == t
        got = {key[(str(i), float(u), float(v))] for i, (u, v) in zip(rec.obs_image[sel], rec.obs_pixels[sel])}
        assert t in set(rec.track_ids.tolist()), f"track {t} lost"
        assert not (got & out), f"track {t}: an outlier observation was kept"
        assert got == rows - out, f"track {t}: inliers lost ({len(rows - out - got)})"


def _mapper_on_truth(scene, tracks=None, thr_deg=0.5):
    """A mapper state with every image registered at its true pose (no points yet)."""
    from calib.camera.rays import lift_pixels, ray_covariances

    tracks = scene.tracks() if tracks is None else tracks
    rays, ok = lift_pixels(scene.camera, tracks.pixels)
    assert ok.all()
    covs = ray_covariances(scene.camera, rays, 1.0)
    names = tracks.image_names()
    m = RC._Map({0: scene.camera}, np.zeros(len(names), int), names, tracks, rays, covs, None)
    for i, n in enumerate(names):
        m.set_pose(i, *scene.poses[n])
    opts = RC.ReconstructOptions()
    tri = RC.TriangulationOptions(min_angle_deg=1.0, max_error_deg=thr_deg)
    mp = RC._Mapper(m, opts, np.radians(thr_deg), tri, np.random.default_rng(0), [scene.camera])
    return m, mp


def test_track_completion_adds_agreeing_observations_only():
    # seed 6: a point made from two observations of a track; completion adds the track's other
    # registered observations that agree with it, not the one moved 50 px away
    cam = default_camera()
    scene = random_scene(cam, n_points=60, n_images=6, seed=6, noise_px=0.3)
    t = int(_long_tracks(scene, 1, 5)[0])
    m, mp = _mapper_on_truth(scene)
    k = int(np.flatnonzero(m.track_ids == t)[0])
    obs = m.trk_order[m.trk_ptr[k]:m.trk_ptr[k + 1]]
    bad = obs[-1]
    r = m.rays[bad] + np.array([0.0, 0.0, 0.0])
    r = r + 0.17 * np.cross(r, [0.0, 0.0, 1.0] if abs(r[2]) < 0.9 else [1.0, 0.0, 0.0])  # about 10 degrees off
    m.rays[bad] = r / np.linalg.norm(r)
    X = scene.points_in_world[t]
    m.add_points(X[None], np.array([k]), obs[:2], np.zeros(2, int))
    p = int(m.obs_pt[obs[0]])
    added = mp.complete(np.array([p]))
    assert added == len(obs) - 3
    assert np.all(m.obs_pt[obs[:-1]] == p) and m.obs_pt[bad] == -1
    assert m.pt_nobs[p] == len(obs) - 1


def test_track_merging_joins_fragments_of_one_point_only():
    # seed 8: one track split into two ids over disjoint images (a matching gap) merges back into
    # one point; a point at the same place seen in a common image does not merge
    from omnisfm.sfm.tracks import Tracks

    cam = default_camera()
    scene = random_scene(cam, n_points=60, n_images=6, seed=8, noise_px=0.3)
    t, u = (int(v) for v in _long_tracks(scene, 2, 6))
    tr = scene.tracks()
    rows_t = np.flatnonzero(tr.track == t)
    frag = 1000
    ids = tr.track.copy()
    ids[rows_t[3:]] = frag
    m, mp = _mapper_on_truth(scene, Tracks(tr.image, ids, tr.pixels, tr.plane))
    kt, kf, ku = (int(np.flatnonzero(m.track_ids == v)[0]) for v in (t, frag, u))
    seg = lambda k: m.trk_order[m.trk_ptr[k]:m.trk_ptr[k + 1]]  # noqa: E731
    obs_t, obs_f, obs_u = seg(kt), seg(kf), seg(ku)
    Xt = scene.points_in_world[t]
    pa = m.add_points(Xt[None] + 1e-3, np.array([kt]), obs_t, np.zeros(len(obs_t), int))[0]
    pb = m.add_points(Xt[None] - 1e-3, np.array([kf]), obs_f, np.zeros(len(obs_f), int))[0]
    assert mp.merge(np.array([pa, pb])) == 1 and not m.alive[pb]
    assert np.all(m.obs_pt[np.r_[obs_t, obs_f]] == pa) and m.pt_nobs[pa] == len(rows_t)
    assert np.linalg.norm(m.X[pa] - Xt) < 0.01 * np.linalg.norm(Xt)
    # track u's observations, placed at t's point: it shares images with t, so it stays apart
    shared = np.isin(m.obs_img[obs_u], m.obs_img[obs_t])
    assert shared.any()
    pc = m.add_points(Xt[None], np.array([ku]), obs_u, np.zeros(len(obs_u), int))[0]
    assert mp.merge(np.array([pa, pc])) == 0 and m.alive[pc] and m.alive[pa]


def _trajectory_rms(scene, rec):
    names = list(rec.images)
    Ce = np.array([rec.images[n].center_in_world for n in names])
    Ct = np.array([-scene.poses[n][0].T @ scene.poses[n][1] for n in names])
    s, R, t = similarity_align(Ce, Ct)
    return float(np.sqrt(np.mean(np.sum((s * Ce @ R.T + t - Ct) ** 2, axis=1))))


def test_local_adjustment_reduces_drift():
    # seed 3: 24 images around a corridor loop, 1 px noise, no global adjustment at all: the
    # local adjustments alone keep the trajectory several times closer to the truth
    scene = corridor_loop(24, seed=3, noise_px=1.0)
    base = dict(global_ba_ratio=1e9, final_global_ba=False)
    with_local = RC.run(RC.ReconstructOptions(**base), scene.camera, scene.tracks())
    without = RC.run(RC.ReconstructOptions(local_ba_images=0, **base), scene.camera, scene.tracks())
    assert with_local.success and without.success
    assert len(with_local.reconstruction.images) == len(without.reconstruction.images) == 24
    a, b = _trajectory_rms(scene, with_local.reconstruction), _trajectory_rms(scene, without.reconstruction)
    assert a < 0.5 * b, (a, b)
    assert a < 0.005  # metres, on a 12 m loop
