"""Numba kernels of the element loop (private).

Each kernel has a plain NumPy twin in :mod:`solver.assembly` that the tests compare
against. Kernels allocate nothing per quadrature point and flag inadmissible states
(J <= 0 or non-finite) instead of raising.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, fastmath=False)
def element_forces(u_e, dNdX, weights, mu, lam, nonlinear, with_tangent=True):
    """Energy, residual and tangent of every cell.

    Parameters
    ----------
    u_e : ndarray, shape (c, 12)
        Cell displacements, dof order (node 0 x, node 0 y, node 1 x, ...), mm.
    dNdX : ndarray, shape (c, q, 6, 2)
        Reference shape-function gradients (1/mm).
    weights : ndarray, shape (c, q)
        Quadrature weights times thickness (mm^3).
    mu, lam : float
        Lame constants (MPa).
    nonlinear : bool
        Neo-Hookean finite strain if True, else linear elasticity.
    with_tangent : bool
        False skips the tangent (most of the work); ``k`` is then all zeros.

    Returns
    -------
    energy : ndarray (c,)   strain energy (N mm)
    r : ndarray (c, 12)     internal force (N)
    k : ndarray (c, 144)    tangent, row-major 12 x 12 (N/mm)
    bad : ndarray of bool (c,)  J <= 0 or non-finite somewhere in the cell
    """
    ncell, nq = weights.shape
    energy = np.zeros(ncell)
    r = np.zeros((ncell, 12))
    k = np.zeros((ncell, 144) if with_tangent else (ncell, 0))
    bad = np.zeros(ncell, dtype=np.bool_)
    P = np.empty((2, 2))
    A = np.empty((2, 2, 2, 2))
    T = np.empty((12, 2, 2))
    for c in range(ncell):
        for q in range(nq):
            w = weights[c, q]
            if w == 0.0:
                continue
            f00, f01, f10, f11 = 1.0, 0.0, 0.0, 1.0
            for a in range(6):
                gx = dNdX[c, q, a, 0]
                gy = dNdX[c, q, a, 1]
                ux = u_e[c, 2 * a]
                uy = u_e[c, 2 * a + 1]
                f00 += ux * gx
                f01 += ux * gy
                f10 += uy * gx
                f11 += uy * gy
            if nonlinear:
                J = f00 * f11 - f01 * f10
                if not (J > 0.0) or not math.isfinite(J):
                    bad[c] = True
                    break
                lnJ = math.log(J)
                # F^-1 = [[i00, i01], [i10, i11]]
                i00, i01, i10, i11 = f11 / J, -f01 / J, -f10 / J, f00 / J
                Finv = ((i00, i01), (i10, i11))
                I1 = f00 * f00 + f01 * f01 + f10 * f10 + f11 * f11 + 1.0
                W = 0.5 * mu * (I1 - 3.0) - mu * lnJ + 0.5 * lam * lnJ * lnJ
                s = lam * lnJ - mu
                # P = mu F + s F^-T ; (F^-T)_iJ = Finv[J][i]
                P[0, 0] = mu * f00 + s * i00
                P[0, 1] = mu * f01 + s * i10
                P[1, 0] = mu * f10 + s * i01
                P[1, 1] = mu * f11 + s * i11
                if with_tangent:  # the elasticity tensor is for the tangent only
                    g = mu - lam * lnJ
                    for i in range(2):
                        for Jc in range(2):
                            for kk in range(2):
                                for L in range(2):
                                    v = lam * Finv[Jc][i] * Finv[L][kk] + g * Finv[Jc][kk] * Finv[L][i]
                                    if i == kk and Jc == L:
                                        v += mu
                                    A[i, Jc, kk, L] = v
            else:
                e00 = f00 - 1.0
                e11 = f11 - 1.0
                e01 = 0.5 * (f01 + f10)
                tr = e00 + e11
                W = 0.5 * lam * tr * tr + mu * (e00 * e00 + e11 * e11 + 2.0 * e01 * e01)
                P[0, 0] = lam * tr + 2.0 * mu * e00
                P[1, 1] = lam * tr + 2.0 * mu * e11
                P[0, 1] = 2.0 * mu * e01
                P[1, 0] = 2.0 * mu * e01
                if with_tangent:
                    for i in range(2):
                        for Jc in range(2):
                            for kk in range(2):
                                for L in range(2):
                                    v = 0.0
                                    if i == Jc and kk == L:
                                        v += lam
                                    if i == kk and Jc == L:
                                        v += mu
                                    if i == L and Jc == kk:
                                        v += mu
                                    A[i, Jc, kk, L] = v
            if not math.isfinite(W):
                bad[c] = True
                break
            energy[c] += w * W
            # r_(a,i) = w P_iJ dN_aJ ;  T_(a,i),kL = w sum_J dN_aJ A_iJkL
            for a in range(6):
                gx = dNdX[c, q, a, 0]
                gy = dNdX[c, q, a, 1]
                for i in range(2):
                    r[c, 2 * a + i] += w * (P[i, 0] * gx + P[i, 1] * gy)
                    if not with_tangent:
                        continue
                    for kk in range(2):
                        for L in range(2):
                            T[2 * a + i, kk, L] = w * (A[i, 0, kk, L] * gx + A[i, 1, kk, L] * gy)
            if not with_tangent:
                continue
            # The tangent is symmetric (A_iJkL = A_kLiJ for a hyperelastic law): the upper
            # triangle only, mirrored once per cell below.
            for row in range(12):
                for col in range(row, 12):
                    b = col // 2
                    kk = col - 2 * b
                    k[c, row * 12 + col] += T[row, kk, 0] * dNdX[c, q, b, 0] + T[row, kk, 1] * dNdX[c, q, b, 1]
        if with_tangent:
            for row in range(12):
                for col in range(row + 1, 12):
                    k[c, col * 12 + row] = k[c, row * 12 + col]
    return energy, r, k, bad


@njit(cache=True, nogil=True)
def scatter_add(target, index, values):
    """``target[index[i]] += values[i]`` for every ``index[i] >= 0`` (flattened inputs)."""
    for i in range(index.size):
        j = index[i]
        if j >= 0:
            target[j] += values[i]
