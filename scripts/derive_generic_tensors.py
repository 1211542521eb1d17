#!/usr/bin/env python3
"""Derive the non-central calibration tensors of Ramalingam and Sturm 2017 (Sects. 2.1.2, 2.2,
2.3, 2.4) symbolically, from the collinearity of a sample's object points, and print their
coefficients: which are always zero, which coincide (up to sign), and their expressions in the
motion parameters.

Run by hand (needs sympy):  python3 scripts/derive_generic_tensors.py

Notation (the paper's): the points Q, Q', Q'' of one sample in the object frames of views 1, 2, 3
(homogeneous, 3-vectors in 2D, 4-vectors in 3D); the motions map views 2 and 3 into view 1's
frame (the reference frame): x_ref = R' x' + t', x_ref = R'' x'' + t''. Coefficient (i, j, k)
(1-based) multiplies Q_i Q'_j Q''_k.

2D (Sect. 2.1.2, Table 1): det [Q, M'Q', M''Q''] = 0 (3x3), R' = [[c', -s'], [s', c']].
2D linear object (Sect. 2.2, Table 2): the same with Q_2 = Q'_2 = Q''_2 = 0.
3D (Sect. 2.3, Table 3): the 4x3 matrix [Q, M'Q', M''Q''] has rank <= 2; its four 3x3 minors
(drop row r = 1..4) vanish. The paper's V is the minor without row 1, W the one without row 2.
3D planar (Sect. 2.4): the same with Q_3 = Q'_3 = Q''_3 = 0.

The library (calib/generic/noncentral.py) hard-codes the coefficient lists printed here;
tests/calib/generic/test_noncentral.py re-derives them with sympy (skipped without sympy).
"""
from __future__ import annotations

import itertools

import sympy as sp


def motion_2d(tag):
    c, s, t1, t2 = sp.symbols(f"c{tag} s{tag} t{tag}_1 t{tag}_2", real=True)
    M = sp.Matrix([[c, -s, t1], [s, c, t2], [0, 0, 1]])
    return M, {c: sp.Symbol(f"R{tag}_11"), s: sp.Symbol(f"R{tag}_21")}


def motion_3d(tag):
    R = sp.Matrix(3, 3, lambda i, j: sp.Symbol(f"R{tag}_{i + 1}{j + 1}", real=True))
    t = sp.Matrix(3, 1, lambda i, j: sp.Symbol(f"t{tag}_{i + 1}", real=True))
    M = sp.zeros(4, 4)
    M[:3, :3] = R
    M[:3, 3] = t
    M[3, 3] = 1
    return M


def tensor_of_minor(M1, M2, d, rows):
    """Coefficients T[(i, j, k)] (0-based) of the minor of [e_i, M1 e_j, M2 e_k] on `rows`
    (trilinear in the three columns, so the basis vectors give every coefficient)."""
    E = sp.eye(d)
    T = {}
    for i, j, k in itertools.product(range(d), repeat=3):
        A = sp.Matrix.hstack(E[:, i], M1[:, j], M2[:, k])
        T[(i, j, k)] = sp.expand(A.extract(list(rows), [0, 1, 2]).det())
    return T


def groups(T, allowed):
    """Non-zero coefficients over index triples with every index in `allowed`, grouped when equal
    up to sign: list of (expr, [(triple, sign), ...])."""
    out = []
    for key in sorted(T):
        if not all(x in allowed for x in key):
            continue
        e = T[key]
        if e == 0:
            continue
        for g in out:
            if sp.expand(e - g[0]) == 0:
                g[1].append((key, 1))
                break
            if sp.expand(e + g[0]) == 0:
                g[1].append((key, -1))
                break
        else:
            out.append([e, [(key, 1)]])
    return out


def show(title, T, allowed, subs=None):
    keys = [k for k in sorted(T) if all(x in allowed for x in k)]
    zero = [k for k in keys if T[k] == 0]
    gs = groups(T, allowed)
    print(f"\n== {title}: {len(keys)} coefficients, {len(zero)} always zero, "
          f"{len(keys) - len(zero)} non-zero, {len(gs)} distinct (up to sign)")
    print("   zero (1-based i j k):", " ".join("".join(str(x + 1) for x in k) for k in zero))
    for n, (e, members) in enumerate(gs, 1):
        mem = " ".join(("+" if s > 0 else "-") + "Q%dQ'%dQ''%d" % tuple(x + 1 for x in k)
                       for k, s in members)
        ee = e.subs(subs) if subs else e
        print(f"   {n:2d}  {mem:40s}  {ee}")
    return gs


def main():
    M1, s1 = motion_2d("'")
    M2, s2 = motion_2d("''")
    subs = {**s1, **s2}
    T = tensor_of_minor(M1, M2, 3, (0, 1, 2))
    show("2D non-central, three views (Sect. 2.1.2, Table 1): det [Q, M'Q', M''Q'']", T,
         (0, 1, 2), subs)
    show("2D non-central, linear object Q_2 = 0 (Sect. 2.2, Table 2)", T, (0, 2), subs)

    N1, N2 = motion_3d("'"), motion_3d("''")
    names = {0: "minor without row 1 (the paper's V)", 1: "minor without row 2 (the paper's W)",
             2: "minor without row 3", 3: "minor without row 4"}
    for r in range(4):
        rows = tuple(x for x in range(4) if x != r)
        T = tensor_of_minor(N1, N2, 4, rows)
        show(f"3D non-central, 3D object (Sect. 2.3, Table 3), {names[r]}", T, (0, 1, 2, 3))
        show(f"3D non-central, planar object Q_3 = 0 (Sect. 2.4), {names[r]}", T, (0, 1, 3))


if __name__ == "__main__":
    main()
