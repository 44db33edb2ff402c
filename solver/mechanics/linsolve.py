"""Sparse direct solves of the free-dof tangent.

SuperLU with a minimum-degree ordering on A^T + A and symmetric mode is the default.
Measured here on paper-scene tangents of 2,556 unknowns: this mode 5–9 ms, the
default COLAMD 9–14 ms, a banded Cholesky after reverse Cuthill–McKee 50–240 ms, MKL
PARDISO (pypardiso) 6.5–8 ms once the factorisation is really redone each iteration
(0.8 ms only when it silently reuses an unchanged matrix), so no extra dependency. When that factorisation fails or its solution
does not satisfy the system (a strongly unsymmetric frictional tangent, pivots too
small for the symmetric pivoting), the general COLAMD ordering with partial pivoting
is the fallback. A singular matrix is reported, never raised.

Ordering once per design. The sparsity pattern of a design's tangent never changes,
yet SuperLU recomputes its fill-reducing ordering at every factorisation, and that is
about half of the factorisation time here. :func:`factorize` therefore returns, with
the first symmetric-mode factor of a pattern, an :class:`Ordering`: the permutation
SuperLU chose and the gather map that permutes the CSR values. Later factorisations
of the same pattern permute the values (one gather) and factorise with
``permc_spec="NATURAL"``: the same elimination order, so the same factor to round-off,
at about 0.57 of the cost (``benchmarks/bench_linsolve.py``, ``docs/performance.md``).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csc_matrix, csr_matrix
from scipy.sparse.linalg import splu


class SingularSystem(Exception):
    """The tangent could not be factorised or its solution is not finite."""


class Ordering:
    """A fill-reducing permutation of one sparsity pattern and how to apply it.

    Attributes
    ----------
    perm : ndarray of int, shape (f,)
        Row/column ``i`` of the permuted matrix is row/column ``perm[i]`` of the original.
    gather : ndarray of int, shape (nnz,)
        ``permuted.data = matrix.data[gather]`` (CSR, structure ``indptr``, ``indices``).
    indptr, indices : ndarray of int
        CSR structure of the permuted matrix.
    """

    def __init__(self, perm, matrix):
        self.perm = perm
        self.nnz, self.shape = matrix.nnz, matrix.shape
        slots = csr_matrix((np.arange(matrix.nnz, dtype=float), matrix.indices, matrix.indptr), shape=matrix.shape)
        permuted = slots[perm][:, perm].tocsr()
        permuted.sort_indices()
        self.gather = permuted.data.astype(np.int64)
        self.indptr, self.indices = permuted.indptr, permuted.indices

    def fits(self, matrix):
        return matrix.shape == self.shape and matrix.nnz == self.nnz

    def permuted_transpose(self, matrix):
        """(P A P^T)^T as CSC, read straight from the permuted CSR arrays."""
        return csc_matrix((matrix.data[self.gather], self.indices, self.indptr), shape=self.shape)


class Factor:
    """A factorised tangent; :meth:`solve` may be called many times.

    ``ordering`` is the :class:`Ordering` to re-use for the next factor of this pattern
    (None after the COLAMD fallback); ``permuted`` says whether ``lu`` factorised the
    matrix permuted by it.
    """

    def __init__(self, lu, ordering=None, permuted=False):
        self._lu, self.ordering, self._permuted = lu, ordering, permuted

    def solve(self, rhs):
        if self._permuted:
            p = self.ordering.perm
            x = np.empty_like(rhs)
            x[p] = self._lu.solve(rhs[p], trans="T")
        else:
            x = self._lu.solve(rhs, trans="T")
        if not np.all(np.isfinite(x)):
            raise SingularSystem("the solution of the linear system is not finite")
        return x


def factorize(matrix, symmetric=True, ordering=None):
    """Factorise ``matrix`` (CSR) and check the factor on a probe right-hand side.

    Parameters
    ----------
    matrix : scipy.sparse.csr_matrix, shape (f, f)
    symmetric : bool
        Try SuperLU's symmetric mode first.
    ordering : Ordering, optional
        The ordering of an earlier factor of the same pattern (``Factor.ordering``):
        re-used instead of computing a new one.

    Returns
    -------
    Factor
        Its ``ordering`` is the one to pass next time for this pattern.

    Raises
    ------
    SingularSystem
    """
    return _checked_factor(matrix, matrix @ np.ones(matrix.shape[0]), symmetric, ordering)[0]


def factorize_and_solve(matrix, rhs, symmetric=True, ordering=None):
    """Factorise ``matrix`` and solve ``matrix @ x = rhs``, the factor checked on ``rhs``.

    The same factor as :func:`factorize` (which checks it on a probe right-hand side
    instead): the solve the caller needs is the check, so no probe solve is spent.

    Returns
    -------
    factor : Factor
    x : ndarray, shape (f,)

    Raises
    ------
    SingularSystem
    """
    return _checked_factor(matrix, rhs, symmetric, ordering)


def solve(matrix, rhs, symmetric=True, ordering=None):
    """Solve ``matrix @ x = rhs``.

    Parameters
    ----------
    matrix : scipy.sparse.csr_matrix, shape (f, f)
    rhs : ndarray, shape (f,)
    symmetric : bool
        The matrix is (structurally and numerically) symmetric: try the symmetric mode first.
    ordering : Ordering, optional
        As for :func:`factorize`.

    Raises
    ------
    SingularSystem
    """
    return _checked_factor(matrix, rhs, symmetric, ordering)[1]


def _checked_factor(matrix, rhs, symmetric, ordering=None):
    """First factorisation of ``matrix`` (CSR) that solves ``rhs`` to 1e-6: (Factor, x).

    When ``symmetric``: the symmetric mode with a given ``ordering`` that fits, then the
    symmetric mode with its own ordering; then COLAMD with partial pivoting.
    """
    # The CSR arrays read as CSC are the transpose: factor that (no conversion cost)
    # and solve with trans="T", which is right for unsymmetric tangents as well.
    transposed = csc_matrix((matrix.data, matrix.indices, matrix.indptr), shape=matrix.shape)
    attempts = []
    if symmetric and ordering is not None and ordering.fits(matrix):
        attempts.append(("NATURAL", {"SymmetricMode": True}, ordering))
    if symmetric:
        attempts.append(("MMD_AT_PLUS_A", {"SymmetricMode": True}, None))
    attempts.append(("COLAMD", {}, None))
    scale = np.linalg.norm(rhs) + 1e-300
    for permc, options, order in attempts:
        try:
            lu = splu(transposed if order is None else order.permuted_transpose(matrix),
                      permc_spec=permc, options=options)
            if permc == "MMD_AT_PLUS_A":
                factor = Factor(lu, Ordering(np.argsort(lu.perm_c), matrix))
            else:
                factor = Factor(lu, order, permuted=order is not None)
            x = factor.solve(rhs)
        except (RuntimeError, ValueError, SingularSystem):
            continue
        if np.linalg.norm(matrix @ x - rhs) <= 1e-6 * scale:
            return factor, x
    raise SingularSystem("the tangent stiffness is singular (a mechanism, or a limit point)")
