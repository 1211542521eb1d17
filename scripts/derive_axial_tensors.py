"""Symbolic derivation and checks of the axial-camera tensors of Ramalingam and Sturm 2017
(Sects. 4, 5.1, 5.2, 6.1), behind calib/generic/axial.py. Run by hand (needs sympy):

    python3 scripts/derive_axial_tensors.py

Conventions (those of calib/generic/axial.py): a line is the Pluecker pair (d, m), d its
direction, m = p x d for any point p on it. Its 4x4 Pluecker matrix is

    K(d, m) = [[ [d]_x,  m ],
               [ -m^T,   0 ]]

(the paper's [L]_x of Sect. 4 is [[ [A]_x, -B ], [B^T, 0]] with A the direction and B the
moment up to an overall sign: it equals K(d, m) for A = d, B = -m, checked below through its
left null vector (L3, -L2, L4)). For homogeneous points
Q = (q, 1), P = (p, 1), Q^T K P = 0 iff the line QP is coplanar with (meets) the line (d, m).

Checks printed below:
 1. Q^T K P is the coplanarity (reciprocal product) of the line QP with the axis.
 2. eq. 8: F = K T' is bilinear in (Q, Q'); with the axis the Z axis and the object frames
    aligned to it, F depends on theta only (t'_3 drops out) and has the form of Sect. 5.1.
 3. the 3x3 planar tensor of eq. 9: its left null vector is the axis' intersection with the first
    plane (in plane coordinates) when the Pluecker constraint holds, its right null vector the
    intersection with the second plane.
 4. Sect. 5.2: the minors of M (three views, axis = Z axis, rotations about Z applied) are linear
    in (t'_3, t''_3); the coefficients, as used in axial.py, are derived here. The printed
    constant term in the paper's text extraction is incomplete (3 of the 6 terms of a 3x3
    determinant); the full one is derived here.
 5. Sect. 5.2, sign ambiguities: the minor without row 3 vanishes for all four sign choices
    where the signs of (Q'_1, Q'_2) agree and those of (Q''_1, Q''_2) agree, so it only
    removes 12 of the 16 combinations; the remaining 2-fold ambiguities (theta vs theta + pi of
    each of views 2 and 3) are decided by the residual of the (t'_3, t''_3) least squares.
"""
from __future__ import annotations

import sympy as sp


def skew(v):
    return sp.Matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def pluecker_matrix(d, m):
    K = sp.zeros(4, 4)
    K[:3, :3] = skew(d)
    K[:3, 3] = m
    K[3, :3] = -m.T
    return K


