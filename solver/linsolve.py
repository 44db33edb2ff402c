"""Sparse direct solves of the free-dof tangent.

SuperLU with a minimum-degree ordering on A^T + A and symmetric mode is the default
(measured in ``ccm-campaign bench``). When that factorisation fails or its solution
does not satisfy the system (a strongly unsymmetric frictional tangent, pivots too
small for the symmetric pivoting), the general COLAMD ordering with partial pivoting
is the fallback. A singular matrix is reported, never raised.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import splu


class SingularSystem(Exception):
    """The tangent could not be factorised or its solution is not finite."""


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
    csc = matrix.tocsc()
    attempts = [("MMD_AT_PLUS_A", {"SymmetricMode": True})] if symmetric else []
    attempts.append(("COLAMD", {}))
    scale = np.linalg.norm(rhs) + 1e-300
    for permc, options in attempts:
        try:
            x = splu(csc, permc_spec=permc, options=options).solve(rhs)
        except (RuntimeError, ValueError):
            continue
        if np.all(np.isfinite(x)) and np.linalg.norm(matrix @ x - rhs) <= 1e-6 * scale:
            return x
    raise SingularSystem("the tangent stiffness is singular (a mechanism, or a limit point)")
