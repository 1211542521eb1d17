#!/usr/bin/env python3
"""Table 6 of Ramalingam and Sturm 2017 ("A Unifying Model for Camera Calibration"): the rank
deficiency of each calibration algorithm's linear system when applied to each actual camera type
and calibration object, next to the paper's value.

Rows (algorithms): C-2D central, planar object (Sect. 3.3: the plane homographies, 9
coefficients); C-3D central, 3D object (Table 5's V, 12 coefficients); A-2D axial, planar object
(eq. 9, 9 coefficients); NC-2D non-central, planar object (Sect. 2.4's V, 14 coefficients); NC-3D
non-central, 3D object (Table 3's V, 30 coefficients). Columns (data): central / axial /
non-central camera with a planar ("2D") or 3D object, exact synthetic data (no noise), 80 random
rays of the camera type (calib.generic.dense.synthetic_correspondences: "central", "axial-random",
"non-central-random"), 3 object poses, seed 6. A cell is the null-space dimension r of the
column-scaled coefficient matrix (singular values <= 1e-9 of the largest) out of n coefficients:
"Unique" for r = 1 (a solution up to scale), "NS" for r = 0 (no exact solution), else r/n.
A planar-object algorithm applied to 3D-object data uses the points with Z set to 0 (the paper
does not say how it applies them).

    python3 scripts/reproduce_seed001_table6.py [--samples 80] [--seed 6]
"""
from __future__ import annotations

import argparse

import numpy as np

from calib.generic.axial import axial_rank
from calib.generic.central import calibrate_central_3d, homography_rows
from calib.generic.dense import synthetic_correspondences
from calib.generic.noncentral import noncentral_tensor_fits
from calib.generic.result import fit_tensor

COLUMNS = ("C-2D", "C-3D", "A-2D", "NC-2D", "NC-3D")
CAMERA = {"C": "central", "A": "axial-random", "NC": "non-central-random"}
PAPER = {
    "C-2D": ("Unique", "NS", "NS", "NS", "NS"),
    "C-3D": ("7/12", "Unique", "NS", "6/12", "NS"),
    "A-2D": ("2/10", "4/10", "Unique", "NS", "NS"),
    "NC-2D": ("5/14", "8/14", "2/14", "Unique", "NS"),
    "NC-3D": ("21/30", "19/30", "18/30", "17/30", "Unique"),
}
WHY = {
    ("C-3D", "A-2D"): "with a planar object 6 of the 12 coefficients multiply Z and vanish for any camera, so r >= 6 "
                      "(the paper's NC-2D cell 6/12 counts them; its A-2D cell does not)",
    ("NC-3D", "C-3D"): "the null space is spanned by the two-view central collinearity constraints times the third "
                       "view's homogeneous coordinate: (Q, Q') x Q''_4, (Q, Q'') x Q'_4 and 3 of (Q', Q'') x Q_4 = 5 "
                       "(tests/calib/generic/test_noncentral.py checks the spanning set)",
    ("A-2D", "C-2D"): "our eq. 9 system has 9 coefficients; the paper's 10-coefficient system is not spelled out; a "
                      "central camera leaves the 3-dimensional family of lines through the centre (r = 3)",
    ("A-2D", "C-3D"): "the paper's 10-coefficient system is not spelled out; ours has 9 coefficients, from X and Y "
                      "only, and 3D points with Z dropped do not satisfy it",
    ("NC-2D", "C-3D"): "the paper does not say how a planar-object algorithm is applied to 3D-object data; with Z "
                       "dropped the planar equations do not hold",
}


def _normalise(P):
    m = P.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=2))))
    return (P - m) / s


def cell(fit) -> str:
    r, n = fit.null_dim, fit.n_coefficients
    return "NS" if r == 0 else "Unique" if r == 1 else f"{r}/{n}"


def rank_of(algorithm: str, P: np.ndarray, planar_data: bool):
    Pf = P.copy()
    if not planar_data and algorithm in ("C-2D", "A-2D", "NC-2D"):
        Pf[:, :, 2] = 0.0        # a planar-object algorithm reads only X and Y
    if algorithm == "C-2D":
        q = _normalise(Pf)[:, :, :2]
        return fit_tensor(homography_rows(q[:, 0], q[:, 1]))
    if algorithm == "C-3D":
        return calibrate_central_3d(Pf[:, :2]).fits[0]
    if algorithm == "A-2D":
        return axial_rank(Pf, planar=True)
    if algorithm == "NC-2D":
        return noncentral_tensor_fits(Pf, "planar")[0]
    return noncentral_tensor_fits(Pf, "3d")[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=80)
    ap.add_argument("--seed", type=int, default=6)
    a = ap.parse_args()
    data = {}
    for col in COLUMNS:
        kind, obj = col.split("-")
        rng = np.random.default_rng(a.seed)
        P, _, _ = synthetic_correspondences(CAMERA[kind], a.samples, 3, rng, planar=obj == "2D")
        data[col] = (P, obj == "2D")
    print("Table 6 (Ramalingam and Sturm 2017): algorithm (rows) on actual camera type and object (columns);")
    print("each cell: ours (paper); r/n = null-space dimension r of the n-coefficient linear system")
    print(f"{'algorithm':10s}" + "".join(f"{c:>18s}" for c in COLUMNS))
    diffs = []
    for alg in PAPER:
        cells = []
        for j, col in enumerate(COLUMNS):
            ours = cell(rank_of(alg, *data[col]))
            paper = PAPER[alg][j]
            same = ours == paper
            cells.append(f"{ours} ({paper})" + ("" if same else " *"))
            if not same:
                diffs.append((alg, col, ours, paper))
        print(f"{alg:10s}" + "".join(f"{c:>18s}" for c in cells))
    print(f"\n* differs from the paper: {len(diffs)} of {len(PAPER) * len(COLUMNS)} cells")
    for alg, col, ours, paper in diffs:
        print(f"  {alg} on {col}: ours {ours}, paper {paper}: {WHY.get((alg, col), 'reason not known')}")


if __name__ == "__main__":
    main()
