"""Global assembly over a pattern built once per mesh.

The CSR pattern of the free-dof tangent and the map from every element-matrix entry
to its slot in ``csr.data`` are computed once per design; each Newton iteration only
scatters values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

from . import _kernels
from .material import linear_elastic, neo_hookean


@dataclass(frozen=True, eq=False)
class DofLayout:
    """Numbering of the free degrees of freedom and the tangent's sparsity pattern.

    Attributes
    ----------
    ndof : int
        All dofs (2 per node).
    free : ndarray of int, shape (f,)
        Global indices of the free dofs.
    global_to_free : ndarray of int, shape (ndof,)
        Free index of each dof, -1 for fixed dofs.
    cell_dofs : ndarray of int, shape (c, 12)
        Global dofs of each cell (x, y per node).
    indptr, indices : ndarray of int
        CSR structure of the free-free tangent.
    slot : ndarray of int, shape (c * 144,)
        Position in ``csr.data`` of every element-matrix entry, -1 if it touches a fixed dof.
    """

    ndof: int
    free: np.ndarray
    global_to_free: np.ndarray
    cell_dofs: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    slot: np.ndarray

    @property
    def nfree(self):
        return len(self.free)

    def matrix(self, data):
        """CSR matrix of the free-free block with the given ``data`` (shares no memory)."""
        return csr_matrix((data, self.indices, self.indptr), shape=(self.nfree, self.nfree))


def dof_layout(cells, fixed):
    """Build the :class:`DofLayout` of a mesh.

    Parameters
    ----------
    cells : ndarray of int, shape (c, 6)
    fixed : ndarray of bool, shape (p, 2)
    """
    ndof = fixed.size
    cell_dofs = (2 * cells[:, :, None] + np.arange(2)).reshape(len(cells), 12)
    free = np.flatnonzero(~fixed.ravel())
    g2f = -np.ones(ndof, dtype=np.int64)
    g2f[free] = np.arange(len(free))
    local = g2f[cell_dofs]
    rows = np.repeat(local, 12, axis=1).ravel()
    cols = np.tile(local, (1, 12)).ravel()
    valid = (rows >= 0) & (cols >= 0)
    nfree = len(free)
    keys = rows[valid] * nfree + cols[valid]
    unique, inverse = np.unique(keys, return_inverse=True)
    slot = -np.ones(rows.size, dtype=np.int64)
    slot[valid] = inverse
    counts = np.bincount(unique // nfree, minlength=nfree)
    indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    indices = (unique % nfree).astype(np.int64)
    return DofLayout(ndof, free, g2f, cell_dofs, indptr, indices, slot)


def element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent=True):
    """Readable NumPy twin of :func:`solver.mechanics._kernels.element_forces` (same outputs)."""
    ncell, nq = weights.shape
    u = u_e.reshape(ncell, 6, 2)
    F = np.eye(2) + np.einsum("cai,cqaJ->cqiJ", u, dNdX)
    J = np.linalg.det(F)
    bad = ~np.all(np.isfinite(J) & (J > 0.0), axis=1) if nonlinear else np.zeros(ncell, dtype=bool)
    F_safe = np.where(bad[:, None, None, None], np.eye(2), F)
    W, P, A = (neo_hookean if nonlinear else linear_elastic)(F_safe, mu, lam)
    energy = np.einsum("cq,cq->c", weights, W)
    r = np.einsum("cq,cqiJ,cqaJ->cai", weights, P, dNdX).reshape(ncell, 12)
    if with_tangent:
        k = np.einsum("cq,cqaJ,cqiJkL,cqbL->caibk", weights, dNdX, A, dNdX).reshape(ncell, 144)
    else:
        k = np.zeros((ncell, 0))
    bad |= ~np.isfinite(energy)
    return energy, r, k, bad


def assemble(layout, u, dNdX, weights, mu, lam, nonlinear, use_numba=True, with_tangent=True, constant=None,
             stop_at_bad=False):
    """Internal energy, force and free-free tangent.

    Parameters
    ----------
    layout : DofLayout
    u : ndarray, shape (ndof,)
        Nodal displacements (mm).
    dNdX, weights : element geometry (weights include the thickness, mm^3)
    mu, lam : float
        Lame constants (MPa).
    nonlinear : bool
    use_numba : bool
        False runs the NumPy twin (tests, debugging).
    with_tangent : bool
        False skips the tangent; ``data`` is then None.
    constant : tuple of ndarray, optional
        :func:`solver.mechanics._kernels.constant_parts` of these cells (computed when needed and
        not given; the NumPy twin does not use it).
    stop_at_bad : bool
        Stop at the first bad cell (numba kernel only): ``bad_cells`` then holds that
        cell, ``f_int`` is zero and ``data`` None. For callers that discard an
        inadmissible state anyway.

    Returns
    -------
    energy : float
        Strain energy (N mm); +inf if the state is inadmissible.
    f_int : ndarray, shape (ndof,)
        Internal nodal forces (N).
    data : ndarray, shape (nnz,)
        Tangent values in the layout's CSR order (N/mm).
    bad_cells : ndarray of int
        Cells with J <= 0 or non-finite values.
    """
    u_e = u[layout.cell_dofs]
    if use_numba:
        energy_c, r, k, bad = _kernels.element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent, constant,
                                                      stop_at_bad)
    else:
        energy_c, r, k, bad = element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent)
    bad_cells = np.flatnonzero(bad)
    if stop_at_bad and len(bad_cells):
        return np.inf, np.zeros(layout.ndof), None, bad_cells
    f_int = np.bincount(layout.cell_dofs.ravel(), weights=r.ravel(), minlength=layout.ndof)
    data = None
    if with_tangent:
        data = np.zeros(len(layout.indices))
        _kernels.scatter_add(data, layout.slot, k.ravel())
    energy = float(energy_c.sum()) if len(bad_cells) == 0 else np.inf
    return energy, f_int, data, bad_cells
