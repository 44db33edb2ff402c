"""Sparse solves: a re-used ordering gives the factor of a fresh ordering to round-off."""


import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from solver.mechanics.linsolve import SingularSystem, factorize, factorize_and_solve


def spd_pattern(n=300, seed=0):
    """A random symmetric positive definite matrix with a 2-D grid-like pattern."""
    rng = np.random.default_rng(seed)
    side = int(np.sqrt(n))
    grid = sp.diags_array([np.ones(side - 1), np.ones(side - 1)], offsets=[-1, 1], shape=(side, side))
    lap = sp.kron(sp.eye(side), grid) + sp.kron(grid, sp.eye(side))
    pattern = sp.csr_matrix(lap + sp.eye(side * side))
    pattern.data[:] = 0.0

    def values(seed):
        r = np.random.default_rng(seed)
        m = pattern.copy()
        m.data = r.uniform(-1.0, 1.0, m.nnz)
        m = (m + m.T) * 0.5 + sp.eye(m.shape[0]) * 8.0
        return sp.csr_matrix(m)

    return values


def test_reused_ordering_solves_like_a_fresh_factorisation():
    values = spd_pattern()
    first = factorize(values(1))
    assert first.ordering is not None
    for seed in (2, 3):
        m = values(seed)
        rhs = np.random.default_rng(seed).normal(size=m.shape[0])
        again = factorize(m, True, first.ordering)
        assert again.ordering is first.ordering  # the ordering was re-used, not recomputed
        x = again.solve(rhs)
        reference = spsolve(sp.csc_matrix(m), rhs)  # SuperLU with its own ordering
        assert np.max(np.abs(x - reference)) <= 1e-12 * np.max(np.abs(reference))
        assert np.linalg.norm(m @ x - rhs) <= 1e-12 * np.linalg.norm(rhs)


def test_unsymmetric_and_mismatched_patterns_fall_back():
    values = spd_pattern()
    ordering = factorize(values(1)).ordering
    m = values(4).tolil()
    m[0, 5] = 3.0  # unsymmetric, and a pattern the ordering was not made for
    m = sp.csr_matrix(m)
    rhs = np.ones(m.shape[0])
    x = factorize(m, True, ordering).solve(rhs)
    assert np.linalg.norm(m @ x - rhs) <= 1e-10 * np.linalg.norm(rhs)


def test_singular_matrix_is_reported():
    m = sp.csr_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(SingularSystem):
        factorize(m)


def test_factorise_and_solve_checks_the_factor_on_the_callers_right_hand_side():
    values = spd_pattern()
    ordering = factorize(values(1)).ordering
    m = values(5)
    rhs = np.random.default_rng(5).normal(size=m.shape[0])
    factor, x = factorize_and_solve(m, rhs, True, ordering)
    assert factor.ordering is ordering
    np.testing.assert_array_equal(x, factorize(m, True, ordering).solve(rhs))  # the same factor
    reference = spsolve(sp.csc_matrix(m), rhs)
    assert np.max(np.abs(x - reference)) <= 1e-12 * np.max(np.abs(reference))
    with pytest.raises(SingularSystem):
        factorize_and_solve(sp.csr_matrix(np.array([[1.0, 1.0], [1.0, 1.0]])), np.array([1.0, 2.0]))
