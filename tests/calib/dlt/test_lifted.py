"""Lifted coordinates: ordering, S and D, lifted matrices and the properties of eq. (8)."""
import numpy as np
import pytest

from calib.dlt import lifted
from calib.camera.so3 import exp, skew

SEED = 7


def test_lifting_order_matches_eq2_and_math_notes():
    q = np.array([2.0, 3.0, 5.0])
    np.testing.assert_allclose(lifted.lift(q), [4, 6, 9, 10, 15, 25])
    Q = np.array([2.0, 3.0, 5.0, 7.0])
    X, Y, Z, W = Q
    np.testing.assert_allclose(lifted.lift(Q), [X * X, X * Y, Y * Y, X * Z, Y * Z, Z * Z, X * W, Y * W, Z * W, W * W])


def test_S_and_D_as_printed():
    np.testing.assert_array_equal(np.diag(lifted.D_matrix(3)), [1, 2, 1, 2, 2, 1])
    S = lifted.S_matrix(3)
    assert S.shape == (6, 9)
    printed = np.zeros((6, 9))
    printed[0, 0] = 1
    printed[1, [1, 3]] = 1
    printed[2, 4] = 1
    printed[3, [2, 6]] = 1
    printed[4, [5, 7]] = 1
    printed[5, 8] = 1
    np.testing.assert_array_equal(S, printed)
    rng = np.random.default_rng(SEED)
    U = rng.normal(size=(3, 3))
    U = U + U.T
    v = U.reshape(-1, order="F")
    np.testing.assert_allclose(np.linalg.inv(lifted.D_matrix(3)) @ S @ v, lifted.v_sym(U))  # eq. 4
    np.testing.assert_allclose(S.T @ lifted.v_sym(U), v)  # eq. 5


@pytest.mark.parametrize("shape", [(3, 3), (3, 4), (2, 5), (4, 4)])
def test_lifted_matrix_maps_lifted_points(shape):
    rng = np.random.default_rng(SEED)
    A = rng.normal(size=shape)
    q = rng.normal(size=(10, shape[1]))
    Ah = lifted.lift_matrix(A)
    np.testing.assert_allclose(lifted.lift(q) @ Ah.T, lifted.lift(q @ A.T), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lifted.lift_matrices(A[None])[0], Ah, atol=1e-14)


def test_eq8_properties():
    rng = np.random.default_rng(SEED)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    L = lifted.lift_matrix
    D = lifted.D_matrix(3)
    np.testing.assert_allclose(L(A @ B), L(A) @ L(B), atol=1e-12)
    np.testing.assert_allclose(L(np.linalg.inv(A)), np.linalg.inv(L(A)), atol=1e-10)
    np.testing.assert_allclose(L(A.T), np.linalg.inv(D) @ L(A).T @ D, atol=1e-12)
    R = exp(rng.normal(size=3))
    Dinv = np.linalg.inv(D)
    np.testing.assert_allclose(L(R) @ Dinv @ L(R).T, Dinv, atol=1e-12)  # used by eq. 17


def test_lifted_skew_annihilates_point_pair_conics():
    rng = np.random.default_rng(SEED)
    q, q2 = rng.normal(size=3), rng.normal(size=3)
    Omega = np.outer(q, q2) + np.outer(q2, q)
    Ls = lifted.lifted_skew(q)
    np.testing.assert_allclose(Ls, lifted.lift_matrix(skew(q)))
    np.testing.assert_allclose(Ls @ lifted.v_sym(Omega), 0, atol=1e-12)
    assert np.linalg.matrix_rank(Ls) == 3  # each correspondence gives 3 independent equations
