#!/usr/bin/env python3
"""Reproduce Puig et al.'s (2011) simulated experiments: Table 1, Table 2 and the three sweeps of Fig. 3.

Every node runs `--trials` independent trials (default 100, sigma = 1 px as Puig et al. 2011) of Puig et al.'s
three-plane target (calib.sim.three_planes) and reports, besides Puig et al.'s columns:
  - cv2.omnidir.calibrate on the same points (each face one planar view, distortion fixed);
  - the Cramer-Rao bound of xi and f (f = (fx + fy) / 2, both free) from the Jacobian at the truth,
    and the ratio of the empirical RMS error to it (1.0 = efficient; with 100 trials the ratio
    itself is uncertain by about 1/sqrt(200) = 7 %);
  - how many trials converged (refinement converged and RMS below 2 sigma * sqrt(2)).
Errors are 100 |est - true| / true in percent, except at xi = 0 where the xi error is absolute
(x 100). A distortion / tilt table reports ray-angle errors instead (parameters trade off there).
Markdown goes to stdout, plots (PNG) to --out.

    python scripts/reproduce_puig_tables.py [--trials 100] [--out out/seed_tables] [--quick]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib import calibrate as C
from calib.camera import so3
from calib.optim.blas import single_threaded_blas
from calib.camera.sphere import SphereCamera, ray_angles_deg
from calib.dlt.lifted_dlt import decompose_pcata, estimate_pcata
from calib.omnidir_baseline import calibrate_omnidir
from calib.sim.three_planes import camera_pose, puig_target, simulate

RANGES_XI_F = {1: ((0.96, 360.0), (0.84, 300.0)), 2: ((0.84, 300.0), (0.72, 250.0)), 3: ((0.72, 250.0), (0.60, 210.0))}
RANGES_DIST = {1: (0.40, 0.50), 2: (0.50, 0.60), 3: (0.60, 0.70)}


@dataclass
class Trial:
    xi: float
    f: float
    xi_dlt: float
    f_dlt: float
    xi_est: float
    f_est: float
    converged: bool
    rms: float
    crb_xi: float
    crb_f: float
    cv_ok: bool
    cv_xi: float
    cv_f: float
    result: C.CalibrationResult


def crb(sim, free) -> tuple[float, float]:
    """1-sigma Cramer-Rao bounds of xi and f = (fx + fy) / 2 at the truth."""
    views = C._views(sim.correspondences)
    prob = C._Problem(views, sim.camera, free)
    _, J = prob.residuals_and_jacobian(prob.pack(sim.camera, [sim.poses[v.image] for v in views]))
    cov = np.linalg.inv(J.T @ J) * sim.noise_px**2
    names = [n for n, f in zip(("xi", "fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "tilt_x", "tilt_y"), free)
             if f]
    i, a, b = names.index("xi"), names.index("fx"), names.index("fy")
    return float(np.sqrt(cov[i, i])), float(0.5 * np.sqrt(cov[a, a] + cov[b, b] + 2 * cov[a, b]))


def run_trial(xi, f, distance, rotation, noise, rng, n_images=1, with_cv=True) -> Trial:
    cam = SphereCamera(width=1000, height=1000, xi=xi, fx=f, fy=f, cx=500.0, cy=500.0)
    poses = {f"img{i}": camera_pose(distance, rotation + 10 * i, azimuth_deg=rng.uniform(0, 360),
                                    roll_deg=rng.uniform(-180, 180)) for i in range(n_images)}
    pts, labels = puig_target()
    sim = simulate(cam, poses, noise, rng, pts, labels)
    opts = C.CalibrationOptions(width=1000, height=1000)
    v = C._views(sim.correspondences)[0]
    dlt = decompose_pcata(estimate_pcata(v.points, v.pixels).P_cata, 1000, 1000).camera
    res = C.run(opts, sim.correspondences)
    conv = (not any("did not converge" in w for w in res.warnings)) and res.rms_px < 2 * np.sqrt(2) * max(noise, 1e-9)
    cb = crb(sim, opts.free_mask()) if noise > 0 else (np.nan, np.nan)
    cv = calibrate_omnidir(sim.correspondences, 1000, 1000) if with_cv else None
    cv_ok = bool(cv and cv.success)
    return Trial(xi, f, dlt.xi, 0.5 * (dlt.fx + dlt.fy), res.camera.xi, 0.5 * (res.camera.fx + res.camera.fy), conv,
                 res.rms_px, *cb, cv_ok, cv.camera.xi if cv_ok else np.nan,
                 0.5 * (cv.camera.fx + cv.camera.fy) if cv_ok else np.nan, res)


def err_pct(est, true):
    est, true = np.asarray(est, float), np.asarray(true, float)
    return 100 * np.abs(est - true) / np.where(true == 0, 1.0, true)


@dataclass
class Node:
    label: str
    trials: list[Trial]

    def stats(self) -> dict:
        t = self.trials
        xi, f = np.array([x.xi for x in t]), np.array([x.f for x in t])
        e_xi, e_f = err_pct([x.xi_est for x in t], xi), err_pct([x.f_est for x in t], f)
        rel = np.where(xi == 0, 1.0, xi)
        crb_xi = 100 * np.sqrt(np.mean((np.array([x.crb_xi for x in t]) / rel) ** 2))
        crb_f = 100 * np.sqrt(np.mean((np.array([x.crb_f for x in t]) / f) ** 2))
        cv_ok = np.array([x.cv_ok for x in t])
        cv_xi = err_pct([x.cv_xi for x in t], xi)[cv_ok]
        cv_f = err_pct([x.cv_f for x in t], f)[cv_ok]
        return dict(
            n=len(t), conv=int(sum(x.converged for x in t)), xi_dlt=np.mean([x.xi_dlt for x in t]),
            f_dlt=np.mean([x.f_dlt for x in t]), xi_est=np.mean([x.xi_est for x in t]),
            f_est=np.mean([x.f_est for x in t]), err_xi=e_xi.mean(), err_f=e_f.mean(),
            rms_xi=np.sqrt(np.mean(e_xi**2)), rms_f=np.sqrt(np.mean(e_f**2)), crb_xi=crb_xi, crb_f=crb_f,
            cv_n=int(cv_ok.sum()), cv_err_xi=cv_xi.mean() if len(cv_xi) else np.nan,
            cv_err_f=cv_f.mean() if len(cv_f) else np.nan, rms=np.mean([x.rms for x in t]))


def sweep_node(label, trials, rng, xi_f=None, xi_f_range=None, dist=None, dist_range=None, rot=0.0, rot_range=None,
               noise=1.0):
    out = []
    for _ in range(trials):
        if xi_f_range is not None:
            (x0, f0), (x1, f1) = xi_f_range
            a = rng.uniform()
            xi, f = x0 + a * (x1 - x0), f0 + a * (f1 - f0)
        else:
            xi, f = xi_f
        d = rng.uniform(*dist_range) if dist_range is not None else dist
        r = rng.uniform(*rot_range) if rot_range is not None else rot
        out.append(run_trial(xi, f, d, r, noise, rng))
    return Node(label, out)


def fmt(v, p=2):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else f"{v:.{p}f}"


def print_sweep(title, nodes):
    print(f"\n### {title}\n")
    print("| node | converged | err xi % | err f % | RMS err xi % | CRB xi % | ratio | RMS err f % | CRB f % | ratio "
          "| cv2 err xi % | cv2 err f % | cv2 ok |")
    print("|---" * 13 + "|")
    for nd in nodes:
        s = nd.stats()
        print(f"| {nd.label} | {s['conv']}/{s['n']} | {fmt(s['err_xi'], 3)} | {fmt(s['err_f'], 3)} | "
              f"{fmt(s['rms_xi'], 3)} | {fmt(s['crb_xi'], 3)} | {fmt(s['rms_xi'] / s['crb_xi'])} | {fmt(s['rms_f'], 3)} | "
              f"{fmt(s['crb_f'], 3)} | {fmt(s['rms_f'] / s['crb_f'])} | {fmt(s['cv_err_xi'], 3)} | "
              f"{fmt(s['cv_err_f'], 3)} | {s['cv_n']}/{s['n']} |")


def plot_sweep(path, title, groups):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for (glabel, nodes), marker in zip(groups.items(), "os^v"):
        st = [n.stats() for n in nodes]
        x = np.arange(len(nodes))
        for ax, key in zip(axes, ("xi", "f")):
            ax.plot(x, [s[f"err_{key}"] for s in st], marker + "-", label=f"omnisfm {glabel}")
            ax.plot(x, [s[f"crb_{key}"] * np.sqrt(2 / np.pi) for s in st], marker + ":", label=f"CRB (mean |err|) {glabel}")
            ax.plot(x, [s[f"cv_err_{key}"] for s in st], marker + "--", alpha=0.6, label=f"cv2.omnidir {glabel}")
            ax.set_xticks(x, [n.label.split(" / ")[-1] for n in nodes], rotation=20, fontsize=7)
    for ax, key in zip(axes, ("xi", "f")):
        ax.set_title(f"{title}: mean error of {key} (%)", fontsize=9)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ray_error_table(rng, trials):
    print("\n### Distortion and tilt (ray-angle error over the image disc the target covers, degrees)\n")
    print("| case | trials | RMS px | median of medians | max of max |")
    print("|---|---|---|---|---|")
    cases = {"radtan, true k1 k2 p1 p2": (dict(k1=-0.05, k2=0.01, p1=1e-3, p2=-5e-4), C.Distortion.RADTAN, False),
             "radial + tilt, true k1 and tilt": (dict(k1=-0.05, tilt_x=0.01, tilt_y=-0.02), C.Distortion.RADIAL, True),
             "radtan fitted to a tilted camera": (dict(tilt_x=0.01, tilt_y=-0.02), C.Distortion.RADTAN, False)}
    for label, (extra, dist, tilt) in cases.items():
        meds, maxs, rms = [], [], []
        for _ in range(trials):
            cam = SphereCamera(width=1000, height=1000, xi=0.96, fx=360, fy=360, cx=500, cy=500, **extra)
            poses = {f"img{i}": camera_pose(0.45, 10 * i, azimuth_deg=rng.uniform(0, 360), roll_deg=rng.uniform(-90, 90))
                     for i in range(3)}
            sim = simulate(cam, poses, 1.0, rng)
            res = C.run(C.CalibrationOptions(width=1000, height=1000, distortion=dist, tilt=tilt), sim.correspondences)
            u, v = np.meshgrid(np.linspace(0, 999, 60), np.linspace(0, 999, 60))
            grid = np.c_[u.ravel(), v.ravel()]
            reach = np.linalg.norm(sim.correspondences.pixels - 500, axis=1).max()
            grid = grid[np.linalg.norm(grid - 500, axis=1) <= reach]
            ang = ray_angles_deg(cam, res.camera, grid)
            meds.append(np.median(ang))
            maxs.append(ang.max())
            rms.append(res.rms_px)
        print(f"| {label} | {trials} | {np.mean(rms):.3f} | {np.median(meds):.4f} | {np.max(maxs):.4f} |")


def table2(rng, trials):
    print(f"\n### Table 2 (and Sect. 5.1.2-5.1.3): 45 cm, no rotation, 10 parameters; means over {trials} trials\n")
    keys = ("f", "cx", "cy", "xi", "Rx(alpha)", "Ry(beta)", "Rz(gamma)", "Cx", "Cy", "Cz", "RMSE px")
    for name, xi, f in (("hyper-catadioptric xi 0.96", 0.96, 360.0), ("para-catadioptric xi 1", 1.0, 360.0),
                        ("perspective xi 0", 0.0, 300.0)):
        cam = SphereCamera(width=1000, height=1000, xi=xi, fx=f, fy=f, cx=500, cy=500)
        R, t = camera_pose(0.45, 0.0, roll_deg=10.0)
        cols = [[f, 500, 500, xi, *euler_zyx(R), *(-R.T @ t), np.nan]]
        for sigma in (0.5, 1.0):
            init, est = [], []
            for _ in range(trials):
                sim = simulate(cam, {"img0": (R, t)}, sigma, rng)
                d0 = C.initialise_view(C._views(sim.correspondences)[0], 1000, 1000)[0]
                res = C.run(C.CalibrationOptions(width=1000, height=1000), sim.correspondences)
                im = res.images["img0"]
                for store, c, RR, tt, rms in ((init, d0.camera, d0.R_cam_from_world, d0.t_cam_from_world, np.nan),
                                              (est, res.camera, im.R_cam_from_world, im.t_cam_from_world, res.rms_px)):
                    store.append([0.5 * (c.fx + c.fy), c.cx, c.cy, c.xi, *euler_zyx(RR), *(-RR.T @ tt), rms])
            cols += [np.mean(init, axis=0), np.mean(est, axis=0)]
        print(f"\n{name}\n")
        print("| | real | s=0.5 initial | s=0.5 estimated | s=1 initial | s=1 estimated |")
        print("|---|---|---|---|---|---|")
        for i, k in enumerate(keys):
            print(f"| {k} | " + " | ".join(fmt(c[i], 3) for c in cols) + " |")
    print("\n(R_cam_from_world = Rz(gamma) Ry(beta) Rx(alpha) in radians; C = camera centre in the target frame, m.)")


def euler_zyx(R):
    """(alpha, beta, gamma) with R = Rz(gamma) Ry(beta) Rx(alpha)."""
    beta = -np.arcsin(np.clip(R[2, 0], -1, 1))
    return np.arctan2(R[2, 1], R[2, 2]), beta, np.arctan2(R[1, 0], R[0, 0])


@single_threaded_blas
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--out", default="out/seed_tables")
    ap.add_argument("--seed", type=int, default=2011)
    ap.add_argument("--quick", action="store_true", help="10 trials per node (a smoke run)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    trials = 10 if args.quick else args.trials
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    print(f"# Puig et al. 2011 simulated experiments ({trials} trials per node, sigma 1 px, seed {args.seed})")

    t1 = [sweep_node(f"{int(d * 100)} cm / xi {x} f {f:.0f}", trials, rng, xi_f=(x, f), dist=d)
          for d in (0.45, 0.60) for x, f in ((0.96, 360.0), (0.80, 270.0))]
    print("\n### Table 1: DLT and non-linear estimates (means over trials)\n")
    print("| node | xi_DLT | f_DLT | xi_nonlin | f_nonlin | err xi % | err f % | converged | RMS px | paper err xi % | "
          "paper err f % |")
    print("|---" * 11 + "|")
    seed_errs = {0: (0.0, 0.0), 1: (0.0, 0.1), 2: (2.1, 1.4), 3: (2.5, 1.5)}
    for i, nd in enumerate(t1):
        s = nd.stats()
        print(f"| {nd.label} | {s['xi_dlt']:.3f} | {s['f_dlt']:.1f} | {s['xi_est']:.4f} | {s['f_est']:.2f} | "
              f"{s['err_xi']:.3f} | {s['err_f']:.3f} | {s['conv']}/{s['n']} | {s['rms']:.3f} | {seed_errs[i][0]} | "
              f"{seed_errs[i][1]} |")
    print_sweep("Table 1 nodes against the Cramer-Rao bound and cv2.omnidir", t1)
    table2(rng, max(trials // 5, 5))

    fig_a = {f"xi,f range {k}": [sweep_node(f"range {k} / {int(lo * 100)}-{int(hi * 100)} cm", trials, rng,
                                            xi_f_range=RANGES_XI_F[k], dist_range=(lo, hi))
                                 for lo, hi in RANGES_DIST.values()] for k in (1, 2)}
    fig_b = {f"dist range {j}": [sweep_node(f"dist {j} / xi,f range {k}", trials, rng, xi_f_range=RANGES_XI_F[k],
                                            dist_range=RANGES_DIST[j]) for k in (1, 2, 3)] for j in (1, 2)}
    fig_c = {f"dist range {j}": [sweep_node(f"dist {j} / rot {lo}-{lo + 10} deg", trials, rng, xi_f_range=RANGES_XI_F[1],
                                            dist_range=RANGES_DIST[j], rot_range=(lo, lo + 10)) for lo in (0, 10, 20, 30)]
             for j in (1, 2)}
    types = {"45 cm": [sweep_node(f"{lab} / xi {x} f {f:.0f}", trials, rng, xi_f=(x, f), dist=0.45)
                       for lab, x, f in (("perspective", 0.0, 300.0), ("hyper", 0.5, 330.0), ("hyper", 0.8, 300.0),
                                         ("para", 1.0, 360.0))]}
    everything = list(t1)
    for title, groups, fname in (("Fig. 3a: distance to grid", fig_a, "fig3a_distance.png"),
                                 ("Fig. 3b: intrinsics (xi, f)", fig_b, "fig3b_intrinsics.png"),
                                 ("Fig. 3c: rotation away from the diagonal", fig_c, "fig3c_rotation.png"),
                                 ("Camera types (perspective to para-catadioptric)", types, "camera_types.png")):
        nodes = [n for g in groups.values() for n in g]
        everything += nodes
        print_sweep(title, nodes)
        plot_sweep(out / fname, title, groups)
    ray_error_table(rng, max(trials // 5, 5))

    # Summary against the issue's targets
    st = [n.stats() for n in everything]
    ratios = np.array([[s["rms_xi"] / s["crb_xi"], s["rms_f"] / s["crb_f"]] for s in st])
    conv = sum(s["conv"] for s in st), sum(s["n"] for s in st)
    worse = [n.label for n, s in zip(everything, st)
             if s["cv_n"] and (s["err_xi"] > s["cv_err_xi"] or s["err_f"] > s["cv_err_f"])]
    print("\n### Summary\n")
    print(f"- RMS error / CRB over {len(st)} nodes: xi {ratios[:, 0].min():.3f} to {ratios[:, 0].max():.3f}, "
          f"f {ratios[:, 1].min():.3f} to {ratios[:, 1].max():.3f}; nodes outside [0.9, 1.1]: "
          f"{int(np.sum((ratios < 0.9) | (ratios > 1.1)))} of {ratios.size} (each ratio is uncertain by about "
          f"{100 / np.sqrt(2 * trials):.0f} % from the finite number of trials)")
    print(f"- converged trials: {conv[0]} / {conv[1]}")
    print(f"- nodes where cv2.omnidir has a lower mean error of xi or f: {len(worse)} {worse}")
    for n in everything:
        if n.label in worse:  # is the difference real? paired over the trials cv2 calibrated
            t = [x for x in n.trials if x.cv_ok]
            for key, est, cv, true in (("xi", "xi_est", "cv_xi", "xi"), ("f", "f_est", "cv_f", "f")):
                d = (err_pct([getattr(x, est) for x in t], [getattr(x, true) for x in t])
                     - err_pct([getattr(x, cv) for x in t], [getattr(x, true) for x in t]))
                print(f"  - {n.label}, {key}: mean |err| ours - cv2 = {d.mean():+.4f} % +- {d.std(ddof=1) / np.sqrt(len(d)):.4f} "
                      f"(standard error, {len(d)} paired trials)")
    print(f"- cv2.omnidir calibrated {sum(s['cv_n'] for s in st)} of {conv[1]} trials")
    print(f"- plots in {out}/; total time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