def main():
    # 1. coplanarity
    q = sp.Matrix(sp.symbols("q1:4"))
    p = sp.Matrix(sp.symbols("p1:4"))
    d = sp.Matrix(sp.symbols("d1:4"))
    m = sp.Matrix(sp.symbols("m1:4"))
    K = pluecker_matrix(d, m)
    Q = sp.Matrix([*q, 1])
    P = sp.Matrix([*p, 1])
    bil = sp.expand((Q.T * K * P)[0])
    # line QP: direction p - q, moment q x p; reciprocal product d.(q x p) + (p - q).m
    recip = sp.expand(d.dot(q.cross(p)) + (p - q).dot(m))
    print("1. Q^T K P == -(reciprocal product of line QP with the axis):",
          sp.simplify(bil + recip) == 0)
    # a line meeting the axis: the axis through a with direction d, the point q on it at a + u d
    a = sp.Matrix(sp.symbols("a1:4"))
    u, w, lam = sp.symbols("u w lam")
    e = sp.Matrix(sp.symbols("e1:4"))
    Kax = pluecker_matrix(d, a.cross(d))
    X = a + u * d           # the meeting point
    Q1 = sp.Matrix([*(X + lam * e), 1])
    Q2 = sp.Matrix([*(X + w * e), 1])
    print("   two points of a line meeting the axis give 0:",
          sp.simplify(sp.expand((Q1.T * Kax * Q2)[0])) == 0)
    print("   K q = 0 for the points of the axis:",
          sp.simplify(Kax * sp.Matrix([*(a + u * d), 1])) == sp.zeros(4, 1))

    # 2. eq. 8 in the canonical frame: axis = Z axis
    th, Z = sp.symbols("theta Z", real=True)
    c, s = sp.cos(th), sp.sin(th)
    Rz = sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T = sp.eye(4)
    T[:3, :3] = Rz
    T[2, 3] = Z
    K0 = pluecker_matrix(sp.Matrix([0, 0, 1]), sp.zeros(3, 1))
    F0 = sp.simplify(K0 * T)
    print("2. canonical F = K0 T' (axis = Z, R' = Rz(theta), t' = (0,0,Z)):")
    sp.pprint(F0)
    print("   depends on Z:", F0.has(Z), "  [F11, F12] =", F0[0, 0], F0[0, 1],
          " -> theta = atan2(-F11, -F12); F ~ -F gives theta + pi")
    # the reflection-type block when the second frame's Z axis points the other way
    Rflip = Rz * sp.diag(1, -1, -1)
    Tf = sp.eye(4)
    Tf[:3, :3] = Rflip
    print("   with R' = Rz(theta) diag(1,-1,-1) (axis orientations opposite) the 2x2 block is",
          sp.simplify((K0 * Tf)[:2, :2]).tolist(),
          "(symmetric, trace 0), not a rotation-type block: used to orient the axis in frame 2")

    # 3. planar tensor of eq. 9
    R = sp.Matrix(3, 3, sp.symbols("r11 r12 r13 r21 r22 r23 r31 r32 r33"))
    t = sp.Matrix(sp.symbols("t1:4"))
    Tg = sp.eye(4)
    Tg[:3, :3] = R
    Tg[:3, 3] = t
    Fp = (K.extract([0, 1, 3], [0, 1, 2, 3]) * Tg.extract([0, 1, 2, 3], [0, 1, 3]))
    # axis meets plane Z = 0 of frame 1 at x0 = (x, y, 0): points of the axis are x0 + u d,
    # so m = x0 x d
    x, y = sp.symbols("x y")
    x0 = sp.Matrix([x, y, 0])
    msub = dict(zip(m, x0.cross(d)))
    left = sp.Matrix([[x, y, 1]]) * Fp.subs(msub)
    print("3. planar F (eq. 9): (x, y, 1) F = 0 where (x, y, 0) is the axis' intersection with plane 1:",
          sp.simplify(left) == sp.zeros(1, 3))
    # in the paper's notation the left null vector is (L3, -L2, L4): check with A = d, B = -m,
    # A = (L5, L6, L4), B = (L2, L3, L1) -> L4 = d3, L2 = -m1, L3 = -m2
    L2, L3, L4 = -m[0], -m[1], d[2]
    v_paper = sp.Matrix([[L3, -L2, L4]])
    print("   the paper's (L3, -L2, L4) is a left null vector given the Pluecker constraint d.m = 0:",
          sp.simplify((v_paper * Fp).subs(m[2], -(d[0] * m[0] + d[1] * m[1]) / d[2]))
          == sp.zeros(1, 3))

    # 4. three views, Sect. 5.2: columns of M are the points in the canonical frame of view 1,
    # the second and third points already rotated about Z, t'_3 and t''_3 unknown.
    A = sp.symbols("A1:5")      # Q (view 1), homogeneous
    B = sp.symbols("B1:5")      # rotated Q' (view 2)
    C = sp.symbols("C1:5")      # rotated Q'' (view 3)
    ta, tb = sp.symbols("tp tpp")
    M = sp.Matrix([[A[0], B[0], C[0]],
                   [A[1], B[1], C[1]],
                   [A[2], B[2] + ta * B[3], C[2] + tb * C[3]],
                   [A[3], B[3], C[3]]])
    print("4. minors of M with row 3 kept (rows i, j, 3), coefficients of (t'_3, t''_3, 1):")
    for (i, j) in [(0, 1), (0, 3), (1, 3)]:
        det = sp.expand(M.extract([i, j, 2], [0, 1, 2]).det())
        co_a = sp.expand(det.coeff(ta))
        co_b = sp.expand(det.coeff(tb))
        const = sp.expand(det - co_a * ta - co_b * tb)
        # the form used in axial.py
        ca = B[3] * (A[j] * C[i] - A[i] * C[j])
        cb = C[3] * (A[i] * B[j] - A[j] * B[i])
        k0 = (A[2] * (B[i] * C[j] - B[j] * C[i]) - B[2] * (A[i] * C[j] - A[j] * C[i])
              + C[2] * (A[i] * B[j] - A[j] * B[i]))
        ok = (sp.expand(co_a - ca) == 0 and sp.expand(co_b - cb) == 0
              and sp.expand(const - k0) == 0)
        print(f"   rows ({i + 1},{j + 1},3): t'_3: {sp.factor(co_a)}   t''_3: {sp.factor(co_b)}")
        print(f"      1: {const}")
        print("      matches axial.py's formula:", ok)

    # 5. sign ambiguities
    print("5. minor without row 3 for points on a line meeting the Z axis:")
    z0, phi, k1, k2, k3, h = sp.symbols("z0 phi k1 k2 k3 h", real=True)
    ux, uy = sp.cos(phi), sp.sin(phi)

    def pt(k):  # point at parameter k on the line through (0,0,z0) with direction (ux, uy, h)
        return (k * ux, k * uy, z0 + k * h)

    P1, P2, P3 = pt(k1), pt(k2), pt(k3)
    zero_combos = []
    for s1 in (1, -1):
        for s2 in (1, -1):
            for s3 in (1, -1):
                for s4 in (1, -1):
                    Mm = sp.Matrix([[P1[0], s1 * P2[0], s3 * P3[0]],
                                    [P1[1], s2 * P2[1], s4 * P3[1]],
                                    [1, 1, 1]])
                    if sp.simplify(Mm.det()) == 0:
                        zero_combos.append((s1, s2, s3, s4))
    print("   sign combinations (Q'_1, Q'_2, Q''_1, Q''_2) giving an identically zero minor:",
          zero_combos)
    # the full collinearity for the tied flips: only the true one admits (t'_3, t''_3)
    print("   with (Q'_1, Q'_2) -> -(Q'_1, Q'_2) the rows-(1,3,4) minor needs t'_3 depending on "
          "the point: ", end="")
    P2f = (-P2[0], -P2[1], P2[2])
    Mf = sp.Matrix([[P1[0], P2f[0], P3[0]], [P1[2], P2f[2] + ta, P3[2] + tb], [1, 1, 1]])
    sol = sp.solve(sp.expand(Mf.det()), ta)
    print(sp.simplify(sol[0].subs(tb, 0)))


if __name__ == "__main__":
    main()
