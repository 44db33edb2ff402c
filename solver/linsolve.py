"""Sparse direct solves of the free-dof tangent.

SuperLU with a minimum-degree ordering on A^T + A and symmetric mode is the default.
Measured here on paper-scene tangents of 2,556 unknowns: this mode 5–9 ms, the
default COLAMD 9–14 ms, a banded Cholesky after reverse Cuthill–McKee 50–240 ms, MKL
PARDISO (pypardiso) 6.5–8 ms once the factorisation is really redone each iteration
(0.8 ms only when it silently reuses an unchanged matrix), so no extra dependency. When that factorisation fails or its solution
does not satisfy the system (a strongly unsymmetric frictional tangent, pivots too
small for the symmetric pivoting), the general COLAMD ordering with partial pivoting
is the fallback. A singular matrix is reported, never raised.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import splu


class SingularSystem(Exception):
    """The tangent could not be factorised or its solution is not finite."""


class Factor:
    """A factorised tangent; :meth:`solve` may be called many times."""

    def __init__(self, lu):
        self._lu = lu

    def solve(self, rhs):
        x = self._lu.solve(rhs, trans="T")
        if not np.all(np.isfinite(x)):
            raise SingularSystem("the solution of the linear system is not finite")
        return x


def factorize(matrix, symmetric=True):
    """Factorise ``matrix`` (CSR) and check the factor on a probe right-hand side.

    Raises
    ------
    SingularSystem
    """
    lu, _ = _checked_factor(matrix, matrix @ np.ones(matrix.shape[0]), symmetric)
    return Factor(lu)


def solve(matrix, rhs, symmetric=True):
    """Solve ``matrix @ x = rhs``.

    Parameters
    ----------
    matrix : scipy.sparse.csr_matrix, shape (f, f)
    rhs : ndarray, shape (f,)
    symmetric : bool
        The matrix is (structurally and numerically) symmetric: try the symmetric mode first.

    Raises
    ------
    SingularSystem
    """
    return _checked_factor(matrix, rhs, symmetric)[1]


def _checked_factor(matrix, rhs, symmetric):
    """First factorisation of ``matrix`` (CSR) that solves ``rhs`` to 1e-6: (lu, x).

    The symmetric mode is tried first when ``symmetric``, then COLAMD with partial pivoting.
    """
    # The CSR arrays read as CSC are the transpose: factor that (no conversion cost)
    # and solve with trans="T", which is right for unsymmetric tangents as well.
    transposed = csc_matrix((matrix.data, matrix.indices, matrix.indptr), shape=matrix.shape)
    attempts = [("MMD_AT_PLUS_A", {"SymmetricMode": True})] if symmetric else []
    attempts.append(("COLAMD", {}))
    scale = np.linalg.norm(rhs) + 1e-300
    for permc, options in attempts:
        try:
            lu = splu(transposed, permc_spec=permc, options=options)
            x = lu.solve(rhs, trans="T")
        except (RuntimeError, ValueError):
            continue
        if np.all(np.isfinite(x)) and np.linalg.norm(matrix @ x - rhs) <= 1e-6 * scale:
            return lu, x
    raise SingularSystem("the tangent stiffness is singular (a mechanism, or a limit point)")
